"""Parser, printer, simplification and hash-consing."""

from __future__ import annotations

import copy
import pickle

import pytest
from hypothesis import given, settings
from ltl_reference import RAW_FORMULAS, render

from doppler_cli.ltl import (
    FALSE,
    TRUE,
    Always,
    And,
    Eventually,
    Implies,
    LTLSyntaxError,
    Next,
    Not,
    Or,
    Prop,
    Until,
    parse,
)

a, b, c, d = (Prop(n) for n in ("a", "b", "c", "d"))
p0, p1, p2, p3, p5 = (Prop(f"p{i}") for i in (0, 1, 2, 3, 5))


def build(raw: tuple):
    op = raw[0]
    if op == "prop":
        return Prop(raw[1])
    if op == "true":
        return TRUE
    if op == "false":
        return FALSE
    unary = {"not": Not, "X": Next, "F": Eventually, "G": Always}
    if op in unary:
        return unary[op](build(raw[1]))
    binary = {"and": And, "or": Or, "implies": Implies, "U": Until}
    return binary[op](build(raw[1]), build(raw[2]))


# ----------------------------------------------------------------------------- hash-consing


def test_structurally_equal_formulas_are_one_object():
    f = Until(Not(Prop("p0")), And(Prop("p1"), Until(Not(Prop("p2")), Prop("p3"))))
    g = parse("~p0 U (p1 & (~p2 U p3))")
    assert f is g
    assert hash(f) == hash(g)
    assert parse("p0") is Prop("p0")


def test_formulas_are_immutable_and_survive_copy_and_pickle():
    f = parse("F (a & G ~b)")
    with pytest.raises(AttributeError):
        f.op = "or"
    assert copy.copy(f) is f
    assert copy.deepcopy(f) is f
    assert pickle.loads(pickle.dumps(f)) is f


def test_invalid_proposition_names():
    for bad in ("P0", "0p", "true", "false", "a-b", ""):
        with pytest.raises(ValueError):
            Prop(bad)


# ----------------------------------------------------------------------------- simplification


def test_boolean_simplification():
    assert Not(TRUE) is FALSE and Not(FALSE) is TRUE
    assert Not(Not(a)) is a
    assert And(a, TRUE) is a and And(a, FALSE) is FALSE
    assert Or(a, FALSE) is a and Or(a, TRUE) is TRUE
    assert And() is TRUE and Or() is FALSE
    assert And(a, a) is a and Or(a, a) is a
    assert And(a, Not(a)) is FALSE and Or(a, Not(a)) is TRUE
    assert Implies(a, b) is Or(Not(a), b)
    assert Implies(FALSE, b) is TRUE and Implies(TRUE, b) is b


def test_nary_flattening_sorting_and_dedup():
    f = And(And(c, a), And(b, a))
    assert f is And(a, b, c)
    assert f.args == (a, b, c)
    assert And(b, a) is And(a, b)
    assert Or(Or(a, b), c) is Or(a, Or(b, c))
    # deterministic key: atoms, then negated atoms, then the rest
    g = And(Eventually(b), Not(c), a)
    assert g.args == (a, Not(c), Eventually(b))


def test_temporal_simplification():
    assert Next(FALSE) is FALSE
    # Strong next: X true ("a next step exists") is false at the last step, so it stays;
    # F true ("a step exists") marks what X leaves for the next step, so it stays too.
    assert Next(TRUE).op == "next" and Eventually(TRUE).op == "eventually"
    assert parse("X true") is Next(TRUE) and parse("F true") is Eventually(TRUE)
    assert Until(a, TRUE) is TRUE and Until(a, FALSE) is FALSE
    assert Until(FALSE, a) is a
    assert Until(TRUE, a) is Eventually(a)  # F a = true U a
    assert Eventually(FALSE) is FALSE
    assert Always(TRUE) is TRUE and Always(FALSE) is FALSE
    assert Eventually(Eventually(a)) is Eventually(a)
    assert Always(Always(a)) is Always(a)


