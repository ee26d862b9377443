"""LTLDoG's anchored verdict on hand-built traces, against its definition: temporal operators
are read from step 0 wherever they are nested; at the top level it is LTLf."""

from __future__ import annotations

import itertools

import pytest

from doppler_cli.ltl import anchored_verdict, parse, progress_trace, verdict

TWO_LEVEL = parse("~a U (b & (~c U d))")


def exact(formula, trace) -> bool:
    return verdict(progress_trace(formula, trace)[-1], final=True) == "satisfied"


# Formulas with no temporal operator under another one (X excluded: LTLDoG's is weak at the
# end, the project's strong).
NOT_NESTED = ["a", "~a", "a & b", "a | ~b", "~a U b", "a U b", "F a", "G ~a", "G (~a & ~b)",
              "F a & G ~b", "(~a U b) | F (a & b)", "a & (~b U a)", "~(a U b)"]
TRACES = [list(t) for n in range(1, 4) for t in itertools.product(
    [frozenset(), frozenset("a"), frozenset("b"), frozenset("ab")], repeat=n)]


@pytest.mark.parametrize("text", NOT_NESTED)
def test_agrees_with_ltlf_without_nesting(text) -> None:
    f = parse(text)
    for trace in TRACES:
        assert anchored_verdict(f, trace) == exact(f, trace), trace


def test_nested_until_is_read_from_step_zero() -> None:
    # d at step 0 discharges ~c U d read from step 0; LTLf needs a d after the b (step 1)
    trace = [{"d"}, {"b"}]
    assert anchored_verdict(TWO_LEVEL, trace) is True
    assert exact(TWO_LEVEL, trace) is False


def test_anchoring_can_also_be_stricter() -> None:
    # c at step 0 before any d fails ~c U d read from step 0; LTLf reads it from the b
    trace = [{"c"}, {"b", "d"}]
    assert anchored_verdict(TWO_LEVEL, trace) is False
    assert exact(TWO_LEVEL, trace) is True


def test_nested_until_in_order_is_satisfied_by_both() -> None:
    trace = [set(), {"b"}, set(), {"d"}]
    assert anchored_verdict(TWO_LEVEL, trace) is True
    assert exact(TWO_LEVEL, trace) is True


def test_outer_avoidance_still_counts_up_to_the_first_goal() -> None:
    # a before the first b (& inner) fails the outer until in both
    trace = [{"d"}, {"a"}, {"b"}]
    assert anchored_verdict(TWO_LEVEL, trace) is False
    assert exact(TWO_LEVEL, trace) is False


def test_nested_eventually_and_always_are_read_from_step_zero() -> None:
    # F (a & F b): b before a counts when read from step 0, not in LTLf
    f = parse("F (a & F b)")
    assert anchored_verdict(f, [{"b"}, {"a"}]) is True
    assert exact(f, [{"b"}, {"a"}]) is False
    # F (a & G ~b): the b at step 0 breaks G ~b read from step 0
    g = parse("F (a & G ~b)")
    assert anchored_verdict(g, [{"b"}, {"a"}]) is False
    assert exact(g, [{"b"}, {"a"}]) is True


def test_proposition_at_step_zero() -> None:
    assert anchored_verdict(parse("~a U b"), [{"b"}]) is True
    assert anchored_verdict(parse("~a U b"), [{"a", "b"}]) is True  # b at step 0 comes first
    assert anchored_verdict(parse("~a U b"), [{"a"}, {"b"}]) is False
    assert anchored_verdict(parse("a"), [{"a"}, set()]) is True
    assert anchored_verdict(parse("a"), [set(), {"a"}]) is False
    assert anchored_verdict(TWO_LEVEL, [{"b", "d"}]) is True


def test_empty_trace_gets_the_exact_verdicts_value() -> None:
    for text, value in (("G ~a", True), ("F a", False), ("~a U b", False), ("~a", True),
                        ("a", False), (str(TWO_LEVEL), False)):
        f = parse(text)
        assert anchored_verdict(f, []) is value
        assert exact(f, []) is value


def test_next_is_weak_at_the_end() -> None:
    # LTLDoG's X pads the last step with a positive value; the project's X is strong
    f = parse("X a")
    assert anchored_verdict(f, [set()]) is True
    assert anchored_verdict(f, [set(), set()]) is False
    assert anchored_verdict(f, [set(), {"a"}]) is True


def test_a_bare_string_step_is_refused() -> None:
    with pytest.raises(TypeError):
        anchored_verdict(parse("a"), ["a"])
