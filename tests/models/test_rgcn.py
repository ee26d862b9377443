"""The R-GCN formula encoder: batching, equal formulas, swapped propositions, and its
relational layer against torch-geometric's ``RGCNConv`` (the oracle, from the ``test`` extra;
those checks are skipped where torch-geometric is not installed)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from doppler_cli.ltl import EDGE_TYPES, batch_graphs, build_closure, formula_graph, parse
from doppler_cli.models.rgcn import FormulaEncoder, FormulaGraphs, GraphTensors, RelationalConv

PROPS = ["p0", "p1", "p2", "p3"]


def _encoder(graphs: FormulaGraphs) -> FormulaEncoder:
    torch.manual_seed(0)
    return FormulaEncoder(graphs.vocab_size, hidden=32, layers=8).eval()


def _rgcnconv():
    return pytest.importorskip("torch_geometric.nn").RGCNConv


def _oracle(enc: FormulaEncoder, graph: GraphTensors) -> torch.Tensor:
    """The encoder with RGCNConv.forward (loaded with the encoder's weights) as its layer."""
    conv = _rgcnconv()(enc.conv.in_channels, enc.conv.out_channels, enc.conv.num_relations)
    conv.load_state_dict(enc.conv.state_dict())
    h0 = enc.input(graph.x)
    h = h0
    for _ in range(enc.layers):
        h = torch.tanh(conv(torch.cat([h, h0], dim=1), graph.edge_index, graph.edge_type))
    return h[graph.root]


def test_one_shared_relational_layer():
    enc = FormulaEncoder(13)
    convs = [m for m in enc.modules() if isinstance(m, RelationalConv)]
    assert len(convs) == 1  # ONE layer, applied 8 times
    assert convs[0].in_channels == 64 and convs[0].out_channels == 32
    assert convs[0].num_relations == len(EDGE_TYPES)
    assert enc.layers == 8
    assert [n for n, _ in enc.conv.named_parameters()] == ["weight", "root", "bias"]


def test_initialisation_is_glorot_uniform_and_zero_bias():
    torch.manual_seed(0)
    conv = RelationalConv(64, 32, 4)
    bound = (6.0 / (64 + 32)) ** 0.5
    for p in (conv.weight, conv.root):
        assert p.abs().max() <= bound and p.abs().max() > 0.9 * bound
    assert torch.equal(conv.bias, torch.zeros(32))
    torch.manual_seed(0)  # weight first, then root, from the global generator
    w = torch.empty(4, 64, 32).uniform_(-bound, bound)
    r = torch.empty(64, 32).uniform_(-bound, bound)
    assert torch.equal(conv.weight, w) and torch.equal(conv.root, r)


@pytest.mark.parametrize("seed", [0, 7])
def test_initialisation_draws_what_rgcnconv_draws(seed):
    """Same parameters, same names, same random draws in the same order: a seeded encoder
    (and its checkpoints) is the one torch-geometric's RGCNConv gave."""
    rgcnconv = _rgcnconv()
    torch.manual_seed(seed)
    ref = rgcnconv(64, 32, num_relations=len(EDGE_TYPES))
    ref_next = torch.get_rng_state()
    torch.manual_seed(seed)
    ours = RelationalConv(64, 32, num_relations=len(EDGE_TYPES))
    assert torch.equal(torch.get_rng_state(), ref_next)  # what follows draws the same too
    ref_state, our_state = ref.state_dict(), ours.state_dict()
    assert list(our_state) == list(ref_state)
    for k in ref_state:
        assert our_state[k].shape == ref_state[k].shape
        assert torch.equal(our_state[k], ref_state[k]), k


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
        ref = _oracle(enc, trees)
    torch.testing.assert_close(dag, ref, rtol=1e-5, atol=1e-5)


def test_gradients_reach_the_shared_layer():
    graphs = FormulaGraphs([parse("~p0 U p1"), parse("~p1 U p0")], PROPS)
    enc = _encoder(graphs).train()
    enc(graphs.all()).sum().backward()
    assert enc.conv.weight.grad is not None and enc.conv.weight.grad.abs().sum() > 0
    assert enc.input.weight.grad is not None


def test_encoder_equals_rgcnconv_forward():
    c = build_closure(["~p0 U (p1 & (~p2 U p3))", "~p3 U p2", "G (~p1 & ~p2)", "F (p0 | X p1)"],
                      PROPS)
    graphs = FormulaGraphs(c.formulas, PROPS)
    enc = _encoder(graphs)
    with torch.no_grad():  # non-zero bias/root so every term is exercised
        enc.conv.bias.normal_()
        rows = np.arange(len(c))[::-1].copy()
        for g in (graphs.all(), graphs.select(rows), _tree_tensors(c.formulas)):
            torch.testing.assert_close(enc(g), _oracle(enc, g), rtol=1e-5, atol=1e-5)


def _multi_edge_case():
    """A graph whose nodes have several in-edges of one relation, and a layer with a bias."""
    torch.manual_seed(0)
    conv = RelationalConv(6, 3, num_relations=4)
    with torch.no_grad():
        conv.bias.normal_()
    x = torch.randn(5, 6)
    ei = torch.tensor([[1, 2, 3, 0, 4, 4], [0, 0, 0, 0, 1, 2]])
    et = torch.tensor([1, 1, 2, 0, 3, 3])
    return conv, x, ei, et


def test_layer_is_the_mean_per_relation_plus_root_and_bias():
    conv, x, ei, et = _multi_edge_case()
    with torch.no_grad():
        out = conv(x, ei, et)
        expected = x @ conv.root + conv.bias
        for i in range(5):
            for r in range(4):
                srcs = [int(j) for j, d, t in zip(ei[0], ei[1], et, strict=True)
                        if int(d) == i and int(t) == r]
                if srcs:
                    expected[i] += torch.stack([x[j] @ conv.weight[r] for j in srcs]).mean(0)
    torch.testing.assert_close(out, expected, rtol=1e-5, atol=1e-5)


def test_layer_equals_rgcnconv_forward():
    conv, x, ei, et = _multi_edge_case()
    ref = _rgcnconv()(6, 3, num_relations=4)
    ref.load_state_dict(conv.state_dict())
    with torch.no_grad():
        torch.testing.assert_close(conv(x, ei, et), ref(x, ei, et), rtol=1e-5, atol=1e-5)
