"""The smooth LTL score (LTLDoG-S's guide) against the exact finite-trace verdict.

The reference is the project's semantics: progress the formula over the trace's labels, then
judge what is left with ``verdict(final=True)`` (LTLf: pending U/F/X fail, G holds). Wherever
every margin is clear of the region boundary the smooth score's sign must be that verdict,
nested temporal operators included, which a score judging every subformula from step 0 (the
LTLDoG reference's evaluator) gets wrong.
"""

from __future__ import annotations

import random

import numpy as np
import pytest
import torch

from doppler_cli.envs.regions import RegionSpec, boxes, circles
from doppler_cli.ltl import Formula, parse, progress, verdict
from doppler_cli.ltl.syntax import Always, And, Eventually, Next, Not, Or, Prop, Until
from doppler_cli.models.ltl_score import (
    BIG,
    DEFAULT_TEMPERATURE,
    LTLScore,
    region_margins,
    shape_of,
    smooth_series,
)

PROPS = ["p0", "p1", "p2", "p3"]


@pytest.fixture(autouse=True)
def one_thread():
    old = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(old)


def exact(formula: Formula, trace: list[set[str]]) -> bool:
    phi = formula
    for sigma in trace:
        phi = progress(phi, sigma)
    return verdict(phi, final=True) == "satisfied"


def score_of(formula: Formula, margins: np.ndarray, tau: float = 1e-3) -> float:
    """Smooth value at t = 0 of ``formula`` on margins (T, len(PROPS))."""
    _, props = shape_of(formula)
    m = torch.as_tensor(margins, dtype=torch.float64)
    leaves = m[:, [PROPS.index(p) for p in props]][None]
    return float(smooth_series(formula, leaves, tau)[formula][0, 0])


def random_formula(rng: random.Random, depth: int) -> Formula:
    if depth == 0 or rng.random() < 0.2:
        return Prop(rng.choice(PROPS))
    op = rng.choice(["and", "or", "not", "until", "until", "eventually", "always", "next"])
    a = random_formula(rng, depth - 1)
    if op == "not":
        return Not(a)
    if op == "eventually":
        return Eventually(a)
    if op == "always":
        return Always(a)
    if op == "next":
        return Next(a)
    b = random_formula(rng, depth - 1)
    return {"and": And, "or": Or, "until": Until}[op](a, b)


def clear_margins(rng: random.Random, steps: int, exclusive: bool) -> np.ndarray:
    """Margins with |m| >= 0.05; ``exclusive``: at most one proposition holds per step (the
    envs' disjoint regions), else any subset."""
    m = np.array([[-rng.uniform(0.05, 1.0) for _ in PROPS] for _ in range(steps)])
    for t in range(steps):
        if exclusive:
            k = rng.randrange(len(PROPS) + 1)
            if k < len(PROPS):
                m[t, k] = rng.uniform(0.05, 1.0)
        else:
            for k in range(len(PROPS)):
                if rng.random() < 0.4:
                    m[t, k] = rng.uniform(0.05, 1.0)
    return m


def labels_of(m: np.ndarray) -> list[set[str]]:
    return [{p for p, v in zip(PROPS, row, strict=True) if v >= 0} for row in m]


@pytest.mark.parametrize("exclusive", [True, False])
def test_sign_is_the_exact_verdict_on_random_formulas_and_clear_traces(exclusive):
    rng = random.Random(7 if exclusive else 8)
    n = sat = 0
    for _ in range(1500):
        f = random_formula(rng, rng.randint(1, 4))
        if f.is_const:
            continue
        m = clear_margins(rng, rng.randint(1, 14), exclusive)
        want = exact(f, labels_of(m))
        assert (score_of(f, m) > 0) == want, (str(f), m.round(2).tolist())
        n += 1
        sat += want
    assert n > 1000 and 0.2 < sat / n < 0.8  # both verdicts well represented


