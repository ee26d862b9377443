"""`train-regressor`: a tiny run learns a simple formula above chance; resume repeats the
uninterrupted run bit for bit; SIGTERM saves and exits; bad input is exit 2 in one line."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from trainer_cli import assert_one_line_error, labelled_maze, sigterm_then_resume, tiny_args

from doppler_cli.learn.train_critic import CriticData
from doppler_cli.learn.train_regressor import balanced_pick, resolve_config, train
from doppler_cli.learn.windows import transitions
from doppler_cli.ltl import build_closure
from doppler_cli.models.checkpoint import diffusion_payload, save_diffusion
from doppler_cli.models.diffusion import DiffusionConfig, OptionDiffusion
from doppler_cli.models.normalizer import LimitsNormalizer
from doppler_cli.models.regressor import load_regressor

H = 16


def _corridor(n_episodes: int = 80, length: int = 60, seed: int = 0) -> CriticData:
    """A 1-D corridor x in [-1, 1], p0 at x <= -0.8, p1 at x >= 0.8; the direction (-1, 0, 1)
    is held for a while and x moves 0.1 per step."""
    rng = np.random.default_rng(seed)
    obs, act = [], []
    for _ in range(n_episodes):
        x, d = rng.uniform(-0.7, 0.7), rng.choice([-1, 0, 1])
        for _ in range(length):
            if rng.random() < 0.08:
                d = rng.choice([-1, 0, 1], p=[0.4, 0.2, 0.4])
            obs.append((x, 0.0))
            act.append((float(d),))
            x = float(np.clip(x + 0.1 * d, -1.0, 1.0))
    o = np.asarray(obs, np.float32)
    labels = np.stack([o[:, 0] <= -0.8, o[:, 0] >= 0.8], axis=1).astype(np.uint8)
    arrays = {"data/obs": o, "data/action": np.asarray(act, np.float32),
              "meta/episode_ends": np.arange(1, n_episodes + 1, dtype=np.int64) * length,
              "data/labels": labels}
    return CriticData.from_arrays(arrays, {"env_id": "corridor", "propositions": ["p0", "p1"]},
                                  content_hash="synthetic")


def _plan_model(data_obs, data_action, horizon=H, obs_dim=2, act_dim=1) -> OptionDiffusion:
    torch.manual_seed(0)  # an untrained plan model: the regressor needs its schedule and units
    cfg = DiffusionConfig(obs_dim=obs_dim, act_dim=act_dim, horizon=horizon,
                          n_diffusion_steps=8, dim=8, dim_mults=(1, 2), position_dims=(0,)
                          if obs_dim == 2 else (0, 1))
    return OptionDiffusion(cfg, LimitsNormalizer.fit(transitions(data_obs, data_action)))


def test_balanced_pick_takes_half_of_each_class():
    labels = np.array([True] + [False] * 99)
    pick = balanced_pick(labels, 10, torch.Generator().manual_seed(0))
    assert len(pick) == 10 and labels[pick].sum() == 5
    assert balanced_pick(np.zeros(20, bool), 8, torch.Generator()).tolist() == list(range(8))


def test_tiny_run_learns_a_simple_formula_above_chance(tmp_path):
    data = _corridor()
    closure = build_closure(["F p1", "F p0"], ["p0", "p1"])
    plan = _plan_model(data.obs, data.action)
    config = resolve_config("tiny", {"steps": 300, "batch_size": 64, "eval_pairs": 512,
                                     "holdout": 0.2, "log_every": 100})
    summary = train(data, closure, plan, config, tmp_path / "regressor.pt", plan_hash="h",
                    seed=0, show_progress=False, threads=1)
    assert summary["steps"] == 300
    assert 0.02 < summary["positive_rate"] < 0.6  # the balancing has something to correct
    # held-out, balanced pairs: chance is 0.5
    assert summary["eval_acc_t0"] > 0.8, summary
    assert summary["eval_acc_mid"] > 0.6, summary
    loaded = load_regressor(tmp_path / "regressor.pt", env_id="corridor")
    assert loaded.plan == {"content_hash": "h", "horizon": H, "n_diffusion_steps": 8}
    assert loaded.training["eval_acc_t0"] == summary["eval_acc_t0"]
    # a window that walks into p1 vs one that stays put, clean (t = 0)
    xs = torch.linspace(0.0, 1.0, H)
    into = torch.stack([torch.ones(H), xs, torch.zeros(H)], dim=1)
    still = torch.stack([torch.zeros(H), torch.zeros(H), torch.zeros(H)], dim=1)
    traj = plan.normalize(torch.stack([into, still]))
    p = loaded.model.probability(traj, ["F p1", "F p1"])
    assert p[0] > 0.5 > p[1], p
    lines = (tmp_path / "regressor.metrics.jsonl").read_text().splitlines()
    assert "provenance" in json.loads(lines[0]) and json.loads(lines[-1])["step"] == 300


# -- the CLI ------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def maze_inputs(tmp_path_factory):
    """A labelled maze2d-medium dataset (and an unlabeled copy), a closure, another
    propositions' closure, and untrained plan models (horizon 16; another env; too long)."""
    d = tmp_path_factory.mktemp("regressor_cli")
    arrays = labelled_maze(d, ["~p2 U (p1 & (~p3 U p0))", "F p1"])
    for name, env_id, horizon in (("plan.pt", "maze2d-medium", H), ("pusht.pt", "pusht", H),
                                  ("long.pt", "maze2d-medium", 4096)):
        model = _plan_model(arrays["data/obs"], arrays["data/action"], horizon=horizon,
                            obs_dim=4, act_dim=2)
        save_diffusion(d / name, diffusion_payload(model, env_id=env_id, env_spec={},
                                                   training={}, provenance=None))
    return d


