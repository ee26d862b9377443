"""The receding-horizon loop: when episodes end, the label convention, replanning, batching,
perturbations and determinism (scripted proposers; no trained model)."""

from __future__ import annotations

import numpy as np
import pytest
from planning_stubs import FanMethod, LineMethod

from doppler_cli.envs.registry import make
from doppler_cli.ltl import parse, progress
from doppler_cli.planning.perturb import PerturbConfig, avoided, perturb
from doppler_cli.planning.planner import EpisodeSpec, PlannerConfig, run_chunk, run_episodes
from doppler_cli.planning.starts import start_state, start_states

P0 = (1.95, 1.15)  # maze2d-medium regions
P3 = (3.45, 1.95)
START = np.array([1.95, 2.0, 0.0, 0.0])  # free, 0.6 above p0's edge
K = 7


@pytest.fixture(scope="module")
def env():
    e = make("maze2d-medium")
    yield e
    e.close()


def _spec(formula: str, start=START, key: str = "t:1#0", seed: int = 0) -> EpisodeSpec:
    return EpisodeSpec(key=key, task=key.split("#")[0], formula=parse(formula), start=start,
                       seed=seed, settings={})


def _config(**kw) -> PlannerConfig:
    return PlannerConfig(**kw).resolve(K, 600)


def _run(method, specs, no_models, env, mode="planning", **kw):
    envs = [env] if mode == "planning" else [make("maze2d-medium") for _ in specs]
    try:
        return run_chunk(specs, method=method, models=no_models, config=_config(**kw),
                         mode=mode, envs=envs, act_dim=2)
    finally:
        if mode == "rollout":
            for e in envs:
                e.close()


def _has(labels: np.ndarray, p: int) -> np.ndarray:
    return labels[:, p].astype(bool)


def test_episode_ends_exactly_when_the_formula_becomes_true(no_models, env):
    (r,) = _run(LineMethod(P0), [_spec("~p3 U p0")], no_models, env)
    inside = _has(r.labels, 0)
    assert r.end == "true" and r.verdict == "satisfied"
    assert inside[-1] and not inside[:-1].any()  # stopped at the first state in p0
    assert r.steps == len(r.obs) - 1 == int(np.argmax(inside))
    assert r.final_formula == "true"


def test_episode_ends_exactly_when_the_formula_becomes_false(no_models, env):
    (r,) = _run(LineMethod(P0), [_spec("~p0 U p3")], no_models, env)
    assert r.end == "false" and r.verdict == "violated"
    assert _has(r.labels, 0)[-1] and not _has(r.labels, 0)[:-1].any()
    # the trace the results record reproduces the verdict (anyone can recheck it)
    phi = parse("~p0 U p3")
    for row in r.labels:
        phi = progress(phi, {f"p{j}" for j in np.flatnonzero(row)})
    assert str(phi) == "false"


def test_open_at_the_step_limit_is_judged_by_final_semantics(no_models, env):
    still = LineMethod(START[:2])  # stands still
    until, always = _run(still, [_spec("~p3 U p0", key="a:1#0"), _spec("G ~p3", key="b:1#0")],
                         no_models, env, max_steps=20)
    assert until.steps == always.steps == 20
    assert until.end == "open" and until.verdict == "violated"  # pending Until fails
    assert always.end == "open" and always.verdict == "satisfied"  # G holds


def test_the_start_label_is_progressed_first(no_models, env):
    inside_p0 = np.array([P0[0], P0[1], 0.0, 0.0])
    (r,) = _run(LineMethod(P0), [_spec("~p3 U p0", start=inside_p0)], no_models, env)
    assert r.steps == 0 and r.verdict == "satisfied" and r.replans == 0


def test_replans_every_k_steps_by_default_and_every_n_when_asked(no_models, env):
    far = (5.0, 5.0)
    (r,) = _run(LineMethod(far), [_spec("~p3 U p0")], no_models, env, max_steps=30)
    assert r.decision_steps == [0, 7, 14, 21, 28]
    (r,) = _run(LineMethod(far), [_spec("~p3 U p0")], no_models, env, max_steps=30,
                replan_every=3)
    assert r.decision_steps == list(range(0, 30, 3))