def _trace(*steps: str, t_extra: int = 0) -> np.ndarray:
    """Margins for a trace of single visited propositions ('' = none): +0.5 in, -0.5 out."""
    m = -0.5 * np.ones((len(steps) + t_extra, len(PROPS)))
    for t, p in enumerate(steps):
        if p:
            m[t, PROPS.index(p)] = 0.5
    return m


@pytest.mark.parametrize("text, steps, want", [
    # the README's example: p3 then p1 violates (the inner Until must hold from p1 on)
    ("~p0 U (p1 & (~p2 U p3))", ["", "p3", "", "p1", ""], False),
    ("~p0 U (p1 & (~p2 U p3))", ["", "p1", "", "p3", ""], True),
    ("~p0 U (p1 & (~p2 U p3))", ["p1", "p2", "p3"], False),  # p2 before p3, after p1
    ("~p0 U (p1 & (~p2 U p3))", ["p2", "p1", "p3"], True),   # p2 before p1 is allowed
    ("F (p1 & F p2)", ["p2", "", "p1", ""], False),
    ("F (p1 & F p2)", ["p1", "", "p2"], True),
    ("F (p0 & G ~p1)", ["p1", "p0", "", "p2"], True),       # G judged from p0 on
    ("F (p0 & G ~p1)", ["p0", "p1", "p0", ""], True),       # the second p0 works
    ("F (p0 & G ~p1)", ["p0", "", "p1"], False),
    ("G (p0 -> X p1)", ["p0", "p1", "", "p0", "p1"], True),
    ("G (p0 -> X p1)", ["p0", "p1", "p0", ""], False),
    ("p0 U (p1 U p2)", ["p0", "p1", "p1", "p2"], True),
    ("p0 U (p1 U p2)", ["p1", "p0", "p2"], False),
])
def test_nested_temporal_operators_are_judged_from_where_their_parent_reaches_them(
        text, steps, want):
    f = parse(text)
    m = _trace(*steps)
    assert exact(f, labels_of(m)) is want  # the definition (progression + LTLf end)
    assert (score_of(f, m) > 0) is want


def test_judging_the_inner_until_from_step_0_would_be_wrong():
    # ~p0 U (p1 & (~p2 U p3)) on p3 then p1: the inner Until holds at step 0 (p3 at once) but
    # fails at step 1 where p1 holds, so a step-0 judgment calls the trace a success.
    f = parse("~p0 U (p1 & (~p2 U p3))")
    inner = parse("~p2 U p3")
    m = _trace("p3", "p1", "")
    _, props = shape_of(f)
    leaves = torch.as_tensor(m)[:, [PROPS.index(p) for p in props]][None]
    series = smooth_series(f, leaves, 1e-3)
    assert series[inner][0, 0] > 0 and series[inner][0, 1] < 0
    assert series[f][0, 0] < 0 and not exact(f, labels_of(m))


@pytest.mark.parametrize("text, steps, want", [
    ("X p0", ["p0"], False),            # X at the last step: nothing follows
    ("X ~p0", ["p0"], False),           # ... whatever it asks of that step (strong next)
    ("X G p0", ["p1"], False),
    ("~X p0", ["p1"], True),            # the negation (weak next of ~p0) holds
    ("X F p0", ["p1"], False),          # pending F fails
    ("p0 U p1", ["p0", "p0", "p0"], False),   # pending Until fails
    ("~(p0 U p1)", ["p0", "p0"], True),
    ("G p0", ["p0", "p0"], True),
    ("G ~p0", ["p1", "", "p2"], True),
    ("F p2", ["", "", ""], False),
    ("~p1 U p2", ["", "p2", "p1"], True),
])
def test_end_of_trace_follows_the_projects_ltlf_conventions(text, steps, want):
    f = parse(text)
    m = _trace(*steps)
    assert exact(f, labels_of(m)) is want
    assert (score_of(f, m) > 0) is want


