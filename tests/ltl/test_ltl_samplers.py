"""Samplers: template counts, determinism, distinctness, quotas and splits."""

from __future__ import annotations

import random

import numpy as np
import pytest

from doppler_cli.ltl import (
    MAZE2D_PROPOSITIONS,
    And,
    Eventually,
    Not,
    Prop,
    Until,
    enumerate_all,
    formula_depth,
    maze2d_task_set,
    parse,
    propositions_of,
    sample,
    split,
)

P6 = list(MAZE2D_PROPOSITIONS)


def test_until_enumeration_has_390_formulas():
    all_until = enumerate_all("until", P6, levels=(1, 2), conjunctions=(1, 1))
    assert len(all_until) == 390
    assert len(set(all_until)) == 390
    depths = [formula_depth(f) for f in all_until]
    assert depths.count(1) == 30 and depths.count(2) == 360
    assert parse("~p3 U (p5 & (~p2 U p0))") in all_until
    for f in all_until:  # 2n distinct propositions
        assert len(propositions_of(f)) == 2 * formula_depth(f)


def test_until_template_shape_is_ltl2action_nesting():
    (f,) = sample("until", ["a", "b", "c", "d"], 1, random.Random(3), levels=(2, 2))
    # ~x U (y & (~z U w)) with four distinct propositions
    assert f.op == "until" and f.args[0].op == "not"
    right = f.args[1]
    assert right.op == "and" and right.args[0].op == "prop" and right.args[1].op == "until"


def test_avoid_enumeration_over_four_props_has_ten():
    got = enumerate_all("avoid", ["p0", "p1", "p2", "p3"])
    assert len(got) == 10
    assert parse("G ~p0") in got and parse("G (~p0 & ~p1)") in got


def test_eventually_template():
    got = enumerate_all("eventually", ["a", "b", "c"], levels=(1, 2))
    assert len(got) == 3 + 3 * 2  # consecutive propositions differ
    assert Eventually(And(Prop("a"), Eventually(Prop("b")))) in got
    assert parse("F (a & F a)") not in got


def test_sampling_is_deterministic_for_a_seed():
    a = sample("until", P6, 50, random.Random(7))
    b = sample("until", P6, 50, random.Random(7))
    c = sample("until", P6, 50, 7)
    assert a == b == c
    assert sample("until", P6, 50, random.Random(8)) != a
    g1 = sample("eventually", P6, 20, np.random.default_rng(1))
    g2 = sample("eventually", P6, 20, np.random.default_rng(1))
    assert g1 == g2


def test_samples_are_distinct_and_in_the_template():
    support = set(enumerate_all("until", P6))
    got = sample("until", P6, 300, random.Random(0))
    assert len(set(got)) == 300
    assert set(got) <= support


def test_quota_per_depth():
    got = sample("until", P6, 200, random.Random(0), quota={1: 30, 2: 170})
    depths = [formula_depth(f) for f in got]
    assert depths.count(1) == 30 and depths.count(2) == 170
    with pytest.raises(ValueError):
        sample("until", P6, 31, random.Random(0), quota={1: 31})  # only 30 exist
    with pytest.raises(ValueError):
        sample("until", P6, 10, random.Random(0), quota={1: 5})  # does not sum to n


def test_not_enough_propositions_is_an_error():
    with pytest.raises(ValueError):
        sample("until", ["a", "b", "c"], 1, 0, levels=(1, 2))
    with pytest.raises(ValueError):
        sample("nope", P6, 1, 0)


def test_split_sizes_and_disjointness():
    formulas = sample("until", P6, 200, random.Random(0), quota={1: 30, 2: 170})
    def depth2(f):
        return formula_depth(f) == 2

    train, test = split(formulas, 0.8, random.Random(1), test_filter=depth2)
    assert len(train) == 160 and len(test) == 40
    assert not set(train) & set(test)
    assert set(train) | set(test) == set(formulas)
    assert all(formula_depth(f) == 2 for f in test)
    again = split(formulas, 0.8, random.Random(1), test_filter=depth2)
    assert again == (train, test)


def test_maze2d_task_set():
    train, test = maze2d_task_set(seed=0)
    assert len(train) == 160 and len(test) == 40
    assert not set(train) & set(test)
    assert all(formula_depth(f) == 2 for f in test)
    assert sum(formula_depth(f) == 1 for f in train) == 30
    assert maze2d_task_set(seed=0) == (train, test)
    assert maze2d_task_set(seed=1) != (train, test)
    f = Until(Not(Prop("p0")), Prop("p1"))
    assert f in train  # every depth-1 formula is a training task


def test_one_step_is_progression_on_each_single_region():
    from doppler_cli.ltl import progress
    from doppler_cli.ltl.samplers import one_step

    f = parse("~p0 U (p1 & (~p2 U p3))")
    # Regions are disjoint: the empty letter and each proposition alone.
    want = {progress(f, frozenset(s)) for s in [(), ("p0",), ("p1",), ("p2",), ("p3",)]}
    assert one_step(f, ["p0", "p1", "p2", "p3"]) == want - {parse("true"), parse("false")}
    assert parse("(~p2 U p3) | (~p0 U (p1 & (~p2 U p3)))") in one_step(f, ["p0"])


def test_exclude_keeps_formulas_and_their_steps_out_both_ways():
    from doppler_cli.ltl.samplers import exclusion_filter, one_step

    excluded = [parse("~p0 U p1"), parse("~p2 U (p3 & (~p0 U p1))")]
    allowed = exclusion_filter(excluded, P6)
    assert not allowed(parse("~p0 U p1"))  # as written
    # A step of an excluded formula.
    assert not allowed(parse("(~p0 U p1) | (~p2 U (p3 & (~p0 U p1)))"))
    # A formula that steps into an excluded one ("p3 & ~p0 U p1" reached, then ~p0 U p1).
    assert not allowed(parse("(~p0 U p1) | (~p4 U p5)"))
    assert allowed(parse("~p1 U p0"))
    drawn = sample("until", P6, 40, 0, quota={2: 40}, exclude=excluded)
    banned = set(excluded).union(*(one_step(g, P6) for g in excluded))
    assert len(set(drawn)) == 40 and not set(drawn) & banned
    assert all(not one_step(f, P6) & set(excluded) for f in drawn)


def test_exclude_none_draws_what_the_seed_always_drew():
    assert sample("until", P6, 20, 3, exclude=[]) == sample("until", P6, 20, 3)


def test_until_revisit_template():
    from doppler_cli.ltl.samplers import enumerate_all as enum

    p4 = ["a", "b", "c", "d"]
    every = enum("until-revisit", p4)
    assert len(every) == len(set(every)) == 48  # 4*3*2 propositions x 2 kinds
    assert parse("~a U (b & (~a U c))") in every and parse("~a U (b & (~c U a))") in every
    plain = set(enum("until", p4))
    assert not plain & set(every)
    for f in every:
        assert formula_depth(f) == 2 and len(propositions_of(f)) == 3
    drawn = sample("until-revisit", p4, 10, 0)
    assert len(set(drawn)) == 10 and set(drawn) <= set(every)
    with pytest.raises(ValueError, match="3 distinct"):
        enum("until-revisit", ["a", "b"])