def test_decisions_are_batched_across_episodes(no_models, env):
    method = LineMethod(P0)
    starts = [START + np.array([0.0, 0.05 * j, 0.0, 0.0]) for j in range(5)]
    specs = [_spec("~p3 U p0", start=s, key=f"t:1#{j}") for j, s in enumerate(starts)]
    results = _run(method, specs, no_models, env)
    assert method.calls[0] == 5  # one call for all five episodes
    assert sum(method.calls) == sum(r.replans for r in results)
    assert all(r.verdict == "satisfied" for r in results)


def test_a_perturbation_triggers_a_replan_at_once(no_models, env):
    cfg = PerturbConfig(count=1, window=(5, 5), near=0.0)
    (r,) = _run(LineMethod(P0), [_spec("~p3 U p0")], no_models, env, mode="rollout",
                perturb=cfg, max_steps=40)
    (e,) = r.perturbations
    assert e.step == 5 and r.perturbed[5] == 1 and r.perturbed.sum() == 1
    assert np.allclose(r.obs[6, :2], e.target, atol=1e-6)  # row 6 is where it landed
    assert np.all(r.action[5] == 0)  # the teleport was no action
    assert r.decision_steps[:2] == [0, 6]  # replanned at the very next step, not at k = 7
    # without the perturbation the same episode replans at 0, 7, 14, ...
    (q,) = _run(LineMethod(P0), [_spec("~p3 U p0")], no_models, env, mode="rollout",
                max_steps=40)
    assert q.decision_steps[:2] == [0, 7] and not q.perturbations


def test_perturbation_near_an_avoided_region(env):
    phi = parse("~p3 U p0")
    assert avoided(phi, env.region_spec.propositions) == ["p3"]
    rng = np.random.default_rng(0)
    obs, _ = env.reset(options={"position": START[:2]})
    for _ in range(10):
        new, event = perturb(env, obs, phi, PerturbConfig(near=1.0), rng, step=3)
        assert event.near == "p3" and event.step == 3
        margin = env.region_spec.regions[3].signed_margin(new[None, :2])[0]
        assert -0.25 - 1e-9 <= margin <= -0.05 + 1e-9  # just outside p3
        assert not env.label(new[None]).any() and bool(env.is_free(new[None, :2])[0])


def test_a_move_near_the_office_door_keeps_the_robot_inside_the_room():
    # the ring round the door (north wall) reaches past the wall: the robot must still land
    # on a pose it can stand on, not outside the room or in the wall
    office = make("quadruped-office")
    try:
        phi = parse("~door U (corridor & (~table U seat))", office.region_spec.propositions)
        assert avoided(phi, office.region_spec.propositions) == ["door"]
        x0, x1, y0, y1 = office.room.bounds
        obs, _ = office.reset(seed=0)
        for i in range(40):
            new, event = perturb(office, obs, phi, PerturbConfig(near=1.0),
                                 np.random.default_rng(i), step=5)
            assert event.near == "door"
            assert x0 <= new[0] <= x1 and y0 <= new[1] <= y1
            office.step(np.zeros(3))  # the physics finds no overlap to push out of
            assert office.base_contacts() == 0
            assert not office.label(new[None]).any()
    finally:
        office.close()


def test_rollout_is_deterministic_and_seeded(no_models):
    cfg = _config(perturb=PerturbConfig(count=2), control_noise=0.1, max_steps=60, batch=2)
    specs = [_spec("~p3 U p0", key=f"t:1#{j}", start=START + [0, 0.1 * j, 0, 0])
             for j in range(3)]

    def run(seed):
        out = list(run_episodes([EpisodeSpec(**{**s.__dict__, "seed": seed}) for s in specs],
                                method=LineMethod(P0), models=no_models, config=cfg,
                                mode="rollout", make_env=lambda: make("maze2d-medium"),
                                act_dim=2))
        return np.concatenate([r.obs for r in out])

    a, b, c = run(0), run(0), run(1)
    assert a.tobytes() == b.tobytes()
    assert a.shape != c.shape or a.tobytes() != c.tobytes()


