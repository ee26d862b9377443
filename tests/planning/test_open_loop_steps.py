"""``--open-loop-steps``: the open-loop baselines' execution protocol (planning.planner).

``plan`` (the default, absent from the records): the one plan is executed until its rows run
out. ``limit`` (the LTLDoG / Diffuser reference scripts): in the simulator the plan is tracked
for the env's episode limit and, after its last row, the controller's target is the last
planned position at rest; planning mode judges the plan as sampled either way.
"""

from __future__ import annotations

import numpy as np
import pytest
from planning_stubs import LineMethod

from doppler_cli.envs.registry import make
from doppler_cli.errors import InputError
from doppler_cli.ltl import parse
from doppler_cli.planning.baselines.diffuser import open_loop_steps_setting
from doppler_cli.planning.methods import Models, get_method
from doppler_cli.planning.planner import (
    EpisodeSpec,
    PlannerConfig,
    hold_target,
    run_episodes,
    velocity_dims,
)

ENV = "maze2d-medium"
H = 12  # the stub plan's rows: 11 executed steps
LIMIT = 30  # a short episode limit, so the held part is quick to run
START = np.array([1.95, 2.0, 0.0, 0.0])
TARGET = (3.45, 1.95)  # far enough that the plan ends while still moving


class OpenLine(LineMethod):
    open_loop = True


class Tracked:
    """A maze2d env whose tracking controller records every target it is handed."""

    def __init__(self) -> None:
        self.env = make(ENV)
        self.targets: list[np.ndarray] = []

    def __getattr__(self, name):
        return getattr(self.env, name)

    def track(self, obs, target):
        self.targets.append(np.array(target, dtype=np.float64))
        return self.env.track(obs, target)


def _run(settings, mode="rollout", formula="F (p0 & p1)"):
    """One episode of the stub from START; returns (result, tracked env, the stub's plan)."""
    method = OpenLine(target=TARGET, horizon=H)
    spec = EpisodeSpec(key="t:1#0", task="t:1", formula=parse(formula), start=START, seed=0,
                       settings=settings)
    config = PlannerConfig(episode_limit=LIMIT).resolve(H - 1, 600, True)
    envs: list[Tracked] = []

    def make_env():
        envs.append(Tracked())
        return envs[-1]

    (r,) = list(run_episodes([spec], method=method, models=Models(loaded={}, device="cpu"),
                             config=config, mode=mode, make_env=make_env, act_dim=2))
    plan = OpenLine(target=TARGET, horizon=H).decide(None, START[None], [], {}, None).plans[0]
    for e in envs:
        e.env.close()
    return r, envs[0], plan


@pytest.mark.parametrize("settings", [{}, {"open_loop_steps": "plan"}])
def test_by_default_the_episode_stops_when_the_plan_runs_out(settings):
    r, env, plan = _run(settings)
    assert r.decision_steps == [0] and r.end == "open"
    assert r.steps == H - 1 and len(env.targets) == H - 1  # F (p0 & p1) never decides
    for t, target in enumerate(env.targets):  # each step tracks the plan's next row
        np.testing.assert_array_equal(target, plan[t + 1, 2:])


def test_limit_tracks_for_the_episode_limit_holding_the_last_waypoint():
    r, env, plan = _run({"open_loop_steps": "limit"})
    assert r.decision_steps == [0]  # still one plan per episode
    assert r.steps == LIMIT and len(env.targets) == LIMIT
    assert r.verdict == "violated"  # judged (LTLf) on all LIMIT executed steps
    assert np.any(plan[-1, 4:] != 0)  # the plan's last row is still moving ...
    for t, target in enumerate(env.targets):
        if t < H - 1:
            np.testing.assert_array_equal(target, plan[t + 1, 2:])
        else:  # ... the held target is its position at rest
            np.testing.assert_array_equal(target, [plan[-1, 2], plan[-1, 3], 0.0, 0.0])
    # the robot settles near the last waypoint (the PD controller holds it there)
    assert np.linalg.norm(r.obs[-1, :2] - plan[-1, 2:4]) < 0.1


def test_planning_mode_judges_the_plan_as_sampled_under_limit():
    r, env, plan = _run({"open_loop_steps": "limit"}, mode="planning")
    assert r.steps == H - 1
    # rows 1.. are the plan's own states (row 0 is the start)
    np.testing.assert_allclose(r.obs[1:], plan[1:, 2:].astype(np.float32))


def test_hold_target_zeroes_actions_and_velocities_only():
    row = np.array([0.5, -0.5, 1.0, 2.0, 0.3, -0.4])
    np.testing.assert_array_equal(hold_target(row, 2, (2, 3)), [0, 0, 1.0, 2.0, 0, 0])
    np.testing.assert_array_equal(hold_target(row, 0, ()), row)  # PushT: no velocities


@pytest.mark.parametrize("env_id,dims", [("maze2d-medium", (2, 3)), ("pusht", ()),
                                         ("quadruped-lab", (3, 4, 5))])
def test_velocity_dims_by_the_envs_obs_names(env_id, dims):
    env = make(env_id)
    try:
        assert velocity_dims(env) == dims
    finally:
        env.close()


def test_the_setting_is_recorded_only_when_not_the_default_and_only_for_open_loop():
    assert open_loop_steps_setting(get_method("diffuser"), "plan") == {}
    for name in ("diffuser", "ltldog-s", "ltldog-r"):
        assert open_loop_steps_setting(get_method(name), "limit") == {"open_loop_steps": "limit"}
    with pytest.raises(InputError, match="replans"):
        open_loop_steps_setting(get_method("doppler"), "limit")
    with pytest.raises(InputError, match="must be one of"):
        open_loop_steps_setting(get_method("diffuser"), "forever")
