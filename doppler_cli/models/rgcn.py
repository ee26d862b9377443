"""The R-GCN formula encoder (after LTL2Action's ``RGCNRootShared``) on torch-geometric.

A formula's graph (``ltl.graph``: AST nodes one-hot over operators and propositions, typed
edges self/arg/arg1/arg2 pointing child -> parent) is embedded as

    h0 = W_in x                                   (one-hot -> hidden, no activation)
    h  = tanh(RGCNConv([h, h0]))   8 times        (ONE shared relational layer)
    e  = h[root]                                  (root readout)

with hidden = 32. Concatenating h0 at every application lets the shared layer see each
node's own type however deep the messages have travelled (LTL2Action's design), and 8
applications cover the height of every formula in the task sets (Maze2d's is at most 6).

:class:`FormulaGraphs` holds a fixed list of formulas (a closure's rows) as one DAG of their
distinct sub-formulas, so a training step encodes every distinct subtree of the closure once
and gathers the root embeddings its batch needs.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import torch
from torch import Tensor, nn
from torch_geometric.nn import RGCNConv

from doppler_cli.ltl import EDGE_TYPES, Formula, formula_graph, graph_vocabulary

__all__ = ["FormulaEncoder", "FormulaGraphs", "GraphTensors"]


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


class FormulaEncoder(nn.Module):
    """R-GCN over formula graphs: one shared ``RGCNConv(2h, h)`` applied ``layers`` times on
    ``[h, h0]`` with tanh, root readout; ``forward(graph) -> (G, hidden)``.

    ``fast=True`` (the default) evaluates the same ``RGCNConv`` -- its weights, its mean
    aggregation per relation, its root weight and bias -- as one matmul, one gather and one
    ``index_add`` per application. PyG's ``forward`` loops over the relations with several
    Python-level ops each, and on these small graphs (a batch of formulas is a few thousand
    nodes) that overhead, 8 applications x 4 encoders per critic step, was most of a CPU
    training step. ``fast=False`` calls ``RGCNConv.forward`` itself; the tests check the two
    agree to float rounding.
    """

    def __init__(self, vocab_size: int, hidden: int = 32, layers: int = 8,
                 fast: bool = True) -> None:
        super().__init__()
        if hidden < 1 or layers < 1:
            raise ValueError("hidden and layers must be >= 1")
        self.hidden = hidden
        self.layers = layers
        self.fast = fast
        self.input = nn.Linear(vocab_size, hidden)
        # Mean aggregation per relation (PyG's default); in a formula tree every node has at
        # most one child per edge type plus its self edge, so it is also the sum.
        self.conv = RGCNConv(2 * hidden, hidden, num_relations=len(EDGE_TYPES))

    @property
    def out_dim(self) -> int:
        return self.hidden

    def _edge_norm(self, graph: GraphTensors, n: int) -> Tensor:
        """1 / (in-degree of each edge's target under the edge's relation): PyG's mean."""
        r = self.conv.num_relations
        key = graph.edge_index[1] * r + graph.edge_type
        deg = torch.zeros(n * r, dtype=torch.float32, device=key.device)
        deg.index_add_(0, key, torch.ones_like(key, dtype=torch.float32))
        return deg[key].reciprocal()

    def _conv(self, x: Tensor, graph: GraphTensors, norm: Tensor, weight: Tensor) -> Tensor:
        """``self.conv(x, edge_index, edge_type)`` in closed form (see the class docstring)."""
        n = x.shape[0]
        r, _, c_out = self.conv.weight.shape
        hw = (x @ weight).view(n, r, c_out)  # every node through every relation's weight
        src, dst = graph.edge_index[0], graph.edge_index[1]
        msg = hw[src, graph.edge_type] * norm[:, None]
        out = torch.zeros(n, c_out, dtype=x.dtype, device=x.device).index_add_(0, dst, msg)
        if self.conv.root is not None:
            out = out + x @ self.conv.root
        if self.conv.bias is not None:
            out = out + self.conv.bias
        return out

    def forward(self, graph: GraphTensors) -> Tensor:
        h0 = self.input(graph.x)
        h = h0
        if self.fast:
            n = h0.shape[0]
            norm = self._edge_norm(graph, n)
            r, c_in, c_out = self.conv.weight.shape
            weight = self.conv.weight.permute(1, 0, 2).reshape(c_in, r * c_out)
            for _ in range(self.layers):
                h = torch.tanh(self._conv(torch.cat([h, h0], dim=1), graph, norm, weight))
        else:
            for _ in range(self.layers):
                h = torch.tanh(self.conv(torch.cat([h, h0], dim=1), graph.edge_index,
                                         graph.edge_type))
        return h[graph.root]
