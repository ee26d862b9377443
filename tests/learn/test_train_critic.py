"""Algorithm 1: the Bellman target, a corridor with a known answer, the CLI and its refusals."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from trainer_cli import assert_one_line_error, labelled_maze, sigterm_then_resume, tiny_args

from doppler_cli.learn.train_critic import (
    BankTargets,
    CriticData,
    bellman_targets,
    draw_formulas,
    resolve_config,
    td_targets,
    train,
)
from doppler_cli.learn.windows import transitions
from doppler_cli.ltl import build_closure
from doppler_cli.models.critic import CriticConfig, TwinCritic, load_critic, score
from doppler_cli.models.normalizer import LimitsNormalizer
from doppler_cli.models.rgcn import FormulaGraphs

# -- the target ---------------------------------------------------------------------------------


def test_td_target_uses_min_of_twins_and_drops_bootstrap_on_done():
    r = torch.tensor([0.0, 0.5, -1.0, 1.0])
    done = torch.tensor([False, False, True, True])
    q1 = torch.tensor([0.8, -0.2, 0.9, float("nan")])
    q2 = torch.tensor([0.6, 0.1, 0.7, 5.0])
    y = td_targets(r, done, q1, q2, gamma=0.9, k=3)
    g = 0.9**3
    torch.testing.assert_close(y, torch.tensor([g * 0.6, 0.5 + g * -0.2, -1.0, 1.0]))


def _stub_critic(q1_fn, q2_fn) -> TwinCritic:
    cfg = CriticConfig(obs_dim=1, act_dim=1, horizon=3, propositions=("p0",), hidden=(8,),
                       gnn_layers=1)
    critic = TwinCritic(cfg, LimitsNormalizer(np.zeros(2), np.ones(2)))
    critic.q1.value = q1_fn  # type: ignore[method-assign]
    critic.q2.value = q2_fn  # type: ignore[method-assign]
    return critic


def test_bellman_target_picks_argmax_of_target_q1_and_takes_the_min():
    # Q1 scores an option by its first feature, Q2 by minus its second one.
    critic = _stub_critic(lambda s, o, e, n=None: o[..., 0], lambda s, o, e, n=None: -o[..., 1])
    props = torch.tensor([[[0.1, 0.0], [0.9, 0.5], [0.3, -0.9]],
                          [[0.2, -0.5], [0.1, 0.0], [-0.4, 0.0]]])
    graphs = FormulaGraphs(list(build_closure(["p0"], ["p0"]).formulas), ["p0"])
    y, best = bellman_targets(
        critic, torch.zeros(2, 1), graphs.all(), torch.zeros(2, dtype=torch.long), props,
        torch.tensor([0.0, 0.0]), torch.tensor([False, True]), gamma=0.5, k=1,
        noise_std=0.0, noise_clip=0.0)
    assert best.tolist() == [1, 0]  # by Q1, not by Q2 (which prefers option 2 in row 0)
    # row 0: min(Q1 = 0.9, Q2 = -0.5) = -0.5; row 1 is done: no bootstrap at all
    torch.testing.assert_close(y, torch.tensor([0.5 * -0.5, 0.0]))


def test_target_noise_is_clipped():
    seen = {}

    def q1(s, o, e, n=None):
        seen["o"] = o
        return o[..., 0]

    critic = _stub_critic(q1, lambda s, o, e, n=None: o[..., 0])
    props = torch.zeros(64, 1, 2)
    graphs = FormulaGraphs(list(build_closure(["p0"], ["p0"]).formulas), ["p0"])
    bellman_targets(critic, torch.zeros(64, 1), graphs.all(), torch.zeros(64, dtype=torch.long),
                    props, torch.zeros(64), torch.zeros(64, dtype=torch.bool), gamma=0.9, k=1,
                    noise_std=1.0, noise_clip=0.05, generator=torch.Generator().manual_seed(0))
    assert seen["o"].abs().max() <= 0.05 + 1e-7 and seen["o"].abs().max() > 0.04


# -- a corridor with a known answer -------------------------------------------------------------
H = 8  # k = 7 steps per option
SPEED = 0.1


def _corridor(n_episodes: int = 60, length: int = 80, seed: int = 0) -> CriticData:
    """A 1-D corridor x in [-1, 1]: p0 at x <= -0.8, p1 at x >= 0.8. obs (x, v), action = the
    direction (-1, 0, +1) held for a while; x moves SPEED per step."""
    rng = np.random.default_rng(seed)
    obs, act = [], []
    for _ in range(n_episodes):
        x, v = rng.uniform(-0.7, 0.7), 0.0
        d = rng.choice([-1, 0, 1])
        for _ in range(length):
            if rng.random() < 0.08:
                d = rng.choice([-1, 0, 1], p=[0.4, 0.2, 0.4])
            obs.append((x, v))
            act.append((float(d),))
            nx = float(np.clip(x + SPEED * d, -1.0, 1.0))
            x, v = nx, nx - x
    o = np.asarray(obs, np.float32)
    labels = np.stack([o[:, 0] <= -0.8, o[:, 0] >= 0.8], axis=1).astype(np.uint8)
    arrays = {"data/obs": o, "data/action": np.asarray(act, np.float32),
              "meta/episode_ends": np.arange(1, n_episodes + 1, dtype=np.int64) * length,
              "data/labels": labels}
    return CriticData.from_arrays(arrays, {"env_id": "corridor", "propositions": ["p0", "p1"]},
                                  content_hash="synthetic")


def _lines(start_obs: torch.Tensor, directions=(-1.0, 0.0, 1.0)) -> torch.Tensor:
    """Straight options from each start: (B, len(directions), H, [action, x, v])."""
    b = start_obs.shape[0]
    out = torch.zeros(b, len(directions), H, 3)
    for j, d in enumerate(directions):
        x = start_obs[:, 0].clone()
        v = start_obs[:, 1].clone()
        for t in range(H):
            out[:, j, t] = torch.stack([torch.full_like(x, d), x, v], dim=1)
            nx = (x + SPEED * d).clamp(-1.0, 1.0)
            x, v = nx, nx - x
    return out


def test_corridor_critic_ranks_the_right_option_first(tmp_path):
    data = _corridor()
    closure = build_closure(["~p0 U p1", "~p1 U p0"], ["p0", "p1"])
    normalizer = LimitsNormalizer.fit(transitions(data.obs, data.action))

    def propose(start_obs, m, generator):  # the injection point: a fixed option set
        return normalizer.normalize(_lines(start_obs))

    config = resolve_config("tiny", {"steps": 700, "batch_size": 64, "n_targets": 3,
                                     "targets": "fresh", "gamma": 0.9, "holdout": 0.1,
                                     "eval_pairs": 256, "log_every": 100, "lr": 2e-3})
    summary = train(data, closure, config, tmp_path / "critic.pt", proposer=propose,
                    normalizer=normalizer, horizon=H, seed=0, show_progress=False,
                    threads=1)
    assert summary is not None and summary["steps"] == 700
    critic = load_critic(tmp_path / "critic.pt").critic
    xs = torch.tensor([-0.5, -0.25, 0.0, 0.25, 0.5])
    starts = torch.stack([xs, torch.zeros_like(xs)], dim=1)
    options = _lines(starts)  # data units, (5, 3, H, 3): left, stay, right
    q_right_task = score(critic, starts, "~p0 U p1", options)
    q_left_task = score(critic, starts, "~p1 U p0", options)
    assert q_right_task.shape == (5, 3)
    assert (q_right_task.argmax(dim=1) == 2).all(), q_right_task
    assert (q_left_task.argmax(dim=1) == 0).all(), q_left_task
    # the option into the avoided region is worth about -1 near it
    near = torch.tensor([[-0.55, 0.0]])
    assert float(score(critic, near, "~p0 U p1", _lines(near))[0, 0]) < -0.5
    # held-out sign agreement with the Monte-Carlo outcome
    assert summary["heldout_agree"] > 0.8


def test_bank_replays_its_fills_on_resume():
    """A bank set up at step s holds what an uninterrupted run holds at step s."""
    data = _corridor(n_episodes=10, length=40)

    class FakeRun:
        m = 2
        starts = torch.arange(100)
        critic = type("C", (), {"config": type("K", (), {"option_dim": 1})()})()

        def propose_at_ends(self, which, gen):
            return torch.rand(len(which), 2, 1, generator=gen)

    del data
    a = BankTargets(states=8, chunks=4, refresh=5)
    a.setup(FakeRun(), seed=3, rank=0, step=0)
    for step in range(23):
        a.maintain(step)
    b = BankTargets(states=8, chunks=4, refresh=5)
    b.setup(FakeRun(), seed=3, rank=0, step=22)
    torch.testing.assert_close(a.options, b.options)
    assert torch.equal(a.which, b.which) and a.fills == b.fills == 4 + 22 // 5


# -- the CLI ------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def maze_inputs(tmp_path_factory):
    """A small labelled maze2d-medium dataset (and an unlabeled copy), a closure, another
    propositions' closure and a tiny diffusion checkpoint (and one for another env)."""
    from doppler_cli.models.checkpoint import diffusion_payload, save_diffusion
    from doppler_cli.models.diffusion import DiffusionConfig, OptionDiffusion

    d = tmp_path_factory.mktemp("critic_cli")
    arrays = labelled_maze(d, ["~p0 U (p1 & (~p2 U p3))", "~p4 U p5"])
    cfg = DiffusionConfig(obs_dim=4, act_dim=2, horizon=8, n_diffusion_steps=4, dim=8,
                          dim_mults=(1, 2))
    torch.manual_seed(0)
    model = OptionDiffusion(cfg, LimitsNormalizer.fit(transitions(arrays["data/obs"],
                                                                  arrays["data/action"])))
    for env_id, name in (("maze2d-medium", "diffusion.pt"), ("pusht", "pusht.pt")):
        save_diffusion(d / name, diffusion_payload(model, env_id=env_id, env_spec={},
                                                   training={}, provenance=None))
    return d


