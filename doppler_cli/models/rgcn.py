"""The R-GCN formula encoder (after LTL2Action's ``RGCNRootShared``).

A formula's graph (``ltl.graph``: AST nodes one-hot over operators and propositions, typed
edges self/arg/arg1/arg2 pointing child -> parent) is embedded as

    h0 = W_in x                                   (one-hot -> hidden, no activation)
    h  = tanh(RelationalConv([h, h0]))  8 times   (ONE shared relational layer)
    e  = h[root]                                  (root readout)

with hidden = 32. Concatenating h0 at every application lets the shared layer see each
node's own type however deep the messages have travelled (LTL2Action's design), and 8
applications cover the height of every formula in the task sets (Maze2d's is at most 6).

:class:`RelationalConv` is torch-geometric's ``RGCNConv`` (no basis or block decomposition,
mean aggregation, root weight, bias) written out in plain torch: the same parameters under
the same names, initialised with the same random draws in the same order, so a seeded
encoder and its checkpoints are those that ``RGCNConv`` gives. The tests check it against
``RGCNConv`` (its initialisation and its ``forward``) where torch-geometric is installed.

:class:`FormulaGraphs` holds a fixed list of formulas (a closure's rows) as one DAG of their
distinct sub-formulas, so a training step encodes every distinct subtree of the closure once
and gathers the root embeddings its batch needs.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import torch
from torch import Tensor, nn

from doppler_cli.ltl import EDGE_TYPES, Formula, formula_graph, graph_vocabulary

__all__ = ["FormulaEncoder", "FormulaGraphs", "GraphTensors", "RelationalConv"]


@dataclass(frozen=True)
class GraphTensors:
    """A batch of formula graphs as tensors: ``x`` (N, V) float, ``edge_index`` (2, E) long
    (row 0 child, row 1 parent), ``edge_type`` (E,) long, ``root`` (G,) long (node of each
    graph's root, in batch order)."""

    x: Tensor
    edge_index: Tensor
    edge_type: Tensor
    root: Tensor

    @property
    def num_graphs(self) -> int:
        return int(self.root.shape[0])


class FormulaGraphs:
    """The graphs of ``formulas`` as ONE shared DAG of distinct sub-formulas, on ``device``.

    Messages flow child -> parent only (plus self edges), so after any number of layers a
    node's embedding is a function of its own subtree: equal subtrees have equal embeddings
    wherever they occur. The per-formula trees of ``ltl.graph`` can therefore be merged into
    a DAG with one node per distinct subtree (operator or proposition + its children by edge
    type), and every formula's root embedding is exactly the one its own tree gives (the
    tests check it against ``RGCNConv`` on the trees). Maze2d's 292-formula closure has 3112
    tree nodes but 390 distinct subtrees, so encoding the whole closure costs less than the
    trees of one batch's formulas.

    ``all()`` is the DAG with every formula's root; ``select(rows)`` the same DAG with the
    roots of ``formulas[rows]`` in that order (rows may repeat): the encoder runs over the
    whole DAG once and gathers.
    """

    def __init__(self, formulas: Sequence[Formula], propositions: Sequence[str],
                 device: str | torch.device = "cpu") -> None:
        if not formulas:
            raise ValueError("FormulaGraphs needs at least one formula")
        self.formulas = tuple(formulas)
        self.propositions = tuple(propositions)
        self.vocabulary = graph_vocabulary(self.propositions)
        index: dict[tuple, int] = {}
        feats: list[int] = []
        src: list[int] = []
        dst: list[int] = []
        etype: list[int] = []
        roots: list[int] = []
        for f in self.formulas:
            g = formula_graph(f, self.propositions)
            n = g.num_nodes
            feat = g.x.argmax(axis=1)
            children: list[list[tuple[int, int]]] = [[] for _ in range(n)]
            for c, p, t in zip(g.edge_index[0], g.edge_index[1], g.edge_type, strict=True):
                if t != 0:  # 0 is the self edge, re-added per DAG node below
                    children[int(p)].append((int(t), int(c)))
            dag_id = [0] * n
            # Pre-order numbering puts children after their parent: go bottom-up.
            for v in reversed(range(n)):
                kids = tuple(sorted((t, dag_id[c]) for t, c in children[v]))
                key = (int(feat[v]), kids)
                node = index.get(key)
                if node is None:
                    node = index[key] = len(feats)
                    feats.append(int(feat[v]))
                    for t, c in kids:
                        src.append(c)
                        dst.append(node)
                        etype.append(t)
                dag_id[v] = node
            roots.append(dag_id[0])
        n_nodes = len(feats)
        dev = torch.device(device)
        x = torch.zeros(n_nodes, len(self.vocabulary))
        x[torch.arange(n_nodes), torch.as_tensor(feats, dtype=torch.long)] = 1.0
        x = x.to(dev)
        nodes = list(range(n_nodes))
        self._edge_index = torch.as_tensor([nodes + src, nodes + dst], dtype=torch.long,
                                           device=dev)
        self._edge_type = torch.as_tensor([0] * n_nodes + etype, dtype=torch.long, device=dev)
        self._x = x
        self._roots = torch.as_tensor(roots, dtype=torch.long, device=dev)
        self.device = dev

    def __len__(self) -> int:
        return len(self.formulas)

    @property
    def vocab_size(self) -> int:
        return len(self.vocabulary)

    @property
    def num_nodes(self) -> int:
        """Distinct subtrees: the nodes the encoder runs over."""
        return int(self._x.shape[0])

    def all(self) -> GraphTensors:
        """Every formula, in list order."""
        return GraphTensors(self._x, self._edge_index, self._edge_type, self._roots)

    def select(self, rows: np.ndarray | Tensor | Sequence[int]) -> GraphTensors:
        """The roots of ``formulas[rows]`` (over the shared DAG)."""
        r = rows if isinstance(rows, Tensor) else torch.as_tensor(np.asarray(rows, np.int64))
        return GraphTensors(self._x, self._edge_index, self._edge_type,
                            self._roots[r.to(device=self.device, dtype=torch.long)])


class RelationalConv(nn.Module):
    """One relational graph convolution with mean aggregation per relation:

        out[i] = x[i] @ root + bias + sum_r mean_{j -> i under r} x[j] @ weight[r]

    ``weight`` (relations, in, out), ``root`` (in, out) and ``bias`` (out,) are registered in
    that order and initialised as ``RGCNConv`` does: Glorot-uniform ``weight`` then ``root``
    (bound sqrt(6 / (in + out)), over the last two dimensions), zero ``bias``.

    ``forward`` evaluates the layer as one matmul, one gather and one ``index_add``. PyG's
    ``RGCNConv.forward`` loops over the relations with several Python-level ops each, and on
    these small graphs (a batch of formulas is a few thousand nodes) that overhead, 8
    applications x 4 encoders per critic step, was most of a CPU training step.
    """

    def __init__(self, in_channels: int, out_channels: int, num_relations: int) -> None:
        super().__init__()
        self.in_channels = in_channels
        self.out_channels = out_channels
        self.num_relations = num_relations
        self.weight = nn.Parameter(torch.empty(num_relations, in_channels, out_channels))
        self.root = nn.Parameter(torch.empty(in_channels, out_channels))
        self.bias = nn.Parameter(torch.empty(out_channels))
        self.reset_parameters()

    def reset_parameters(self) -> None:
        """Glorot-uniform ``weight`` and ``root`` (drawn in that order), zero ``bias``."""
        with torch.no_grad():
            for p in (self.weight, self.root):
                bound = math.sqrt(6.0 / (p.size(-2) + p.size(-1)))
                p.uniform_(-bound, bound)
            self.bias.zero_()

    def edge_norm(self, edge_index: Tensor, edge_type: Tensor, n: int) -> Tensor:
        """1 / (in-degree of each edge's target under the edge's relation): the mean."""
        r = self.num_relations
        key = edge_index[1] * r + edge_type
        deg = torch.zeros(n * r, dtype=torch.float32, device=key.device)
        deg.index_add_(0, key, torch.ones_like(key, dtype=torch.float32))
        return deg[key].reciprocal()

    def stacked_weight(self) -> Tensor:
        """``weight`` as one (in, relations * out) matrix: every relation in one matmul."""
        r, c_in, c_out = self.weight.shape
        return self.weight.permute(1, 0, 2).reshape(c_in, r * c_out)

    def propagate(self, x: Tensor, edge_index: Tensor, edge_type: Tensor, norm: Tensor,
                  weight: Tensor) -> Tensor:
        """The layer given :meth:`edge_norm` and :meth:`stacked_weight`, which a caller
        applying it several times to one graph computes once."""
        n, r = x.shape[0], self.num_relations
        c_out = self.out_channels
        hw = (x @ weight).view(n * r, c_out)  # row i * r + t: node i under relation t
        src, dst = edge_index[0], edge_index[1]
        # The rows hw[src, edge_type] as index_select, not advanced indexing: a node sends
        # along many edges, and the backward of advanced indexing with repeated indices
        # (index_put_ with accumulate) sums them in thread order on CPU; index_select's
        # (index_add_) sums in edge order at any thread count.
        msg = hw.index_select(0, src * r + edge_type) * norm[:, None]
        out = torch.zeros(n, c_out, dtype=x.dtype, device=x.device).index_add_(0, dst, msg)
        out = out + x @ self.root
        return out + self.bias

    def forward(self, x: Tensor, edge_index: Tensor, edge_type: Tensor) -> Tensor:
        norm = self.edge_norm(edge_index, edge_type, x.shape[0])
        return self.propagate(x, edge_index, edge_type, norm, self.stacked_weight())

    def extra_repr(self) -> str:
        return (f"{self.in_channels}, {self.out_channels}, "
                f"num_relations={self.num_relations}")


class FormulaEncoder(nn.Module):
    """R-GCN over formula graphs: one shared ``RelationalConv(2h, h)`` applied ``layers``
    times on ``[h, h0]`` with tanh, root readout; ``forward(graph) -> (G, hidden)``.

    The graph's edge norms and the stacked relation weights are computed once per forward
    and shared by the ``layers`` applications.
    """

    def __init__(self, vocab_size: int, hidden: int = 32, layers: int = 8) -> None:
        super().__init__()
        if hidden < 1 or layers < 1:
            raise ValueError("hidden and layers must be >= 1")
        self.hidden = hidden
        self.layers = layers
        self.input = nn.Linear(vocab_size, hidden)
        # Mean aggregation per relation (RGCNConv's default); in a formula tree every node has
        # at most one child per edge type plus its self edge, so it is also the sum.
        self.conv = RelationalConv(2 * hidden, hidden, num_relations=len(EDGE_TYPES))

    @property
    def out_dim(self) -> int:
        return self.hidden

    def forward(self, graph: GraphTensors) -> Tensor:
        h0 = self.input(graph.x)
        h = h0
        norm = self.conv.edge_norm(graph.edge_index, graph.edge_type, h0.shape[0])
        weight = self.conv.stacked_weight()
        for _ in range(self.layers):
            h = torch.tanh(self.conv.propagate(torch.cat([h, h0], dim=1), graph.edge_index,
                                               graph.edge_type, norm, weight))
        # The rows h[graph.root] (roots repeat under select()), gathered as in propagate.
        return h.index_select(0, graph.root)
