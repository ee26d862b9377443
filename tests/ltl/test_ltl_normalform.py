"""The CNF that progression keeps its results in, and the finiteness it buys."""

from __future__ import annotations

import itertools

from hypothesis import given, settings
from ltl_reference import RAW_FORMULAS, render

from doppler_cli.ltl import FALSE, TRUE, build_closure, parse, progress
from doppler_cli.ltl.normalform import cnf

BOOLEAN = ("and", "or", "not", "true", "false")


def literals(f, out=None):
    """Top-level non-boolean sub-formulas (temporal operators are not looked inside)."""
    out = {} if out is None else out
    if f.op in BOOLEAN:
        for a in f.args:
            literals(a, out)
    else:
        out[f] = None
    return out


def value(f, env):
    if f.op == "true":
        return True
    if f.op == "false":
        return False
    if f.op == "not":
        return not value(f.args[0], env)
    if f.op == "and":
        return all(value(a, env) for a in f.args)
    if f.op == "or":
        return any(value(a, env) for a in f.args)
    return env[f]


def is_cnf(f):
    def literal(g):
        return g.op not in BOOLEAN or (g.op == "not" and g.args[0].op not in BOOLEAN)

    def clause(g):
        return literal(g) or (g.op == "or" and all(literal(a) for a in g.args))

    return f.is_const or clause(f) or (f.op == "and" and all(clause(a) for a in f.args))


def test_examples():
    assert cnf(parse("(a & b) | c")) is parse("(a | c) & (b | c)")
    assert cnf(parse("~(a | b)")) is parse("~a & ~b")
    assert cnf(parse("a & (~a | b)")) is parse("a & b")  # unit propagation
    assert cnf(parse("(a | b) & (a | b | c)")) is parse("a | b")  # subsumption
    assert cnf(parse("(a & ~a) | b")) is parse("b")
    assert cnf(parse("F (a | (b & c))")) is parse("F (a | (b & c))")  # not inside temporal ops
    assert cnf(TRUE) is TRUE and cnf(FALSE) is FALSE


@settings(max_examples=300, derandomize=True, deadline=None)
@given(RAW_FORMULAS)
def test_cnf_is_equivalent_canonical_text_and_idempotent(raw):
    f = parse(render(raw))
    g = cnf(f)
    assert is_cnf(g)
    assert cnf(g) is g
    assert parse(str(g)) is g
    lits = list(literals(f) | literals(g))
    for bits in itertools.product((False, True), repeat=len(lits)):
        env = dict(zip(lits, bits, strict=True))
        assert value(f, env) == value(g, env)


def test_progression_results_are_in_cnf():
    f = parse("(F a & F b) | F c")
    g = progress(f, set())
    assert g is parse("(F a | F c) & (F b | F c)")


def test_nested_until_closure_is_finite():
    # Without a normal form this grows a level per step: F b | (F a & (F b | (F a & ...))).
    cl = build_closure(["(F a U F b) U c", "((a U b) U (c U b)) U c"], ["a", "b", "c"], "all")
    assert len(cl) < 20