def _args(d, out="critic.pt", *extra):
    return tiny_args("train-critic", d, out, ("--diffusion", "diffusion.pt"), *extra)


def test_cli_trains_resumes_and_is_deterministic(maze_inputs, run_cli):
    d = maze_inputs
    res = run_cli(*_args(d, "a.pt", "--seed", "1", "--preview"))
    assert res.code == 0, res.err
    summary = json.loads(res.out.strip().splitlines()[-1])
    assert summary["steps"] == 12 and summary["targets"] == "bank"
    assert (d / "a.preview.png").stat().st_size > 1000
    lines = (d / "a.metrics.jsonl").read_text().splitlines()
    assert "provenance" in json.loads(lines[0]) and json.loads(lines[-1])["step"] == 12
    # the same seed gives the same critic; resuming past the end trains on from the state
    res = run_cli(*_args(d, "b.pt", "--seed", "1", "--steps", "8"))
    assert res.code == 0, res.err
    # b.pt is finished: --resume alone refuses to replace it, --force continues from its state
    res = run_cli(*_args(d, "b.pt", "--seed", "1", "--resume"))
    assert_one_line_error(res, "that run is finished", "b.pt")
    res = run_cli(*_args(d, "b.pt", "--seed", "1", "--resume", "--force"))
    assert res.code == 0, res.err
    a, b = load_critic(d / "a.pt"), load_critic(d / "b.pt")
    for key, value in a.critic.state_dict().items():  # bit for bit
        assert torch.equal(b.critic.state_dict()[key], value), key
    # fresh targets run too, and an existing output is refused
    res = run_cli(*_args(d, "c.pt", "--targets", "fresh", "--steps", "3"))
    assert res.code == 0, res.err
    res = run_cli(*_args(d, "c.pt", "--steps", "3"))
    assert res.code == 2 and "exists" in res.err


