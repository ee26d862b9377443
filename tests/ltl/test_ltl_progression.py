"""Progression rule by rule (the paper's Preliminaries), verdicts and rewards."""

from __future__ import annotations

import pytest

from doppler_cli.ltl import (
    FALSE,
    TRUE,
    Always,
    And,
    Eventually,
    Next,
    Not,
    Or,
    Prop,
    Until,
    end_value,
    option_reward,
    parse,
    progress,
    progress_naive,
    progress_trace,
    step_reward,
    verdict,
)

a, b, c, d = (Prop(n) for n in ("a", "b", "c", "d"))
EMPTY = frozenset()
A = frozenset({"a"})
B = frozenset({"b"})
AB = frozenset({"a", "b"})


# ----------------------------------------------------------------------------- the rules


def test_prop_rule():
    assert progress(a, A) is TRUE
    assert progress(a, B) is FALSE
    assert progress(a, EMPTY) is FALSE
    assert progress(a, {"a"}) is TRUE  # plain sets are accepted


def test_constants_are_fixed_points():
    for sigma in (EMPTY, A, AB):
        assert progress(TRUE, sigma) is TRUE
        assert progress(FALSE, sigma) is FALSE


def test_not_rule():
    assert progress(Not(a), A) is FALSE
    assert progress(Not(a), B) is TRUE
    # ~prog(X b) = ~b (b fails on the empty remainder, so X b needs no step marker)
    assert progress(Not(Next(b)), A) is Not(b)


def test_and_rule_nary():
    f = And(a, Next(b), Next(c))
    assert progress(f, A) is And(b, c)
    assert progress(f, B) is FALSE
    assert progress(And(Next(b), Next(c)), EMPTY) is And(b, c)


def test_or_rule_nary():
    f = Or(a, Next(b), Next(c))
    assert progress(f, A) is TRUE
    assert progress(f, B) is Or(b, c)


def test_next_rule():
    assert progress(Next(a), EMPTY) is a
    assert progress(Next(Until(a, b)), AB) is Until(a, b)
    assert progress(Next(Next(a)), A) is Next(a)
    # What would hold on the empty remainder also asks for the step to exist (F true).
    step = Eventually(TRUE)
    assert progress(Next(Not(a)), EMPTY) is And(Not(a), step)
    assert progress(Next(Always(a)), EMPTY) is And(Always(a), step)
    assert progress(Next(TRUE), EMPTY) is step
    assert progress(step, EMPTY) is TRUE  # ... which the next step, if any, satisfies


def test_strong_next_at_the_last_step():
    # LTLf: X ψ is false at the last step whatever ψ is; ~X ψ (weak next of ~ψ) is true.
    for text in ("X p0", "X ~p0", "X G p0", "X F p0", "X true", "X (p0 | ~p0)", "G X p0"):
        assert verdict(progress_trace(parse(text), [{"p0"}])[-1], final=True) == "violated", text
    for text in ("~X p0", "~X ~p0", "~X true", "p0 & ~X p1"):
        assert verdict(progress_trace(parse(text), [{"p0"}])[-1], final=True) == "satisfied", text
    # With a step to follow, X judges that step.
    assert verdict(progress_trace(parse("X ~p0"), [{"p0"}, set()])[-1], final=True) == \
        "satisfied"
    assert verdict(progress_trace(parse("X ~p0"), [set(), {"p0"}])[-1], final=True) == \
        "violated"


def test_until_rule():
    f = Until(a, b)
    # prog(a U b) = prog(b) | (prog(a) & (a U b))
    assert progress(f, B) is TRUE  # b holds
    assert progress(f, A) is f  # a holds, b pending
    assert progress(f, EMPTY) is FALSE  # neither: violated
    assert progress(f, AB) is TRUE
    # with a temporal right side, the disjunction stays
    g = Until(a, Next(c))
    assert progress(g, A) is Or(c, g)
    assert progress(g, EMPTY) is c


def test_eventually_rule():
    f = Eventually(a)
    assert progress(f, A) is TRUE
    assert progress(f, B) is f
    g = Eventually(And(a, Eventually(b)))
    # prog(F (a & F b)) on {a} = prog(a & F b) | F(a & F b) = F b | g
    assert progress(g, A) is Or(Eventually(b), g)
    assert progress(g, AB) is TRUE
    assert progress(g, EMPTY) is g


def test_always_rule():
    f = Always(Not(a))
    assert progress(f, B) is f
    assert progress(f, A) is FALSE
    g = Always(Or(a, Next(b)))
    # prog(G (a | X b)) on {} = (b) & G(...)
    assert progress(g, EMPTY) is And(b, g)
    assert progress(g, A) is g