def test_score_is_smooth_robustness_of_bounded_bias():
    # tau -> 0 gives the classical robustness: F p0 is the best margin of p0 over the trace
    f = parse("F p0")
    m = np.array([[-0.7, 0, 0, 0], [0.2, 0, 0, 0], [-0.1, 0, 0, 0]])
    for tau, tol in ((1e-3, 1e-2), (0.1, 0.1 * np.log(4) + 1e-6)):
        v = score_of(f, m, tau)
        assert 0.2 - 1e-9 <= v <= 0.2 + tol  # log-sum-exp: max <= smax <= max + tau log n


MAZE = boxes(["p0", "p1", "p2", "p3", "p4", "p5"],
             [(1.95, 1.15), (2.65, 3.15), (1.95, 4.45), (3.45, 1.95), (4.15, 3.65),
              (3.65, 4.45)], 0.25)
PUSHT = circles(["p0", "p1", "p2", "p3"], [(260, 255), (305, 200), (280, 330), (160, 320)],
                [20, 25, 30, 25])


@pytest.mark.parametrize("spec, lo, hi", [(MAZE, 0.5, 5.0), (PUSHT, 100.0, 400.0)])
def test_margins_are_the_regions_signed_margins_and_agree_with_the_labeler(spec: RegionSpec,
                                                                           lo, hi):
    rng = np.random.default_rng(0)
    centers = np.array([r.center for r in spec.regions])
    xy = np.concatenate([rng.uniform(lo, hi, (300, 2)),
                         centers + rng.normal(0, 0.3 * (hi - lo) / 20, (len(centers), 2)),
                         centers])  # exactly at a centre too
    got = region_margins(torch.as_tensor(xy), spec, relative=False).numpy()
    np.testing.assert_allclose(got, spec.margins(xy), atol=1e-9)
    assert np.array_equal(got >= 0, spec.label(xy).astype(bool))
    rel = region_margins(torch.as_tensor(xy), spec).numpy()
    assert np.array_equal(rel >= 0, got >= 0)  # relative units keep the sign


def _walk(rng: np.random.Generator, n: int, t: int) -> np.ndarray:
    """Random walks through the Maze2d regions' area (n, t, 2)."""
    start = rng.uniform(1.0, 5.0, (n, 1, 2))
    return start + np.cumsum(rng.normal(0, 0.35, (n, t, 2)), axis=1)


def test_score_of_positions_has_the_sign_of_the_verdict_of_their_labels():
    rng = np.random.default_rng(1)
    tasks = [parse(s) for s in (
        "~p2 U (p5 & (~p3 U p0))", "~p0 U (p1 & (~p4 U p3))", "~p1 U p3", "F p4",
        "G ~p0", "F (p1 & F p2)", "(~p1 U p3) & G ~p5")]
    xy = _walk(rng, 4000, 12)
    scorer = LTLScore(MAZE, temperature=1e-3)
    marg = MAZE.margins(xy.reshape(-1, 2)).reshape(len(xy), 12, -1)
    clear = (np.abs(marg) > 0.01).all(axis=(1, 2))  # 0.04 in region units
    formulas = [tasks[i % len(tasks)] for i in range(len(xy))]
    got = scorer(formulas, torch.as_tensor(xy)).numpy()
    checked = hits = 0
    for i in np.flatnonzero(clear):
        labs = [set(np.array(MAZE.propositions)[row.astype(bool)]) for row in
                MAZE.label(xy[i])]
        want = exact(formulas[i], labs)
        assert (got[i] > 0) == want, (str(formulas[i]), i)
        checked += 1
        hits += want
    assert checked > 2000 and hits > 100


def test_rows_of_one_shape_batched_together_score_as_each_alone():
    rng = np.random.default_rng(2)
    formulas = [parse(s) for s in ("~p2 U (p5 & (~p3 U p0))", "~p0 U (p1 & (~p4 U p3))",
                                   "~p1 U p3", "F p4", "~p3 U (p2 & (~p1 U p5))", "G ~p2")]
    assert len({shape_of(f)[0] for f in formulas}) == 4
    xy = torch.as_tensor(_walk(rng, len(formulas), 20))
    scorer = LTLScore(MAZE)
    together = scorer(formulas, xy)
    alone = torch.cat([scorer([f], xy[i:i + 1]) for i, f in enumerate(formulas)])
    torch.testing.assert_close(together, alone, rtol=0, atol=1e-6)


