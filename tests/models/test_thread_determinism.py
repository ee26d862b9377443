"""The critic's backward at two threads is bitwise repeatable, and its gathers are the rows
that advanced indexing gives.

The R-GCN gathers with repeated indices: a node sends along several edges of one relation
(a sub-formula shared by several parents of the closure's DAG), and a batch gathers one
formula's embedding for many rows. The backward of advanced indexing (``index_put_`` with
accumulate) sums repeated rows in thread order on CPU once the gather is large enough to be
split over threads; the layer and the critic gather with ``index_select`` so that their
gradients do not depend on the threads. Each check runs one forward and backward several
times from the same inputs at two threads and requires equal gradients every time.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from doppler_cli.ltl import build_closure
from doppler_cli.models.critic import CriticConfig, TwinCritic
from doppler_cli.models.normalizer import LimitsNormalizer
from doppler_cli.models.rgcn import FormulaEncoder, FormulaGraphs, GraphTensors, RelationalConv

REPEATS = 6
TASKS = Path(__file__).resolve().parents[2] / "data" / "tasks" / "maze2d-until-train.txt"
PROPS = tuple(f"p{i}" for i in range(6))


@pytest.fixture
def two_threads():
    old = torch.get_num_threads()
    torch.set_num_threads(2)
    try:
        yield
    finally:
        torch.set_num_threads(old)


def _advanced_index_layer(conv: RelationalConv, x, edge_index, edge_type):
    """The layer's definition with the gather as advanced indexing, ``hw[src, edge_type]``."""
    n = x.shape[0]
    hw = (x @ conv.stacked_weight()).view(n, conv.num_relations, conv.out_channels)
    norm = conv.edge_norm(edge_index, edge_type, n)
    msg = hw[edge_index[0], edge_type] * norm[:, None]
    out = torch.zeros(n, conv.out_channels).index_add_(0, edge_index[1], msg)
    return out + x @ conv.root + conv.bias


def _advanced_index_encoder(enc: FormulaEncoder, graph: GraphTensors):
    h0 = enc.input(graph.x)
    h = h0
    for _ in range(enc.layers):
        h = torch.tanh(_advanced_index_layer(enc.conv, torch.cat([h, h0], dim=1),
                                             graph.edge_index, graph.edge_type))
    return h[graph.root]


def _multigraph(n: int = 2000, edges: int = 6000, relations: int = 4):
    """Random edges over n nodes: every (source, relation) pair sends along several edges."""
    g = torch.Generator().manual_seed(0)
    src = torch.randint(n // 4, (edges,), generator=g)  # a quarter of the nodes send
    dst = torch.randint(n, (edges,), generator=g)
    etype = torch.randint(relations, (edges,), generator=g)
    return torch.stack([src, dst]), etype


def _grads(module: torch.nn.Module) -> list[torch.Tensor]:
    return [p.grad.clone() for p in module.parameters() if p.grad is not None]


def _assert_all_equal(runs: list[list[torch.Tensor]]) -> None:
    first = runs[0]
    assert first and all(g.abs().sum() > 0 for g in first)
    for i, run in enumerate(runs[1:], start=1):
        assert len(run) == len(first)
        for j, (a, b) in enumerate(zip(first, run, strict=True)):
            assert torch.equal(a, b), f"repeat {i}: gradient {j} differs from repeat 0"


def test_layer_gathers_the_advanced_index_rows_and_repeats_its_gradients(two_threads):
    torch.manual_seed(0)
    conv = RelationalConv(64, 32, num_relations=4)
    with torch.no_grad():
        conv.bias.normal_()
    edge_index, etype = _multigraph()
    x = torch.randn(2000, 64, generator=torch.Generator().manual_seed(1))
    w_out = torch.randn(2000, 32, generator=torch.Generator().manual_seed(2))
    with torch.no_grad():
        assert torch.equal(conv(x, edge_index, etype),
                           _advanced_index_layer(conv, x, edge_index, etype))
    runs = []
    for _ in range(REPEATS):
        conv.zero_grad(set_to_none=True)
        xg = x.clone().requires_grad_(True)
        (conv(xg, edge_index, etype) * w_out).sum().backward()
        runs.append([*_grads(conv), xg.grad.clone()])
    _assert_all_equal(runs)


def _closure_graphs() -> FormulaGraphs:
    tasks = [t.strip() for t in TASKS.read_text().splitlines()
             if t.strip() and not t.lstrip().startswith("#")]
    return FormulaGraphs(build_closure(tasks, PROPS).formulas, PROPS)


def test_critic_gathers_the_advanced_index_rows_and_repeats_its_gradients(two_threads):
    graphs = _closure_graphs()
    graph = graphs.all()
    # The closure's DAG shares sub-formulas: some (source, relation) pairs send repeatedly.
    pairs = graph.edge_index[0] * 4 + graph.edge_type
    assert len(torch.unique(pairs)) < len(pairs)
    torch.manual_seed(0)
    cfg = CriticConfig(obs_dim=4, act_dim=2, horizon=5, propositions=PROPS, hidden=(64, 64))
    critic = TwinCritic(cfg, LimitsNormalizer(-np.ones(6, np.float32), np.ones(6, np.float32)))
    with torch.no_grad():
        critic.encoders[0].conv.bias.normal_()
    batch = 4096
    g = torch.Generator().manual_seed(3)
    state = torch.rand(batch, cfg.state_dim, generator=g) * 2 - 1
    option = torch.rand(batch, cfg.option_dim, generator=g) * 2 - 1
    pos = torch.randint(len(graphs), (batch,), generator=g)  # each formula ~14 times
    y = torch.rand(batch, generator=g)

    with torch.no_grad():
        e = critic.embed1(graph)
        assert torch.equal(e, _advanced_index_encoder(critic.encoders[0], graph))
        q1, q2 = critic(state, option, graph, pos)
        assert torch.equal(q1, critic.q1.value(state, option, e[pos]))
        assert torch.equal(q2, critic.q2.value(state, option, e[pos]))
    runs = []
    for _ in range(REPEATS):
        critic.zero_grad(set_to_none=True)
        q1, q2 = critic(state, option, graph, pos)
        (((q1 - y) ** 2).mean() + ((q2 - y) ** 2).mean()).backward()
        runs.append(_grads(critic))
    _assert_all_equal(runs)