@pytest.mark.parametrize("case, message", [
    ("props", "closure propositions"),
    ("unlabeled", "doppler label"),
    ("env", "pusht"),
    ("missing", "no such file"),
    ("preview", "--preview-formula"),
    ("true-share", "--true-share"),
])
def test_cli_bad_input_is_exit_2_in_one_line(maze_inputs, run_cli, case, message):
    d = maze_inputs
    args = _args(d, f"bad-{case}.pt")
    if case == "props":
        args[args.index("--closure") + 1] = str(d / "other.json")
    elif case == "unlabeled":
        args[1] = str(d / "unlabeled.zarr")
    elif case == "env":
        args[args.index("--diffusion") + 1] = str(d / "pusht.pt")
    elif case == "preview":  # refused before any training
        args += ["--preview", "--preview-formula", "~p0 U ("]
    elif case == "true-share":  # Maze2d has no task reward: true is terminal, never drawn
        args += ["--true-share", "0.3"]
    else:
        args[args.index("--closure") + 1] = str(d / "nope.json")
    assert_one_line_error(run_cli(*args), message)
    assert not (d / f"bad-{case}.pt").exists()


def test_sigterm_saves_the_state_and_resume_continues(maze_inputs, run_cli):
    sigterm_then_resume(maze_inputs, _args, run_cli)