def _args(d, out="regressor.pt", *extra):
    return tiny_args("train-regressor", d, out, ("--plan", "plan.pt"), *extra)


def test_cli_trains_resumes_and_is_deterministic(maze_inputs, run_cli):
    d = maze_inputs
    res = run_cli(*_args(d, "a.pt", "--seed", "1"))
    assert res.code == 0, res.err
    summary = json.loads(res.out.strip().splitlines()[-1])
    assert summary["steps"] == 12 and summary["horizon"] == H
    lines = (d / "a.metrics.jsonl").read_text().splitlines()
    assert "provenance" in json.loads(lines[0]) and json.loads(lines[-1])["step"] == 12
    # stopped at 8, then resumed to 12: the same regressor, bit for bit, and the same hash
    assert run_cli(*_args(d, "b.pt", "--seed", "1", "--steps", "8")).code == 0
    res = run_cli(*_args(d, "b.pt", "--seed", "1", "--resume"))
    assert_one_line_error(res, "that run is finished", "b.pt")
    res = run_cli(*_args(d, "b.pt", "--seed", "1", "--resume", "--force"))
    assert res.code == 0, res.err
    a, b = load_regressor(d / "a.pt"), load_regressor(d / "b.pt")
    for key, value in a.model.state_dict().items():
        assert torch.equal(b.model.state_dict()[key], value), key
    assert a.content_hash == b.content_hash
    assert a.plan["content_hash"].startswith("sha256:")
    # another seed trains another regressor; an existing output is refused
    assert run_cli(*_args(d, "c.pt", "--seed", "2")).code == 0
    assert load_regressor(d / "c.pt").content_hash != a.content_hash
    res = run_cli(*_args(d, "c.pt", "--seed", "2"))
    assert res.code == 2 and "exists" in res.err
    # a resume with other settings is refused, naming the setting
    res = run_cli(*_args(d, "b.pt", "--seed", "1", "--resume", "--force", "--lr", "0.1"))
    assert res.code == 2 and "lr" in res.err and "b.train.pt" in res.err


@pytest.mark.parametrize("case, message", [
    ("props", "closure propositions"),
    ("unlabeled", "doppler label"),
    ("env", "pusht"),
    ("missing", "no such file"),
    ("long", "no training episode has 4096 steps"),
    ("not-a-model", "not a diffusion checkpoint"),
    ("dim", "--dim must be a multiple of 8"),
])
def test_cli_bad_input_is_exit_2_in_one_line(maze_inputs, run_cli, case, message):
    d = maze_inputs
    args = _args(d, f"bad-{case}.pt")
    where = None
    if case == "props":
        args[args.index("--closure") + 1] = where = str(d / "other.json")
    elif case == "unlabeled":
        args[1] = where = str(d / "unlabeled.zarr")
    elif case == "env":
        args[args.index("--plan") + 1] = where = str(d / "pusht.pt")
    elif case == "long":
        args[args.index("--plan") + 1] = str(d / "long.pt")
        where = str(d / "maze.zarr")
    elif case == "not-a-model":
        (d / "fake.pt").write_bytes(b"")
        torch.save({"format": "something/1"}, d / "fake.pt")
        args[args.index("--plan") + 1] = where = str(d / "fake.pt")
    elif case == "dim":
        args += ["--dim", "12"]
    else:
        args[args.index("--closure") + 1] = where = str(d / "nope.json")
    assert_one_line_error(run_cli(*args), message, where)
    assert not (d / f"bad-{case}.pt").exists()


def test_sigterm_saves_the_state_and_resume_continues(maze_inputs, run_cli):
    sigterm_then_resume(maze_inputs, _args, run_cli)
