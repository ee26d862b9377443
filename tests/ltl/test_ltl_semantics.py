"""Progression against direct, independent evaluations of the formula on the trace.

``holds`` and ``ltlf_holds`` (in ltl_reference.py) evaluate the raw formula recursively over
the trace positions; the formula under test is parsed from the raw formula's text, so the
parser, the simplifying constructors, the normal form and progression are all checked.
"""

from __future__ import annotations

from hypothesis import assume, given, settings
from hypothesis import strategies as st
from ltl_reference import (
    PROPS,
    RAW_FORMULAS,
    RAW_NO_CONSTANTS,
    TRACES,
    degenerate,
    has_next,
    holds,
    ltlf_holds,
    render,
)

from doppler_cli.ltl import (
    FALSE,
    TRUE,
    build_closure,
    parse,
    progress,
    progress_naive,
    progress_trace,
    verdict,
)

SETTINGS = settings(max_examples=500, derandomize=True, deadline=None)
X_FREE = RAW_FORMULAS.filter(lambda r: not has_next(r))
NON_EMPTY = TRACES.filter(bool)


def expected(value: bool) -> str:
    return "satisfied" if value else "violated"


@SETTINGS
@given(X_FREE, NON_EMPTY)
def test_final_verdict_is_textbook_ltlf_without_next(raw, trace):
    f = parse(render(raw))
    assert verdict(progress_trace(f, trace)[-1], final=True) == expected(ltlf_holds(raw, trace, 0))


@SETTINGS
@given(RAW_NO_CONSTANTS, TRACES)
def test_final_verdict_matches_semantics_with_an_empty_end_position(raw, trace):
    # With X, "the end of the trace" is the empty position after the last step: X at the
    # last step judges its operand there (see progression.py).  Degenerate operators are
    # simplified away at construction, so they are excluded (see ltl_reference.degenerate).
    assume(not degenerate(raw))
    f = parse(render(raw))
    assert verdict(progress_trace(f, trace)[-1], final=True) == expected(holds(raw, trace, 0))


@SETTINGS
@given(X_FREE, NON_EMPTY, TRACES)
def test_true_and_false_are_final_for_every_continuation(raw, trace, more):
    # Progression says "true" only when every continuation satisfies the formula (and
    # dually for "false"): a decided prefix stays decided.
    f = parse(render(raw))
    last = progress_trace(f, trace)[-1]
    if last is TRUE:
        assert ltlf_holds(raw, trace + more, 0)
    elif last is FALSE:
        assert not ltlf_holds(raw, trace + more, 0)


@SETTINGS
@given(RAW_FORMULAS, st.frozensets(st.sampled_from(PROPS)))
def test_memoized_and_naive_progression_agree(raw, sigma):
    f = parse(render(raw))
    g = progress(f, sigma)
    assert g is progress_naive(f, sigma)
    assert parse(str(g)) is g


@settings(max_examples=60, derandomize=True, deadline=None)
@given(st.lists(RAW_FORMULAS, min_size=1, max_size=3))
def test_closure_is_finite_and_agrees_with_progression(raws):
    formulas = [parse(render(r)) for r in raws]
    cl = build_closure(formulas, PROPS, assignments="all", max_formulas=100_000)
    for i, f in enumerate(cl.formulas):
        for j, sigma in enumerate(cl.assignments):
            g = progress(f, sigma)
            assert cl.formulas[cl.next[i, j]] is g
            want = 1 if g is TRUE and f is not TRUE else -1 if g is FALSE and f is not FALSE else 0
            assert cl.reward[i, j] == want
