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