# -- PushT: the combined reward teaches the critic the push ------------------------------------
PUSH_STEP = 3.0  # px per step the block slides


def _slide_obs(d: np.ndarray) -> np.ndarray:
    """PushT obs with the block slid ``d`` px along world x from the goal pose; the agent is
    parked outside every region (so the formula never progresses: the push alone differs)."""
    from doppler_cli.envs.pusht import GOAL_POSE

    d = np.asarray(d, np.float64)
    return np.stack([np.full_like(d, 60.0), np.full_like(d, 60.0), GOAL_POSE[0] + d,
                     np.full_like(d, GOAL_POSE[1]), np.full_like(d, GOAL_POSE[2])], axis=-1)


def _slide_data(n_episodes: int = 40, length: int = 60, seed: int = 0) -> CriticData:
    rng = np.random.default_rng(seed)
    obs, act = [], []
    for _ in range(n_episodes):
        d, s = rng.uniform(0, 90), rng.choice([-1.0, 0.0, 1.0])
        for _ in range(length):
            if rng.random() < 0.1:
                s = rng.choice([-1.0, 0.0, 1.0])
            obs.append(_slide_obs(np.array(d)))
            act.append((s, 0.0))
            d = float(np.clip(d + PUSH_STEP * s, 0.0, 90.0))
    o = np.asarray(obs, np.float32)
    arrays = {"data/obs": o, "data/action": np.asarray(act, np.float32),
              "meta/episode_ends": np.arange(1, n_episodes + 1, dtype=np.int64) * length,
              "data/labels": np.zeros((len(o), 4), np.uint8)}
    return CriticData.from_arrays(arrays, {"env_id": "pusht",
                                           "propositions": ["p0", "p1", "p2", "p3"]},
                                  content_hash="synthetic")


def _slides(start_obs: torch.Tensor) -> torch.Tensor:
    """Options (B, 3, H, 7) sliding the block toward the goal, not at all, away from it."""
    from doppler_cli.envs.pusht import GOAL_POSE

    d0 = start_obs[:, 2].double().numpy() - GOAL_POSE[0]
    out = np.zeros((len(d0), 3, H, 7))
    for j, s in enumerate((-1.0, 0.0, 1.0)):
        d = d0.copy()
        for t in range(H):
            out[:, j, t, 0] = s
            out[:, j, t, 2:] = _slide_obs(d)
            d = np.clip(d + PUSH_STEP * s, 0.0, 90.0)
    return torch.as_tensor(out, dtype=torch.float32)


