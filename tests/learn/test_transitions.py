"""Option rewards, dones and φ_k from the closure table vs direct step-by-step progression."""

from __future__ import annotations

import numpy as np
import pytest

from doppler_cli.learn.transitions import (
    TransitionTable,
    monte_carlo_outcomes,
    progress_windows,
    unique_sequences,
    window_assignments,
)
from doppler_cli.ltl import FALSE, TRUE, build_closure, maze2d_task_set, parse, progress

PROPS = ["p0", "p1", "p2", "p3", "p4", "p5"]
GAMMA = 0.9  # far from 1, so a wrong discount exponent shows


def _direct(formula, trace, gamma):
    """The definition: progress step by step with ``ltl.progress``, the paper's reward,
    γ^t discounting, stopping at true/false."""
    f, total = formula, 0.0
    if f is TRUE or f is FALSE:
        return 0.0, True, f
    for t, sigma in enumerate(trace):
        g = progress(f, sigma)
        if g is TRUE:
            return total + gamma**t, True, g
        if g is FALSE:
            return total - gamma**t, True, g
        f = g
    return total, False, f


@pytest.fixture(scope="module")
def closure():
    # 40 of the paper's Maze2d training tasks plus G and X formulas (not idempotent on
    # repeated assignments, so a table shortcut that assumed it would fail).
    tasks = list(maze2d_task_set(seed=0).train)[:40]
    return build_closure(tasks + ["G ~p3", "F (p1 & X p2)"], PROPS)


def _random_labels(rng, T, P, p_region=0.35):
    """Exclusive labels with long-ish runs, so windows enter and leave regions."""
    lab = np.zeros((T, P), dtype=np.uint8)
    t = 0
    while t < T:
        run = int(rng.integers(1, 6))
        if rng.random() < p_region:
            lab[t:t + run, rng.integers(P)] = 1
        t += run
    return lab


def test_table_equals_direct_progression(closure):
    rng = np.random.default_rng(0)
    k = 9
    labels = _random_labels(rng, 400, len(PROPS))
    assign = closure.assignment_indices(labels)
    starts = rng.integers(0, len(labels) - k - 1, size=60)
    formulas = rng.integers(0, len(closure), size=25)
    wa = window_assignments(assign, starts, k)
    tr = progress_windows(closure, formulas[None, :], wa[:, None, :], GAMMA)
    assert tr.reward.shape == (60, 25)
    table = TransitionTable.build(closure, assign, starts, k, GAMMA)
    tr_r, tr_d, tr_n = table.lookup(np.repeat(np.arange(60), 25).reshape(60, 25),
                                    np.broadcast_to(formulas, (60, 25)))
    for i, s in enumerate(starts):
        # Labels of rows s+1..s+k: the states the option reaches (module docstring).
        trace = [{p for p, v in zip(PROPS, labels[s + 1 + t], strict=True) if v}
                 for t in range(k)]
        for j, fi in enumerate(formulas):
            r, done, phi_k = _direct(closure.formulas[fi], trace, GAMMA)
            assert tr.reward[i, j] == pytest.approx(r, abs=1e-12)
            assert tr.done[i, j] == done
            assert closure.formulas[tr.next_formula[i, j]] is phi_k
            assert tr_r[i, j] == pytest.approx(r, abs=1e-6)
            assert tr_d[i, j] == done and tr_n[i, j] == tr.next_formula[i, j]


def test_entering_an_avoided_region_is_minus_one_and_done():
    c = build_closure(["~p0 U p1"], ["p0", "p1"])
    f = c.index("~p0 U p1")
    k = 6
    labels = np.zeros((k + 1, 2), dtype=np.uint8)
    labels[0, 0] = 1  # the START state's label is not counted (it was consumed on arrival)
    labels[4, 0] = 1  # the option enters p0 at its 4th step (row 4 = t 3)
    labels[5, 1] = 1  # ... and p1 afterwards, which no longer matters
    wa = window_assignments(c.assignment_indices(labels), np.array([0]), k)
    tr = progress_windows(c, f, wa, GAMMA)
    assert tr.reward[0] == pytest.approx(-GAMMA**3)
    assert tr.done[0] and tr.next_formula[0] == c.false_index and tr.steps[0] == 4
    # reaching p1 first is +γ^t and done at true
    labels[4, 0] = 0
    wa = window_assignments(c.assignment_indices(labels), np.array([0]), k)
    tr = progress_windows(c, f, wa, GAMMA)
    assert tr.reward[0] == pytest.approx(GAMMA**4) and tr.done[0]
    assert tr.next_formula[0] == c.true_index