# ----------------------------------------------------------------------------- parser


LTLDOG_LINES = [
    "(~p3 U (p5 & (~p2 U p0)))",
    "(~p1 U p4)",
    "(G ~p0)",
    "(G (~p0) & (~p1))",
    "F p0",
    "X p1",
    "p0 | p1",
    "p0 -> p1",
    "true",
    "false",
    "!p0",
    "F(p0 & F(p1))",
    "G(!p0)",
    "True",
]


@pytest.mark.parametrize("line", LTLDOG_LINES)
def test_ltldog_style_lines_parse(line):
    f = parse(line)
    assert parse(str(f)) is f


def test_precedence_and_associativity():
    # unary binds tighter than &: LTLDoG's "(G (~p0) & (~p1))" is (G ~p0) & ~p1
    assert parse("(G (~p0) & (~p1))") is And(Always(Not(p0)), Not(p1))
    assert parse("~p3 U (p5 & (~p2 U p0))") is Until(Not(p3), And(p5, Until(Not(p2), p0)))
    assert parse("a & b | c") is Or(And(a, b), c)
    assert parse("a | b -> c") is Implies(Or(a, b), c)
    assert parse("a -> b U c") is Until(Implies(a, b), c)  # U is the loosest
    assert parse("a U b U c") is Until(a, Until(b, c))  # U is right-associative
    assert parse("a -> b -> c") is Implies(a, Implies(b, c))  # -> is right-associative
    assert parse("F a & b") is And(Eventually(a), b)
    assert parse("~X a") is Not(Next(a))
    assert parse("GF a") is Always(Eventually(a))
    assert parse("!a") is parse("~a") is Not(a)


def test_canonical_printing():
    assert str(parse("(~p3 U (p5 & (~p2 U p0)))")) == "~p3 U (p5 & (~p2 U p0))"
    assert str(parse("G (~p0 & ~p1)")) == "G (~p0 & ~p1)"
    assert str(parse("F(a & F b)")) == "F (a & F b)"
    assert str(parse("~(a U b)")) == "~(a U b)"
    assert str(parse("(a & b) | c")) == "c | (a & b)"
    assert str(parse("p0 -> p1")) == "p1 | ~p0"


@settings(max_examples=400, derandomize=True, deadline=None)
@given(RAW_FORMULAS)
def test_round_trip_and_parser_agrees_with_constructors(raw):
    f = build(raw)
    assert parse(render(raw)) is f
    assert parse(str(f)) is f
    assert str(parse(str(f))) == str(f)


@pytest.mark.parametrize(
    "text, col, message",
    [
        ("(p0 & ", 6, "unexpected end of formula"),
        ("p0 # p1", 4, "unknown operator '#'"),
        ("(p0 & p1", 9, "expected ')'"),
        ("(p0 & p1 p2)", 10, "expected ')'"),
        ("p0 p1", 4, "expected an operator"),
        ("p0)", 3, "unmatched ')'"),
        ("", 1, "empty formula"),
        ("   ", 1, "empty formula"),
        ("p0 & & p1", 6, "expected a formula"),
        ("W p0", 1, "unknown operator 'W'"),
        ("p0 - p1", 4, "unknown operator '-'"),
        ("p0 U", 5, "unexpected end of formula"),
    ],
)
def test_syntax_errors_have_message_and_column(text, col, message):
    with pytest.raises(LTLSyntaxError) as info:
        parse(text)
    err = info.value
    assert isinstance(err, ValueError)
    assert err.message.startswith(message)
    assert err.col == col
    assert str(err) == f"col {col}: {err.message}"


def test_propositions_outside_props_are_errors():
    assert parse("p0 U p1", props=["p0", "p1"]) is Until(p0, p1)
    with pytest.raises(LTLSyntaxError) as info:
        parse("p0 U (p1 & p7)", props=["p0", "p1"])
    assert info.value.col == 12
    assert "'p7'" in info.value.message
