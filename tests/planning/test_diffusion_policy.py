"""The ``diffusion-policy`` baseline: an observation-conditioned 16-step action-chunk model,
8 planned actions applied per decision (execution "actions"), the formula ignored."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from doppler_cli.envs.pusht import PushTEnv
from doppler_cli.errors import InputError
from doppler_cli.ltl import parse
from doppler_cli.models.checkpoint import LoadedDiffusion
from doppler_cli.models.diffusion import DiffusionConfig, build_model
from doppler_cli.models.normalizer import LimitsNormalizer
from doppler_cli.planning.baselines.diffusion_policy import ACTION_STEPS, DiffusionPolicyMethod
from doppler_cli.planning.methods import Decision, Models, get_method
from doppler_cli.planning.planner import EpisodeSpec, PlannerConfig, run_chunk

PROPS = ["p0", "p1", "p2", "p3"]


def _policy(horizon: int = 16) -> Models:
    """An untrained tiny PushT chunk model (deterministic weights), as the ``policy`` role."""
    rng = np.random.default_rng(0)
    data = np.concatenate([rng.uniform(0, 512, (64, 2)), rng.uniform(0, 512, (64, 4)),
                           rng.uniform(0, 2 * np.pi, (64, 1))], axis=1).astype(np.float32)
    torch.manual_seed(0)
    cfg = DiffusionConfig(obs_dim=5, act_dim=2, horizon=horizon, n_diffusion_steps=3, dim=8,
                          dim_mults=(1, 2))
    model = build_model(cfg, LimitsNormalizer.fit(data)).eval()
    loaded = LoadedDiffusion(model=model, env_id="pusht", env_spec={}, training={},
                             content_hash="sha256:test", path=Path("policy.pt"))
    return Models(loaded={"policy": loaded}, device="cpu")


class _Recording(DiffusionPolicyMethod):
    """The method, keeping every decision's plans."""

    def __init__(self) -> None:
        self.plans: list[np.ndarray] = []

    def decide(self, models, states, formulas, settings, generator):
        d = super().decide(models, states, formulas, settings, generator)
        self.plans.append(d.plans.copy())
        return d


def test_registered_with_its_role_execution_and_settings():
    m = get_method("diffusion-policy")
    assert isinstance(m, DiffusionPolicyMethod)
    assert m.requires == ("policy",) and m.execution == "actions" and not m.open_loop
    assert m.horizon(_policy()) == ACTION_STEPS + 1 == 9
    assert m.settings(4, 1.0) == {"horizon": 16, "action_steps": 8, "replan_every": 8,
                                  "samples": 1}


def test_plans_a_valid_action_chunk_from_the_observation():
    models = _policy()
    states = np.array([[100.0, 120.0, 256.0, 300.0, 0.5], [400.0, 80.0, 200.0, 200.0, 2.0]])
    gen = torch.Generator().manual_seed(0)
    d = get_method("diffusion-policy").decide(models, states, [parse("F p0", PROPS)] * 2, {},
                                              gen)
    assert d.plans.shape == (2, 9, 7)
    np.testing.assert_array_equal(d.plans[:, 0, 2:], states)  # row 0 is the observation
    norm = models["policy"].model.normalizer
    lo, hi = norm.mins.numpy()[:2], norm.maxs.numpy()[:2]
    acts = d.plans[:, :, :2]
    assert np.isfinite(d.plans).all()
    assert (acts >= lo - 1e-3).all() and (acts <= hi + 1e-3).all()
    assert np.isnan(d.scores).all()
    again = get_method("diffusion-policy").decide(
        models, states, [parse("F p0", PROPS)] * 2, {}, torch.Generator().manual_seed(0))
    np.testing.assert_array_equal(again.plans, d.plans)  # a function of the seed


def test_rollout_applies_the_planned_actions_and_replans_every_8_steps():
    models = _policy()
    method = _Recording()
    env = PushTEnv()
    env.reset(seed=3)
    start = env.get_sim_state()
    # G F p0 never progresses to true or false, so the episode runs to the step limit
    # whatever the (untrained) policy does
    spec = EpisodeSpec(key="t#0", task="t", formula=parse("G F p0", PROPS), start=start,
                       seed=0, settings=method.settings(4, 1.0))
    cfg = PlannerConfig(max_steps=20).resolve(method.horizon(models) - 1,
                                              env.max_episode_steps)
    assert cfg.replan_every == 8
    (res,) = run_chunk([spec], method=method, models=models, config=cfg, mode="rollout",
                       envs=[env], act_dim=2)
    assert res.decision_steps == [0, 8, 16]
    for j, t0 in enumerate(res.decision_steps):
        n = min(8, res.steps - t0)
        planned = np.clip(method.plans[j][0, :n, :2], 0, 512).astype(np.float32)
        np.testing.assert_array_equal(res.action[t0:t0 + n], planned)
    # the stored actions replay the stored states in the simulator
    replay = PushTEnv()
    replay.reset(options={"sim_state": start})
    for t in range(res.steps):
        obs = replay.step(res.action[t].astype(np.float64))[0]
        np.testing.assert_allclose(obs, res.obs[t + 1], atol=1e-3)


def test_a_policy_shorter_than_the_executed_chunk_is_refused():
    with pytest.raises(InputError, match="horizon"):
        get_method("diffusion-policy").horizon(_policy(horizon=8))


class _PushPlan(DiffusionPolicyMethod):
    """A scripted plan (no model): the agent enters p0 at row 2 while the block slides onto
    the goal, which it reaches at row 5, and then stays."""

    requires = ()

    def horizon(self, models):
        return 9

    def decide(self, models, states, formulas, settings, generator):
        from doppler_cli.envs.pusht import GOAL_POSE

        plans = np.zeros((len(states), 9, 7))
        for b in range(len(states)):
            for t in range(9):
                agent = (260.0, 255.0) if t >= 2 else (60.0, 60.0)  # p0 is at (260, 255)
                d = max(0.0, 50.0 - 10.0 * t)  # on the goal from row 5
                plans[b, t, 2:] = [*agent, GOAL_POSE[0] + d, GOAL_POSE[1], GOAL_POSE[2]]
        return Decision(plans=plans, scores=np.zeros(len(states)))


@pytest.mark.parametrize(("formula", "end", "steps"), [
    ("F p0", "true", 5),  # satisfied at step 2, runs on with φ = true until the push is done
    ("G ~p0", "false", 2),  # violated: the episode ends at once
])
def test_pusht_episodes_run_on_after_the_formula_until_the_push_is_done(formula, end, steps):
    from doppler_cli.envs.pusht import GOAL_POSE

    env = PushTEnv()
    env.reset(options={"state": [60.0, 60.0, GOAL_POSE[0] + 50.0, GOAL_POSE[1],
                                 GOAL_POSE[2]]})
    spec = EpisodeSpec(key="t#0", task="t", formula=parse(formula, PROPS),
                       start=env.get_sim_state(), seed=0)
    method = _PushPlan()
    cfg = PlannerConfig(max_steps=40).resolve(8, env.max_episode_steps)
    (res,) = run_chunk([spec], method=method, models=Models(loaded={}), config=cfg,
                       mode="planning", envs=[env], act_dim=2)
    assert (res.end, res.steps) == (end, steps)
    assert res.verdict == ("satisfied" if end == "true" else "violated")
