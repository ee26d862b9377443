"""Option selection by the options' own labels: the outcome classes are LTL progression's
verdicts along the rows that will be executed, progress is a shorter way to satisfaction
(fewer labelled steps), and Q only breaks ties within a class."""

from __future__ import annotations

import numpy as np
import pytest

from doppler_cli.ltl import assignments_for, parse, progress
from doppler_cli.planning.selection import OUTCOMES, outcome, select_by_progress

PROPS = ("a", "b", "c")
A, B, C, NONE = frozenset("a"), frozenset("b"), frozenset("c"), frozenset()
ALPHABET = assignments_for(PROPS)


@pytest.mark.parametrize(("formula", "trace", "expected"), [
    ("F a", [NONE, A], "satisfied"),
    ("F a", [NONE, NONE], "unchanged"),
    ("G ~a", [NONE, A], "violated"),
    ("~a U b", [A], "violated"),
    ("~c U (b & (~a U c))", [NONE, B, NONE], "progressed"),
    ("F a & F b", [A], "progressed"),
    ("G ~a", [NONE, B, C], "unchanged"),
    # a sideways change: one step from satisfied before (c) and after (b or c)
    ("(F a & F b) | F c", [A], "unchanged"),
    # decided at the first row that settles it: what follows is not looked at
    ("F a", [A, NONE], "satisfied"),
    ("~a U b", [B, A], "satisfied"),
    ("F a", [], "unchanged"),
])
def test_outcome_is_progression_along_the_trace(formula, trace, expected):
    assert OUTCOMES[outcome(parse(formula, list(PROPS)), trace, ALPHABET)] == expected


OFFICE = ("door", "corridor", "table", "seat")


def test_undoing_a_nested_until_is_a_regression_not_progress():
    alphabet = assignments_for(OFFICE)
    phi = parse("~door U (corridor & (~table U seat))", list(OFFICE))
    inside = progress(phi, {"corridor"})
    assert progress(inside, {"table"}) == phi  # the table undoes the corridor
    assert OUTCOMES[outcome(phi, [frozenset({"corridor"})], alphabet)] == "progressed"
    assert OUTCOMES[outcome(inside, [NONE, frozenset({"table"})], alphabet)] == "regressed"
    assert OUTCOMES[outcome(inside, [frozenset({"seat"})], alphabet)] == "satisfied"
    # the corridor discharged the outer Until: the door is allowed from here on
    assert OUTCOMES[outcome(inside, [frozenset({"door"})], alphabet)] == "unchanged"


def _label(rows: np.ndarray) -> np.ndarray:
    # obs (x,): region a is x = 1, b is x = 2, c is x = 3
    x = np.rint(rows[:, 0]).astype(int)
    return np.stack([x == 1, x == 2, x == 3], axis=1)


def _sigma(row: np.ndarray) -> frozenset[str]:
    return frozenset(p for p, v in zip(PROPS, row, strict=True) if v)


def _candidates(*paths: list[float]) -> np.ndarray:
    """One episode's candidates from obs paths (row 0 = the state), act_dim 1 (zeros)."""
    obs = np.array(paths, dtype=np.float64)[..., None]
    return np.concatenate([np.zeros_like(obs), obs], axis=-1)[None]


def _pick(formula: str, cands: np.ndarray, values: list[float], steps: int = 3) -> int:
    return int(select_by_progress([parse(formula, list(PROPS))], cands,
                                  np.array([values]), act_dim=1, steps=steps,
                                  label=_label, sigma=_sigma, alphabet=ALPHABET)[0])


def test_a_satisfying_option_beats_a_higher_valued_one():
    cands = _candidates([0, 0, 0, 0], [0, 0, 1, 0])
    assert _pick("F a", cands, [5.0, -5.0]) == 1


def test_an_unchanged_option_beats_a_violating_one_whatever_their_values():
    cands = _candidates([0, 1, 0, 0], [0, 0, 0, 0])
    assert _pick("~a U b", cands, [9.0, -9.0]) == 1


def test_progress_beats_unchanged_and_satisfied_beats_progress():
    f = "~c U (b & (~a U c))"
    assert _pick(f, _candidates([0, 0, 0, 0], [0, 2, 0, 0]), [1.0, 0.0]) == 1
    assert _pick(f, _candidates([0, 2, 0, 0], [0, 2, 0, 3]), [1.0, 0.0]) == 1


def test_within_a_class_the_higher_value_wins():
    cands = _candidates([0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 0])
    assert _pick("F a", cands, [0.1, 0.7, 9.0]) == 1


def test_only_the_rows_executed_before_the_next_decision_count():
    cands = _candidates([0, 0, 0, 1], [0, 0, 0, 0])
    assert _pick("F a", cands, [0.0, 1.0], steps=3) == 0
    assert _pick("F a", cands, [0.0, 1.0], steps=2) == 1


def test_under_a_decided_formula_the_critic_alone_chooses():
    cands = _candidates([0, 1, 0, 0], [0, 0, 0, 0])
    assert _pick("true", cands, [0.0, 1.0]) == 1


def test_episodes_are_chosen_independently():
    cands = np.concatenate([_candidates([0, 0, 0, 0], [0, 1, 0, 0]),
                            _candidates([0, 1, 0, 0], [0, 0, 0, 0])])
    got = select_by_progress([parse("F a", list(PROPS)), parse("G ~a", list(PROPS))], cands,
                             np.array([[1.0, 0.0], [1.0, 0.0]]), act_dim=1, steps=3,
                             label=_label, sigma=_sigma, alphabet=ALPHABET)
    assert got.tolist() == [1, 1]


def test_an_unchanged_option_beats_one_that_undoes_progress():
    # in the office's corridor: waiting beats touching the table, whatever the critic says
    def label(rows: np.ndarray) -> np.ndarray:
        x = np.rint(rows[:, 0]).astype(int)
        return np.stack([x == i for i in range(1, 5)], axis=1)

    def sigma(row: np.ndarray) -> frozenset[str]:
        return frozenset(p for p, v in zip(OFFICE, row, strict=True) if v)

    inside = progress(parse("~door U (corridor & (~table U seat))", list(OFFICE)),
                      {"corridor"})
    cands = _candidates([2, 2, 2, 2], [2, 0, 3, 0])
    got = select_by_progress([inside], cands, np.array([[0.0, 5.0]]), act_dim=1, steps=3,
                             label=label, sigma=sigma, alphabet=assignments_for(OFFICE))
    assert got.tolist() == [0]


def test_a_formula_too_large_to_measure_falls_back_to_any_change(monkeypatch):
    monkeypatch.setattr("doppler_cli.ltl.satisfaction_distance.MAX_STATES", 1)
    phi = parse("F a & F b & F c & X X X X c", list(PROPS))  # not searched before
    assert OUTCOMES[outcome(phi, [A], ALPHABET)] == "progressed"
    assert OUTCOMES[outcome(phi, [], ALPHABET)] == "unchanged"