def test_paper_example_nested_until():
    f = parse("~p0 U (p1 & (~p2 U p3))")
    inner = parse("~p2 U p3")
    assert progress(f, {"p1"}) is Or(inner, f)
    assert progress(f, {"p0"}) is FALSE
    assert progress(f, {"p3"}) is f  # p3 before p1 does not count
    assert progress(f, {"p1", "p3"}) is TRUE


def test_naive_progression_gives_the_same_objects():
    f = parse("(~p0 U (p1 & (~p2 U p3))) | G (p4 -> F p5)")
    for sigma in ([], ["p0"], ["p1"], ["p1", "p3"], ["p4"], ["p4", "p5"]):
        assert progress_naive(f, sigma) is progress(f, sigma)


def test_bare_string_assignment_is_rejected():
    with pytest.raises(TypeError):
        progress(a, "a")


def test_progress_trace():
    f = parse("~a U (b & X c)")
    out = progress_trace(f, [set(), {"b"}, {"c"}])
    assert out[0] is f
    assert out[1] is f
    assert out[2] is Or(c, f)  # b reached: c is due next, or start over
    assert out[3] is TRUE
    assert len(out) == 4


# ----------------------------------------------------------------------------- verdicts


def test_verdict_constants_and_open():
    assert verdict(TRUE) == "satisfied"
    assert verdict(FALSE) == "violated"
    assert verdict(Eventually(a)) == "open"
    assert verdict(TRUE, final=True) == "satisfied"
    assert verdict(FALSE, final=True) == "violated"


def test_ltldog_counterexample_is_violated():
    f = parse("~p0 U (p1 & (~p2 U p3))")
    wrong_order = progress_trace(f, [{"p3"}, {"p1"}])
    assert verdict(wrong_order[-1]) == "open"
    assert verdict(wrong_order[-1], final=True) == "violated"
    right_order = progress_trace(f, [{"p1"}, {"p3"}])
    assert right_order[-1] is TRUE
    assert verdict(right_order[-1], final=True) == "satisfied"
    # reaching p1 and p3 in order with idle steps in between
    idle = progress_trace(f, [set(), {"p1"}, set(), {"p0"}, {"p3"}])
    assert idle[-1] is TRUE


def test_end_semantics():
    assert verdict(Eventually(a), final=True) == "violated"  # pending F fails
    assert verdict(Until(a, b), final=True) == "violated"  # pending U fails
    assert verdict(Next(a), final=True) == "violated"  # strong next
    assert verdict(Next(Next(a)), final=True) == "violated"
    assert verdict(Always(a), final=True) == "satisfied"  # G holds
    assert verdict(a, final=True) == "violated"  # atoms pending are false
    assert verdict(Not(a), final=True) == "satisfied"
    assert verdict(Not(Until(a, b)), final=True) == "satisfied"
    assert verdict(Not(Always(a)), final=True) == "violated"
    assert verdict(And(Always(a), Eventually(b)), final=True) == "violated"
    assert verdict(Or(Always(a), Eventually(b)), final=True) == "satisfied"
    assert end_value(Always(a)) and not end_value(Eventually(a))


def test_safety_formula_survives_a_clean_run():
    f = parse("G (~p0 & ~p1)")
    run = progress_trace(f, [set(), {"p2"}, {"p3"}])
    assert run[-1] is f
    assert verdict(run[-1], final=True) == "satisfied"
    assert progress_trace(f, [set(), {"p1"}])[-1] is FALSE


# ----------------------------------------------------------------------------- rewards


def test_step_reward():
    f = Until(Not(a), b)
    assert step_reward(f, B) == (TRUE, 1)
    assert step_reward(f, A) == (FALSE, -1)
    assert step_reward(f, EMPTY) == (f, 0)
    # phi = true / false give 0 although prog is true / false
    assert step_reward(TRUE, B) == (TRUE, 0)
    assert step_reward(FALSE, A) == (FALSE, 0)


def test_option_reward_discounts_and_stops():
    f = parse("~p0 U (p1 & (~p2 U p3))")
    gamma = 0.9
    r, done, last = option_reward(f, [set(), {"p1"}, set(), {"p3"}, {"p0"}], gamma)
    assert done and last is TRUE
    assert r == pytest.approx(gamma**3)  # success at t = 3; the later p0 does not count
    r, done, last = option_reward(f, [set(), {"p2"}, {"p0"}, {"p1"}], gamma)
    assert done and last is FALSE
    assert r == pytest.approx(-(gamma**2))
    r, done, last = option_reward(f, [set(), {"p1"}], gamma)
    assert not done and r == 0.0
    assert last is Or(parse("~p2 U p3"), f)
    assert option_reward(TRUE, [{"p0"}], gamma) == (0.0, True, TRUE)
    assert option_reward(f, [], gamma) == (0.0, False, f)