def test_starts_are_seeded_per_task_not_per_planner_seed(env):
    f, g = parse("~p3 U p0"), parse("~p0 U p3")
    a = start_states(env, f, 4)
    assert all(np.array_equal(x, y) for x, y in zip(a, start_states(env, f, 4), strict=True))
    assert np.array_equal(start_states(env, f, 6)[3], a[3])  # more starts keep the first ones
    assert not np.array_equal(start_state(env, g, 0), a[0])  # another task, other starts
    assert not np.array_equal(start_state(env, f, 0, starts_seed=1), a[0])
    for s in a:
        obs = env.set_sim_state(s)
        assert not env.label(obs[None]).any() and np.all(obs[2:] == 0)


@pytest.mark.parametrize("env_id, formula", [("pusht", "~p1 U p0"),
                                             ("quadruped-lab", "~table U door")])
def test_a_start_does_not_depend_on_the_envs_history(env_id, formula):
    # DESIGN §7.1: every method, seed and run sees the same starts. PushT draws the block pose
    # and the quadruped its yaw at reset, so an env whose generator was used differently
    # (another process, another task first) must still give the same start.
    fresh = start_state(make(env_id), formula, 2)
    used = make(env_id)
    used.reset()
    used.reset(seed=123)
    assert np.array_equal(start_state(used, formula, 2), fresh)


def test_config_refuses_impossible_settings():
    with pytest.raises(ValueError, match="replan-every"):
        PlannerConfig(replan_every=8).resolve(K, 600)
    cfg = PlannerConfig().resolve(K, 600)
    assert (cfg.replan_every, cfg.max_steps, cfg.episode_limit) == (7, 350, 600)


def test_the_envs_budgets_apply_only_where_no_limit_is_given():
    assert PlannerConfig().resolve(K, 600, option_budget=3).max_steps == 3 * K
    assert PlannerConfig().resolve(K, 600, step_budget=40).max_steps == 40
    assert PlannerConfig(max_options=2).resolve(K, 600, step_budget=40).max_steps == 2 * K
    assert PlannerConfig(max_steps=9).resolve(K, 600, option_budget=3, step_budget=40
                                              ).max_steps == 9


def _select_spec(formula: str, select: str) -> EpisodeSpec:
    return EpisodeSpec(key="t:1#0", task="t:1", formula=parse(formula), start=START, seed=0,
                       settings={"select": select})


@pytest.mark.parametrize("mode", ["planning", "rollout"])
def test_progress_selection_takes_the_option_whose_labels_progress_the_formula(
        no_models, env, mode):
    # The critic values staying put (1.0) over heading into p0 (0.0); one option of the line
    # reaches p0, 0.6 below the start.
    fan = FanMethod([START[:2], P0], [1.0, 0.0], speed=0.15)
    (by_critic,) = _run(fan, [_select_spec("F p0", "critic")], no_models, env, mode,
                        max_steps=40)
    (by_progress,) = _run(fan, [_select_spec("F p0", "progress")], no_models, env, mode,
                          max_steps=40)
    assert by_critic.end == "open" and by_critic.verdict == "violated"
    assert by_progress.end == "true" and by_progress.verdict == "satisfied"
    assert by_progress.scores[0] == 0.0  # the chosen candidate's own value is recorded


def test_progress_selection_is_the_critics_where_no_option_changes_the_formula(no_models, env):
    fan = FanMethod([START[:2], (START[0] + 0.1, START[1])], [0.0, 1.0])
    a, b = (_run(fan, [_select_spec("F p3", s)], no_models, env, max_steps=20)[0]
            for s in ("critic", "progress"))
    np.testing.assert_array_equal(a.obs, b.obs)
    assert a.scores == b.scores == [1.0] * len(a.scores)


def test_an_unknown_option_selection_is_refused(no_models, env):
    with pytest.raises(ValueError, match="option selection"):
        _run(LineMethod(P0), [_select_spec("F p0", "nearest")], no_models, env)


def test_progress_selection_needs_the_candidates(no_models, env):
    with pytest.raises(ValueError, match="candidate options"):
        _run(LineMethod(P0), [_select_spec("F p0", "progress")], no_models, env)