def test_gradients_are_finite_everywhere_even_at_centres_and_far_away():
    centers = torch.tensor([r.center for r in PUSHT.regions], dtype=torch.float64)
    xy = torch.cat([centers[None].repeat(3, 1, 1),                    # exactly at the centres
                    torch.full((3, 4, 2), 1e4, dtype=torch.float64),  # far from everything
                    torch.rand(3, 4, 2, dtype=torch.float64) * 512])
    xy.requires_grad_(True)
    formulas = [parse(s) for s in ("~p0 U (p1 & (~p2 U p3))", "G ~p1", "F p2", "X X X X X p0",
                                   "p0 | ~p0", "F (p1 & X G ~p2)")] * 3
    for tau in (1e-3, DEFAULT_TEMPERATURE, 1.0):
        s = LTLScore(PUSHT, temperature=tau)(formulas[:len(xy)], xy)
        (g,) = torch.autograd.grad(s.sum(), xy)
        assert torch.isfinite(s).all() and torch.isfinite(g).all()
        assert (s.abs() <= BIG + 10).all()


def test_until_recursion_and_its_hand_written_gradient_match_the_definition():
    from doppler_cli.models.ltl_score import _SoftUntil

    def reference(a, b, tau):  # u_t = smax(b_t, smin(a_t, u_{t+1})), u_T = -BIG, by autograd
        col = torch.full_like(a[:, 0], -BIG)
        cols = [col]
        for t in range(a.shape[1] - 1, -1, -1):
            m = -torch.logaddexp(-a[:, t] / tau, -col / tau) * tau
            col = torch.logaddexp(b[:, t] / tau, m / tau) * tau
            cols.append(col)
        return torch.stack(cols[::-1], 1)

    gen = torch.Generator().manual_seed(0)
    a = torch.randn(4, 9, dtype=torch.float64, generator=gen).requires_grad_(True)
    b = torch.randn(4, 9, dtype=torch.float64, generator=gen).requires_grad_(True)
    w = torch.randn(4, 10, dtype=torch.float64, generator=gen)
    for tau in (0.05, 0.3, 2.0):
        got = _SoftUntil.apply(a, b, tau)
        want = reference(a, b, tau)
        torch.testing.assert_close(got, want, rtol=0, atol=1e-12)
        g_got = torch.autograd.grad((got * w).sum(), (a, b))
        g_want = torch.autograd.grad((want * w).sum(), (a, b))
        for x, y in zip(g_got, g_want, strict=True):
            torch.testing.assert_close(x, y, rtol=1e-9, atol=1e-12)
    assert torch.autograd.gradcheck(lambda a, b: _SoftUntil.apply(a, b, 0.3), (a, b))


def test_guidance_gradient_points_into_the_region_to_reach():
    # F p0 from outside: the gradient moves the closest step toward p0's square
    xy = torch.tensor([[[1.0, 1.0], [1.2, 1.1], [1.4, 1.0]]], requires_grad=True)
    s = LTLScore(MAZE)([parse("F p0")], xy)
    (g,) = torch.autograd.grad(s.sum(), xy)
    toward = torch.tensor(MAZE.regions[0].center) - xy[0, 2].detach()
    assert float(g[0, 2] @ toward) > 0


def test_bad_input_is_a_one_line_input_error():
    from doppler_cli.errors import InputError

    with pytest.raises(InputError, match="proposition 'q9' .* has no region"):
        LTLScore(MAZE)([parse("F q9")], torch.zeros(1, 3, 2))
    with pytest.raises(InputError, match="temperature"):
        LTLScore(MAZE, temperature=0.0)
