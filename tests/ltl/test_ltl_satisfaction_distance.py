"""distance(φ): the least number of labelled steps after which φ holds on a trace that ends
there, checked against hand-counted traces of the finite-trace semantics."""

from __future__ import annotations

import pytest

from doppler_cli.ltl import FALSE, TRUE, assignments_for, distance, parse, progress
from doppler_cli.ltl.satisfaction_distance import MAX_STATES

PROPS = ("a", "b", "c", "d")
EXCLUSIVE = assignments_for(PROPS)


@pytest.mark.parametrize(("formula", "expected"), [
    ("true", 0),
    ("false", None),
    ("G ~a", 0),               # the empty remainder satisfies an invariant
    ("F a", 1),
    ("~a U b", 1),
    ("F a & F b", 2),          # two regions, one per step
    ("F (a & F b)", 2),
    ("F (a & X b)", 2),
    ("~d U (a & (~c U b))", 2),
    ("F a | F (b & F c)", 1),  # the shorter disjunct
    ("X X a", 3),              # two steps of anything, then a
    ("F (a & b)", None),       # regions are disjoint: a and b never hold together
    ("G ~a & F a", None),
])
def test_distance_counts_the_shortest_satisfying_trace(formula, expected):
    assert distance(parse(formula, list(PROPS)), EXCLUSIVE) == expected


def test_overlapping_assignments_shorten_the_way():
    both = assignments_for(PROPS, "all")
    assert distance(parse("F (a & b)", list(PROPS)), both) == 1
    assert distance(parse("F a & F b", list(PROPS)), both) == 1


def test_distance_falls_by_one_along_a_shortest_trace_and_the_revert_restores_it():
    phi = parse("~d U (a & (~c U b))", list(PROPS))
    inside = progress(phi, {"a"})
    assert distance(inside, EXCLUSIVE) == 1
    assert progress(inside, {"c"}) == phi
    assert progress(progress(inside, {"b"}), set()) is TRUE
    # a discharged the outer Until, so d is allowed from here on; c is not
    assert distance(progress(inside, {"d"}), EXCLUSIVE) == 1
    assert progress(progress(inside, {"a"}), {"d"}) == parse("~c U b", list(PROPS))
    assert progress(parse("~c U b", list(PROPS)), {"c"}) is FALSE
    assert distance(FALSE, EXCLUSIVE) is None


def test_a_recurrence_is_satisfied_by_the_empty_remainder():
    # finite traces: G F a holds on a trace that ends at once (no step left to miss a)
    assert distance(parse("G F a", list(PROPS)), EXCLUSIVE) == 0


def test_an_empty_alphabet_is_refused():
    with pytest.raises(ValueError, match="alphabet"):
        distance(parse("F a", list(PROPS)), [])


def test_a_graph_too_large_is_refused(monkeypatch):
    monkeypatch.setattr("doppler_cli.ltl.satisfaction_distance.MAX_STATES", 2)
    with pytest.raises(ValueError, match="exceeds"):
        distance(parse("F a & F b & F c", list(PROPS)), EXCLUSIVE)
    assert MAX_STATES > 1000


def test_a_graph_too_large_is_searched_once(monkeypatch):
    import doppler_cli.ltl.satisfaction_distance as sd

    calls = []
    search = sd._search
    monkeypatch.setattr(sd, "_search", lambda *a: calls.append(a) or search(*a))
    monkeypatch.setattr(sd, "_known", {})  # nothing cached by the other tests
    monkeypatch.setattr(sd, "_too_large", {})
    monkeypatch.setattr(sd, "MAX_STATES", 2)
    phi = parse("F a & F b & F c", list(PROPS))
    for _ in range(3):
        with pytest.raises(ValueError, match="exceeds"):
            distance(phi, EXCLUSIVE)
    assert len(calls) == 1
    monkeypatch.setattr(sd, "MAX_STATES", 20_000)  # a larger limit searches again
    assert distance(phi, EXCLUSIVE) == 3
    assert len(calls) == 2
