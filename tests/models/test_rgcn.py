"""The R-GCN formula encoder: batching, equal formulas, swapped propositions."""

from __future__ import annotations

import numpy as np
import torch

from doppler_cli.ltl import EDGE_TYPES, batch_graphs, build_closure, formula_graph, parse
from doppler_cli.models.rgcn import FormulaEncoder, FormulaGraphs, GraphTensors

PROPS = ["p0", "p1", "p2", "p3"]


def _encoder(graphs: FormulaGraphs) -> FormulaEncoder:
    torch.manual_seed(0)
    return FormulaEncoder(graphs.vocab_size, hidden=32, layers=8).eval()


def test_one_shared_relational_layer():
    enc = FormulaEncoder(13)
    convs = [m for m in enc.modules() if type(m).__name__ == "RGCNConv"]
    assert len(convs) == 1  # ONE layer, applied 8 times
    assert convs[0].in_channels == 64 and convs[0].out_channels == 32
    assert convs[0].num_relations == len(EDGE_TYPES)
    assert enc.layers == 8


def test_equal_formulas_equal_embeddings_and_swapped_props_differ():
    formulas = [parse(t) for t in ("~p0 U p1", "~p1 U p0", "~p2 U (p3 & (~p0 U p1))", "p0")]
    graphs = FormulaGraphs(formulas, PROPS)
    enc = _encoder(graphs)
    with torch.no_grad():
        # rows repeat and come in any order: the same formula gets the same embedding
        e = enc(graphs.select([0, 1, 2, 0, 3, 1, 0]))
    assert e.shape == (7, 32)
    torch.testing.assert_close(e[0], e[3], rtol=0, atol=1e-6)
    torch.testing.assert_close(e[0], e[6], rtol=0, atol=1e-6)
    torch.testing.assert_close(e[1], e[5], rtol=0, atol=1e-6)
    assert (e[0] - e[1]).abs().max() > 1e-3  # ~p0 U p1 vs ~p1 U p0
    # the same formula in another batch (other neighbours, other offsets) is unchanged
    with torch.no_grad():
        alone = enc(FormulaGraphs([parse("~p0 U p1")], PROPS).all())
    torch.testing.assert_close(alone[0], e[0], rtol=0, atol=1e-6)


def test_select_matches_full_batch():
    c = build_closure(["~p0 U (p1 & (~p2 U p3))", "~p3 U p2", "G ~p1"], PROPS)
    graphs = FormulaGraphs(c.formulas, PROPS)
    enc = _encoder(graphs)
    rows = np.array([5, 0, 0, len(c) - 1, 2])
    with torch.no_grad():
        full = enc(graphs.all())
        sub = enc(graphs.select(rows))
    torch.testing.assert_close(sub, full[torch.as_tensor(rows)], rtol=0, atol=1e-6)
    g = graphs.select(rows)
    assert g.num_graphs == 5 and int(g.edge_index.max()) < g.x.shape[0]


def _tree_tensors(formulas) -> GraphTensors:
    gb = batch_graphs([formula_graph(f, PROPS) for f in formulas])
    return GraphTensors(torch.as_tensor(gb.x), torch.as_tensor(gb.edge_index),
                        torch.as_tensor(gb.edge_type), torch.as_tensor(gb.root_index))


def test_shared_subtree_dag_equals_the_formula_trees():
    """Merging equal subtrees is exact: the roots equal those of PyG's RGCNConv on the
    unfolded trees of ltl.graph (n-ary & / | binarized, repeated sub-formulas)."""
    c = build_closure(["~p0 U (p1 & (~p2 U p3))", "(p0 & p1 & p2) | X (p0 U p0)",
                       "G (~p1 & ~p2) & F p3", "~p3 U (p2 & (~p3 U p1))"], PROPS)
    graphs = FormulaGraphs(c.formulas, PROPS)
    trees = _tree_tensors(c.formulas)
    assert graphs.num_nodes < trees.x.shape[0]
    enc = _encoder(graphs)
    with torch.no_grad():
        enc.conv.bias.normal_()
        dag = enc(graphs.all())
        enc.fast = False
        ref = enc(trees)
    torch.testing.assert_close(dag, ref, rtol=1e-5, atol=1e-5)


def test_gradients_reach_the_shared_layer():
    graphs = FormulaGraphs([parse("~p0 U p1"), parse("~p1 U p0")], PROPS)
    enc = _encoder(graphs).train()
    enc(graphs.all()).sum().backward()
    assert enc.conv.weight.grad is not None and enc.conv.weight.grad.abs().sum() > 0
    assert enc.input.weight.grad is not None


def test_fast_path_equals_rgcnconv_forward():
    c = build_closure(["~p0 U (p1 & (~p2 U p3))", "~p3 U p2", "G (~p1 & ~p2)", "F (p0 | X p1)"],
                      PROPS)
    graphs = FormulaGraphs(c.formulas, PROPS)
    enc = _encoder(graphs)
    with torch.no_grad():  # non-zero bias/root so every term is exercised
        enc.conv.bias.normal_()
    rows = np.arange(len(c))[::-1].copy()
    for g in (graphs.all(), graphs.select(rows), _tree_tensors(c.formulas)):
        enc.fast = True
        fast = enc(g)
        enc.fast = False
        ref = enc(g)
        torch.testing.assert_close(fast, ref, rtol=1e-5, atol=1e-5)
    # a graph whose nodes have several in-edges of one relation: the mean must match too
    x = torch.randn(5, 64)
    ei = torch.tensor([[1, 2, 3, 0, 4, 4], [0, 0, 0, 0, 1, 2]])
    et = torch.tensor([1, 1, 2, 0, 3, 3])
    g = GraphTensors(x=x, edge_index=ei, edge_type=et, root=torch.tensor([0]))
    norm = enc._edge_norm(g, 5)
    r, c_in, c_out = enc.conv.weight.shape
    w = enc.conv.weight.permute(1, 0, 2).reshape(c_in, r * c_out)
    torch.testing.assert_close(enc._conv(x, g, norm, w), enc.conv(x, ei, et), rtol=1e-5,
                               atol=1e-5)