def test_open_window_keeps_formula_and_terminal_formulas_are_absorbing():
    c = build_closure(["~p0 U (p1 & (~p0 U p2))"], ["p0", "p1", "p2"])
    wa = np.zeros((1, 5), dtype=np.int64)
    wa[0, 2] = c.assignment_index({"p1"})
    f0 = c.index("~p0 U (p1 & (~p0 U p2))")
    tr = progress_windows(c, f0, wa, GAMMA)
    assert not tr.done[0] and tr.reward[0] == 0.0
    # p1 holds and ~p0 too, so the Until may still be met later: prog keeps the disjunction
    expected = progress(parse("~p0 U (p1 & (~p0 U p2))"), {"p1"})
    assert str(expected) == "(~p0 U (p1 & (~p0 U p2))) | (~p0 U p2)"
    assert c.formulas[tr.next_formula[0]] is expected
    tr = progress_windows(c, np.array([c.true_index, c.false_index]), wa, GAMMA)
    assert tr.done.all() and (tr.reward == 0).all() and (tr.steps == 0).all()


def test_unique_sequences_roundtrip():
    rng = np.random.default_rng(1)
    a = rng.integers(0, 3, size=(500, 7)).astype(np.int8)
    a[::2] = 0
    u, inv = unique_sequences(a)
    np.testing.assert_array_equal(u[inv], a)
    assert len(u) == len({tuple(r) for r in a})


def test_monte_carlo_outcome_follows_the_episode_to_its_end():
    c = build_closure(["~p0 U p1"], ["p0", "p1"])
    f = c.index("~p0 U p1")
    labels = np.zeros((30, 2), dtype=np.uint8)
    labels[12, 1] = 1  # episode 0 (rows 0..19) reaches p1 at row 12
    labels[25, 0] = 1  # episode 1 (rows 20..29) enters p0 at row 25
    assign = c.assignment_indices(labels)
    ends = np.array([20, 30])
    out = monte_carlo_outcomes(c, assign, ends, np.array([2, 12, 21, 26]),
                               np.full(4, f), GAMMA)
    assert out.reward[0] == pytest.approx(GAMMA**9) and out.done[0]
    assert not out.done[1] and out.reward[1] == 0.0  # start label not counted; nothing after
    assert out.reward[2] == pytest.approx(-(GAMMA**3)) and out.done[2]
    assert not out.done[3]


# -- PushT: the formula AND the push (combined reward, true open until the push is done) ------
def _pusht_closure():
    return build_closure(["~p1 U p0", "F p2"], ["p0", "p1", "p2", "p3"])


def _block_obs(poses):
    """PushT obs rows (agent xy, block xy, angle) for block poses, agent parked far away."""
    poses = np.asarray(poses, dtype=np.float64)
    return np.concatenate([np.full((len(poses), 2), 60.0), poses], axis=1)


def _reward_of(pose):
    """The definition: clip(coverage / 0.95, 0, 1) with the scalar polygon clipper."""
    from doppler_cli.envs import pusht_geometry as geom
    from doppler_cli.envs.pusht import GOAL_POSE

    return min(max(geom.coverage(tuple(pose), GOAL_POSE) / 0.95, 0.0), 1.0)


def test_vectorized_task_reward_equals_the_scalar_coverage():
    from doppler_cli.envs.pusht import GOAL_POSE, task_reward

    rng = np.random.default_rng(3)
    poses = np.stack([rng.uniform(150, 360, 400), rng.uniform(150, 360, 400),
                      rng.uniform(-7, 7, 400)], axis=1)
    poses[0] = GOAL_POSE  # exact goal: coverage 1
    got = task_reward(_block_obs(poses))
    want = np.array([_reward_of(p) for p in poses])
    np.testing.assert_allclose(got, want, atol=1e-12)
    assert got[0] == 1.0 and (got > 0).any() and (got == 0).any()


def test_combined_reward_adds_weighted_push_progress_and_true_stays_open():
    from doppler_cli.envs.pusht import GOAL_POSE, task_reward

    closure = _pusht_closure()
    k, gamma, w = 3, GAMMA, 0.5
    g = np.array(GOAL_POSE)
    # One episode of 8 rows: the block slides onto the goal (rows 4..7 exactly on it).
    poses = np.array([g + [60, 0, 0], g + [45, 0, 0], g + [30, 0, 0], g + [15, 0, 0],
                      g, g, g, g])
    obs = _block_obs(poses)
    labels = np.zeros((8, 4), np.uint8)
    labels[2, 0] = 1  # the agent enters p0 at row 2: "~p1 U p0" becomes true there
    assign = closure.assignment_indices(labels)
    starts = np.arange(0, 8 - k)
    rows = task_reward(obs)
    table = TransitionTable.build(closure, assign, starts, k, gamma, task_rewards=rows,
                                  task_weight=w)
    plain = TransitionTable.build(closure, assign, starts, k, gamma)
    until = closure.index(parse("~p1 U p0", closure.propositions))
    t_idx = closure.true_index
    for i in starts:
        for f in (until, t_idx):
            r, d, nxt = table.lookup(np.array([i]), np.array([f]))
            r0, _, nxt0 = plain.lookup(np.array([i]), np.array([f]))
            progress_ = _reward_of(poses[i + k]) - _reward_of(poses[i])
            assert r[0] == pytest.approx(float(r0[0]) + w * progress_, abs=1e-6)
            assert nxt[0] == nxt0[0]  # the formula part is the LTL's
            # done: never at true unless the push is finished at the window's end
            finished = _reward_of(poses[i + k]) >= 1.0
            assert bool(d[0]) == (int(nxt[0]) == closure.false_index
                                  or (int(nxt[0]) == t_idx and finished))
    # window 0 satisfies the formula (+1 at step 2, γ^1) and pushes; not done (push unfinished)
    r, d, nxt = table.lookup(np.array([0]), np.array([until]))
    assert int(nxt[0]) == t_idx and not d[0]
    assert r[0] == pytest.approx(gamma + w * (_reward_of(poses[3]) - _reward_of(poses[0])),
                                 abs=1e-6)
    # from true, a window that ends on the goal is done; its reward is the push alone
    r, d, _ = table.lookup(np.array([1]), np.array([t_idx]))
    assert d[0] and r[0] == pytest.approx(w * (1.0 - _reward_of(poses[1])), abs=1e-6)
    assert r.dtype == np.float32


