"""``plan --precision``: the planner runs the method's sampler in the recorded precision, the
default (absent from the records) is float32, and a record of another is refused."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from doppler_cli.envs.registry import make
from doppler_cli.errors import InputError
from doppler_cli.ltl import parse
from doppler_cli.models import sampling
from doppler_cli.planning import plan_stage
from doppler_cli.planning.methods import Models, get_method
from doppler_cli.planning.planner import EpisodeSpec, PlannerConfig, run_episodes
from doppler_cli.planning.records import parse_record, plan_record

ENV = "maze2d-medium"
START = np.array([1.0, 1.0, 0.0, 0.0])


def _models() -> Models:
    from doppler_cli.models.checkpoint import LoadedDiffusion
    from doppler_cli.models.critic import CriticConfig, LoadedCritic, TwinCritic
    from doppler_cli.models.diffusion import DiffusionConfig, build_model
    from doppler_cli.models.normalizer import LimitsNormalizer

    env = make(ENV)
    props = tuple(env.region_spec.propositions)
    env.close()
    torch.manual_seed(0)
    lo = np.array([-1, -1, 0, 0, -5, -5], np.float32)
    hi = np.array([1, 1, 6.5, 6.5, 5, 5], np.float32)
    cfg = DiffusionConfig(obs_dim=4, act_dim=2, horizon=8, n_diffusion_steps=4, dim=8,
                          dim_mults=(1, 2))
    critic = TwinCritic(CriticConfig(obs_dim=4, act_dim=2, horizon=8, propositions=props,
                                     hidden=(16,), gnn_hidden=8, gnn_layers=1),
                        LimitsNormalizer(lo, hi)).eval()
    path = Path("<random>")
    return Models(loaded={
        "diffusion": LoadedDiffusion(model=build_model(cfg, LimitsNormalizer(lo, hi)).eval(),
                                     env_id=ENV, env_spec={}, training={}, content_hash=None,
                                     path=path),
        "critic": LoadedCritic(critic=critic, env_id=ENV, env_spec={}, training={},
                               content_hash=None, path=path)})


@pytest.fixture(scope="module")
def models() -> Models:
    return _models()


def _episode(models, settings):
    method = get_method("doppler")
    spec = EpisodeSpec(key="t:1#0", task="t:1", formula=parse("F p0"), start=START, seed=0,
                       settings=settings)
    config = PlannerConfig(max_options=2).resolve(method.horizon(models) - 1, 600)
    env = make(ENV)
    try:
        (r,) = list(run_episodes([spec], method=method, models=models, config=config,
                                 mode="planning", make_env=lambda: make(ENV),
                                 act_dim=env.act_dim))
        record = plan_record(r, env_id=ENV, method="doppler", models={}, planner={},
                             split="train", start_index=0,
                             propositions=list(env.region_spec.propositions))
    finally:
        env.close()
    return r, record


def _bytes(r) -> bytes:
    return b"".join(np.ascontiguousarray(a).tobytes() for a in (r.obs, r.action))


def test_the_planner_runs_the_sampler_in_the_recorded_precision(models, monkeypatch):
    seen = []
    real = get_method("doppler").propose_fn

    def spy(*args):
        seen.append(sampling.current_precision())
        return real(*args)

    monkeypatch.setattr(get_method("doppler"), "propose_fn", spy)
    base = {"m": 2, "zeta": 1.0}
    _episode(models, base)
    _episode(models, {**base, "precision": "bfloat16"})
    n = len(seen) // 2
    assert seen == ["float32"] * n + ["bfloat16"] * n and n >= 1
    assert sampling.current_precision() == "float32"  # nothing leaks out of the planner


def test_bfloat16_episodes_are_recorded_deterministic_and_float32_is_the_default(models):
    base = {"m": 2, "zeta": 1.0}
    r32, rec32 = _episode(models, base)
    r32b, _ = _episode(models, {**base, "precision": "float32"})
    r16, rec16 = _episode(models, {**base, "precision": "bfloat16"})
    r16b, _ = _episode(models, {**base, "precision": "bfloat16"})
    assert "precision" not in rec32["settings"]
    assert rec16["settings"]["precision"] == "bfloat16"
    assert _bytes(r32) == _bytes(r32b)  # float32 spelled out is the default path
    assert _bytes(r16) == _bytes(r16b)  # same seed, same bytes
    assert _bytes(r16) != _bytes(r32)
    assert np.all(np.isfinite(r16.obs))


def test_plan_settings_default_to_float32_and_refuse_other_precisions():
    assert plan_stage.PlanSettings().precision == "float32" == plan_stage.DEFAULT_PRECISION
    assert plan_stage.PRECISIONS == sampling.PRECISIONS  # the CLI's choices are the sampler's
    plan_stage.PlanSettings(precision="bfloat16").check()
    with pytest.raises(InputError, match="--precision"):
        plan_stage.PlanSettings(precision="float16").check()


def test_a_plan_record_of_an_unknown_precision_is_refused_at_its_line(models):
    _, rec = _episode(models, {"m": 2, "zeta": 1.0, "precision": "bfloat16"})
    assert parse_record(rec, where="p.jsonl", line=3).settings["precision"] == "bfloat16"
    rec["settings"]["precision"] = "float16"
    with pytest.raises(InputError, match="settings.precision") as err:
        parse_record(rec, where="p.jsonl", line=3)
    assert "p.jsonl" in str(err.value) and "3" in str(err.value)
