"""Formula graphs for the R-GCN."""

from __future__ import annotations

import numpy as np
import pytest

from doppler_cli.ltl import (
    EDGE_TYPES,
    OPERATOR_VOCABULARY,
    batch_graphs,
    formula_graph,
    parse,
)

P6 = ["p0", "p1", "p2", "p3", "p4", "p5"]


def names(g):
    return [g.vocabulary[i] for i in g.x.argmax(axis=1)]


def edges(g):
    return {
        (int(s), int(t), EDGE_TYPES[k])
        for s, t, k in zip(g.edge_index[0], g.edge_index[1], g.edge_type, strict=True)
    }


def test_vocabulary_and_one_hot():
    g = formula_graph(parse("~p0 U (p1 & (~p2 U p3))"), P6)
    assert g.vocabulary == OPERATOR_VOCABULARY + tuple(P6)
    assert g.x.shape == (9, 15) and g.x.dtype == np.float32
    assert (g.x.sum(axis=1) == 1).all()
    assert names(g) == ["until", "not", "p0", "and", "p1", "until", "not", "p2", "p3"]


def test_edges_point_child_to_parent_with_types():
    g = formula_graph(parse("~p0 U (p1 & (~p2 U p3))"), P6)
    assert g.edge_index.dtype == np.int64 and g.edge_type.dtype == np.int64
    assert g.edge_index.shape == (2, g.edge_type.shape[0])
    e = edges(g)
    assert {(i, i, "self") for i in range(9)} <= e
    assert (1, 0, "arg1") in e and (3, 0, "arg2") in e  # ~p0 -> U, (p1 & ...) -> U
    assert (2, 1, "arg") in e  # p0 -> ~
    assert (4, 3, "arg1") in e and (5, 3, "arg2") in e
    assert len(e) == 9 + 8  # self loops + one edge per non-root node
    targets = g.edge_index[1][g.edge_type != 0]
    assert 0 not in g.edge_index[0][g.edge_type != 0]  # the root has no parent
    assert len(targets) == 8


def test_nary_operators_are_binarized():
    g = formula_graph(parse("p0 & p1 & p2"), P6)
    assert names(g) == ["and", "p0", "and", "p1", "p2"]
    e = edges(g)
    assert {(1, 0, "arg1"), (2, 0, "arg2"), (3, 2, "arg1"), (4, 2, "arg2")} <= e


def test_shared_subformulas_are_duplicated():
    g = formula_graph(parse("(~p2 U p3) | (~p0 U (p1 & (~p2 U p3)))"), P6)
    assert names(g).count("p3") == 2


def test_equal_formulas_identical_arrays_and_different_formulas_differ():
    a = formula_graph(parse("(~p0 U p1)"), P6)
    b = formula_graph(parse("~p0 U p1"), P6)
    c = formula_graph(parse("~p1 U p0"), P6)
    assert np.array_equal(a.x, b.x) and np.array_equal(a.edge_index, b.edge_index)
    assert np.array_equal(a.edge_type, b.edge_type)
    assert a.x.shape == c.x.shape and not np.array_equal(a.x, c.x)


def test_constants_and_unknown_props():
    t = formula_graph(parse("true"), P6)
    assert names(t) == ["true"] and t.edge_index.shape == (2, 1)
    with pytest.raises(ValueError):
        formula_graph(parse("F q"), P6)


def test_batch():
    gs = [formula_graph(parse(s), P6) for s in ("~p0 U p1", "true", "F (p0 & F p1)")]
    batch = batch_graphs(gs)
    assert batch.x.shape[0] == sum(g.num_nodes for g in gs)
    assert batch.root_index.tolist() == [0, 4, 5]
    assert batch.batch.tolist() == [0, 0, 0, 0, 1, 2, 2, 2, 2, 2]
    assert batch.edge_index.shape[1] == sum(g.edge_index.shape[1] for g in gs)
    assert batch.edge_index[:, -1].tolist() == [int(gs[2].edge_index[0, -1]) + 5,
                                                int(gs[2].edge_index[1, -1]) + 5]
    for k, g in enumerate(gs):  # every edge stays inside its graph
        nodes = np.flatnonzero(batch.batch == k)
        mask = np.isin(batch.edge_index[0], nodes)
        assert np.isin(batch.edge_index[1][mask], nodes).all()
        assert mask.sum() == g.edge_index.shape[1]
