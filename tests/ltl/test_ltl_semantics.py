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
WITH_NEXT = RAW_FORMULAS.filter(has_next)
NON_EMPTY = TRACES.filter(bool)
ONE_LETTER = st.lists(st.frozensets(st.sampled_from(PROPS)), min_size=1, max_size=1)


def expected(value: bool) -> str:
    return "satisfied" if value else "violated"


def final(raw: tuple, trace: list) -> str:
    return verdict(progress_trace(parse(render(raw)), trace)[-1], final=True)


@SETTINGS
@given(RAW_FORMULAS, NON_EMPTY)
def test_final_verdict_is_textbook_ltlf(raw, trace):
    # Every formula (X, constants and all) on every non-empty trace: LTLf with strong next.
    assert final(raw, trace) == expected(ltlf_holds(raw, trace, 0))


@SETTINGS
@given(WITH_NEXT, NON_EMPTY)
def test_final_verdict_is_textbook_ltlf_with_next(raw, trace):
    assert final(raw, trace) == expected(ltlf_holds(raw, trace, 0))


@SETTINGS
@given(WITH_NEXT, ONE_LETTER)
def test_final_verdict_on_one_letter_traces(raw, trace):
    # The whole formula is judged at its last (and only) letter: X there always fails.
    assert final(raw, trace) == expected(ltlf_holds(raw, trace, 0))


def test_strong_next_cases_by_definition():
    cases = [(("X", ("not", ("prop", "p0"))), [frozenset({"p1"})], False),
             (("not", ("X", ("prop", "p0"))), [frozenset({"p1"})], True),
             (("X", ("G", ("prop", "p0"))), [frozenset({"p0"})], False),
             (("X", ("true",)), [frozenset()], False),
             (("X", ("true",)), [frozenset(), frozenset()], True),
             (("G", ("or", ("prop", "p0"), ("X", ("prop", "p1")))),
              [frozenset(), frozenset({"p1", "p0"})], True)]
    for raw, trace, want in cases:
        assert ltlf_holds(raw, trace, 0) is want, raw  # the reference agrees with the cases
        assert final(raw, trace) == expected(want), raw


def test_with_x_free_formulas_the_end_position_and_ltlf_agree():
    # The reference's two semantics differ only through X at the last step.
    for raw in [("F", ("prop", "p0")), ("not", ("U", ("prop", "p1"), ("prop", "p0"))),
                ("G", ("not", ("prop", "p2")))]:
        for trace in ([frozenset({"p0"})], [frozenset(), frozenset({"p2"})]):
            assert holds(raw, trace, 0) == ltlf_holds(raw, trace, 0)


@SETTINGS
@given(RAW_NO_CONSTANTS)
def test_the_empty_trace_is_judged_at_the_empty_end_position(raw):
    # LTLf leaves the empty trace undefined; the verdict of a formula never progressed is its
    # value at the reference's empty end position (pending U/F/X fail, G holds).
    assume(not degenerate(raw))
    assert final(raw, []) == expected(holds(raw, [], 0))


@SETTINGS
@given(RAW_FORMULAS, NON_EMPTY, TRACES)
def test_true_and_false_are_final_for_every_continuation(raw, trace, more):
    # Progression says "true" only when every continuation satisfies the formula (and
    # dually for "false"): a decided prefix stays decided, X included.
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