def test_formulas_are_uniform_over_the_pool_unless_true_has_a_share():
    pool = np.array([0, 2, 3, 5, 7])  # row 5 stands for true
    gen = torch.Generator().manual_seed(0)
    uniform = draw_formulas(pool, 20_000, gen)
    assert set(uniform) == set(pool)
    assert np.allclose(np.bincount(uniform, minlength=8)[pool] / 20_000, 0.2, atol=0.015)
    gen = torch.Generator().manual_seed(0)
    shared = draw_formulas(pool, 20_000, gen, true_index=5, true_share=0.4)
    counts = np.bincount(shared, minlength=8)
    assert abs(counts[5] / 20_000 - 0.4) < 0.015
    # the rest is uniform over the other formulas: 0.6 / 4 each
    assert np.allclose(counts[[0, 2, 3, 7]] / 20_000, 0.15, atol=0.015)
    assert (draw_formulas(pool, 50, gen, true_index=5, true_share=1.0) == 5).all()
    assert not (draw_formulas(pool, 500, gen, true_index=5, true_share=0.0) == 5).any()


def test_true_share_is_checked():
    from doppler_cli.errors import InputError
    from doppler_cli.learn.train_critic import with_task_reward

    with pytest.raises(InputError, match="--true-share"):
        resolve_config("tiny", {"true_share": 1.5})
    cfg = resolve_config("tiny", {"true_share": 0.25})
    assert with_task_reward(cfg, "pusht").true_share == 0.25
    with pytest.raises(InputError, match="without a task reward"):
        with_task_reward(cfg, "maze2d-medium")
    with pytest.raises(InputError, match="without a task reward"):
        with_task_reward(resolve_config("tiny", {"true_share": 0.25,
                                                 "task_reward_weight": 0.0}), "pusht")


def test_pusht_critic_prefers_pushing_toward_the_goal(tmp_path):
    data = _slide_data()
    closure = build_closure(["F p0"], ["p0", "p1", "p2", "p3"])
    normalizer = LimitsNormalizer.fit(transitions(data.obs, data.action))

    def propose(start_obs, m, generator):
        return normalizer.normalize(_slides(start_obs))

    config = resolve_config("tiny", {"steps": 250, "batch_size": 64, "n_targets": 3,
                                     "targets": "fresh", "gamma": 0.9, "holdout": 0.0,
                                     "eval_pairs": 0, "lr": 2e-3})
    summary = train(data, closure, config, tmp_path / "critic.pt", proposer=propose,
                    normalizer=normalizer, horizon=H, seed=0, show_progress=False, threads=1)
    assert summary is not None and summary["task_reward_weight"] == 0.5
    loaded = load_critic(tmp_path / "critic.pt")
    assert loaded.training["task_reward_weight"] == 0.5
    starts = torch.as_tensor(_slide_obs(np.array([20.0, 35.0, 50.0])), dtype=torch.float32)
    options = _slides(starts)
    for formula in ("true", "F p0"):  # after the formula is satisfied, and before
        q = score(loaded.critic, starts, formula, options)
        assert (q.argmax(dim=1) == 0).all(), (formula, q)


def test_option_dims_reach_the_critic_and_bad_ones_are_refused():
    from doppler_cli.errors import InputError
    from doppler_cli.learn.train_critic import resolve_config

    cfg = resolve_config("tiny", {"option_dims": [0, 1]})
    assert cfg.option_dims == (0, 1) and cfg.to_dict()["option_dims"] == [0, 1]
    critic = cfg.critic_config(obs_dim=5, act_dim=2, horizon=4, propositions=["p0"])
    assert critic.option_dims == (0, 1) and critic.option_dim == 3 * 2
    # the default sees every obs dim, and its settings are what they were before the field
    assert "option_dims" not in resolve_config("tiny").to_dict()
    for bad in ([], [0, 0], [-1]):
        with pytest.raises(InputError, match="--option-dims"):
            resolve_config("tiny", {"option_dims": bad})