def test_zero_weight_is_bit_identical_to_the_ltl_table(closure):
    rng = np.random.default_rng(5)
    labels = _random_labels(rng, 300, len(PROPS))
    assign = closure.assignment_indices(labels)
    starts = np.arange(0, 300 - 8)
    a = TransitionTable.build(closure, assign, starts, 7, GAMMA)
    b = TransitionTable.build(closure, assign, starts, 7, GAMMA,
                              task_rewards=rng.uniform(size=300), task_weight=0.0)
    w = rng.integers(0, len(starts), 500)
    f = rng.integers(0, len(closure), 500)
    for x, y in zip(a.lookup(w, f), b.lookup(w, f), strict=True):
        assert x.dtype == y.dtype and x.tobytes() == y.tobytes()
    assert b.task is None


def test_satisfied_phase_rewards_the_push_under_true_only():
    from doppler_cli.envs.pusht import GOAL_POSE, task_reward

    closure = _pusht_closure()
    k, w = 3, 0.5
    g = np.array(GOAL_POSE)
    poses = np.array([g + [60, 0, 0], g + [45, 0, 0], g + [30, 0, 0], g + [15, 0, 0],
                      g, g, g, g])
    labels = np.zeros((8, 4), np.uint8)
    labels[2, 0] = 1
    assign = closure.assignment_indices(labels)
    starts = np.arange(0, 8 - k)
    rows = task_reward(_block_obs(poses))
    kw = dict(task_rewards=rows, task_weight=w)
    always = TransitionTable.build(closure, assign, starts, k, GAMMA, **kw)
    after = TransitionTable.build(closure, assign, starts, k, GAMMA, task_phase="satisfied", **kw)
    plain = TransitionTable.build(closure, assign, starts, k, GAMMA)
    until = closure.index(parse("~p1 U p0", closure.propositions))
    t_idx = closure.true_index
    for i in starts:
        # before the formula is satisfied: the LTL reward alone, done and φ_k as with pushing
        r, d, nxt = after.lookup(np.array([i]), np.array([until]))
        r0, _, nxt0 = plain.lookup(np.array([i]), np.array([until]))
        _, d1, _ = always.lookup(np.array([i]), np.array([until]))
        assert r[0] == pytest.approx(float(r0[0]), abs=1e-7) and nxt[0] == nxt0[0]
        assert d[0] == d1[0]
        # under true: the push's progress, as with phase "always"
        r, d, _ = after.lookup(np.array([i]), np.array([t_idx]))
        r1, d1, _ = always.lookup(np.array([i]), np.array([t_idx]))
        assert r[0] == pytest.approx(w * (_reward_of(poses[i + k]) - _reward_of(poses[i])),
                                     abs=1e-6)
        assert r[0] == r1[0] and d[0] == d1[0]
    with pytest.raises(ValueError, match="task_phase"):
        TransitionTable.build(closure, assign, starts, k, GAMMA, task_phase="later", **kw)


def test_task_reward_weights_per_env():
    from doppler_cli.errors import InputError
    from doppler_cli.learn.train_critic import resolve_config, with_task_reward

    cfg = resolve_config("tiny")
    assert with_task_reward(cfg, "maze2d-medium").task_reward_weight == 0.0
    assert with_task_reward(cfg, "quadruped-lab").task_reward_weight == 0.0
    assert with_task_reward(cfg, "pusht").task_reward_weight == 0.5
    assert with_task_reward(resolve_config("tiny", {"task_reward_weight": 2.0}),
                            "pusht").task_reward_weight == 2.0
    with pytest.raises(InputError, match="no task reward"):
        with_task_reward(resolve_config("tiny", {"task_reward_weight": 1.0}), "maze2d-medium")
    with pytest.raises(InputError, match="task-reward-weight"):
        resolve_config("tiny", {"task_reward_weight": -1.0})
    with pytest.raises(InputError, match="--task-reward-phase"):
        resolve_config("tiny", {"task_reward_phase": "later"})
    after = resolve_config("tiny", {"task_reward_phase": "satisfied"})
    assert with_task_reward(after, "pusht").task_reward_phase == "satisfied"
    with pytest.raises(InputError, match="without a task reward"):
        with_task_reward(after, "quadruped-lab")
