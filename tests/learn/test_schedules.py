"""--lr-schedule: the rate of each step by its definition, off by default (configs and so
checkpoints of default runs unchanged), and what a cosine run's optimizer really used."""

from __future__ import annotations

import math

import pytest
import torch

from doppler_cli.learn import critic_config, diffusion_config
from doppler_cli.learn.schedules import apply_schedule, lr_at


def test_constant_is_the_rate_at_every_step():
    assert [lr_at("constant", 0.1, s, 10) for s in (0, 5, 9)] == [0.1, 0.1, 0.1]


def test_cosine_runs_from_the_rate_down_to_zero():
    steps, lr = 8, 2e-3
    rates = [lr_at("cosine", lr, s, steps) for s in range(steps + 1)]
    assert rates[0] == lr and rates[steps // 2] == pytest.approx(lr / 2)
    assert rates[steps] == pytest.approx(0.0, abs=1e-18)
    assert all(a > b for a, b in zip(rates, rates[1:], strict=False))
    assert rates[3] == pytest.approx(lr * (1 + math.cos(math.pi * 3 / 8)) / 2)
    with pytest.raises(ValueError):
        lr_at("linear", lr, 0, steps)


def test_apply_schedule_sets_every_group_and_constant_touches_nothing():
    a, b = torch.nn.Parameter(torch.zeros(1)), torch.nn.Parameter(torch.zeros(1))
    opt = torch.optim.Adam([{"params": [a]}, {"params": [b], "lr": 5.0}], lr=1.0)
    apply_schedule(opt, "constant", 1.0, 3, 4)
    assert [g["lr"] for g in opt.param_groups] == [1.0, 5.0]
    apply_schedule(opt, "cosine", 1.0, 2, 4)
    assert [g["lr"] for g in opt.param_groups] == [0.5, 0.5]


@pytest.mark.parametrize("module", [diffusion_config, critic_config])
def test_default_is_constant_and_absent_from_the_recorded_config(module):
    cfg = module.resolve_config("small")
    assert cfg.lr_schedule == "constant" and "lr_schedule" not in cfg.to_dict()
    cosine = module.resolve_config("small", {"lr_schedule": "cosine"})
    assert cosine.to_dict()["lr_schedule"] == "cosine"
    with pytest.raises(Exception, match="lr.schedule"):
        module.resolve_config("small", {"lr_schedule": "linear"})


def test_a_cosine_run_steps_at_the_scheduled_rates(maze_zarr, tmp_path, monkeypatch):
    from doppler_cli.learn import train_diffusion as td

    seen: list[float] = []
    real = td.train_step

    def spy(model, net, opt, *args):
        seen.append(opt.param_groups[0]["lr"])
        return real(model, net, opt, *args)

    monkeypatch.setattr(td, "train_step", spy)
    cfg = td.resolve_config("tiny", {"steps": 5, "lr_schedule": "cosine"})
    td.train(td.load_training_data(maze_zarr), cfg, tmp_path / "d.pt", show_progress=False,
             threads=1)
    assert seen == [lr_at("cosine", cfg.lr, s, 5) for s in range(5)]
