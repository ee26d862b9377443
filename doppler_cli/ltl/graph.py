"""Formula -> typed graph for the R-GCN formula encoder (after LTL2Action / LTLDoG).

* Nodes are the AST nodes of the formula *unfolded as a tree*: a sub-formula that occurs
  twice gives two nodes (as LTL2Action's tree does), so every node but the root has one
  parent.  Node 0 is the root; the rest follow in pre-order (children left to right).
* n-ary ``&``/``|`` are binarized to the right, ``a & b & c`` -> ``and(a, and(b, c))``, so
  every binary node has exactly one ``arg1`` and one ``arg2`` child, like LTL2Action's binary
  formulas.  Operands are in the canonical (sorted) order.
* Features: one-hot over :data:`OPERATOR_VOCABULARY` followed by the propositions list.
* Edge types (:data:`EDGE_TYPES`): ``self`` (every node to itself), ``arg`` (the child of a
  unary operator to it), ``arg1``/``arg2`` (the first/second child of a binary operator to
  it).  Edges point CHILD -> PARENT, so messages flow toward the root, whose embedding is
  the formula's; ``edge_index[0]`` are sources and ``edge_index[1]`` targets (the
  torch-geometric convention).  Self edges come first (node order), then child edges.
"""

from __future__ import annotations

import functools
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from .syntax import AND, OR, PROP, UNTIL, Formula

__all__ = [
    "EDGE_TYPES",
    "OPERATOR_VOCABULARY",
    "FormulaGraph",
    "GraphBatch",
    "batch_graphs",
    "formula_graph",
    "graph_vocabulary",
]

OPERATOR_VOCABULARY = ("and", "or", "not", "next", "until", "eventually", "always", "true", "false")
EDGE_TYPES = ("self", "arg", "arg1", "arg2")
_SELF, _ARG, _ARG1, _ARG2 = range(4)
_OP_INDEX = {op: i for i, op in enumerate(OPERATOR_VOCABULARY)}
_BINARY = (AND, OR, UNTIL)


@dataclass(frozen=True, eq=False)
class FormulaGraph:
    """One formula's graph: ``x`` (N, V) float32, ``edge_index`` (2, E) int64 (row 0 child,
    row 1 parent), ``edge_type`` (E,) int64 into :data:`EDGE_TYPES`, ``vocabulary`` (V,)."""

    x: np.ndarray
    edge_index: np.ndarray
    edge_type: np.ndarray
    vocabulary: tuple[str, ...]

    @property
    def num_nodes(self) -> int:
        return int(self.x.shape[0])


@dataclass(frozen=True, eq=False)
class GraphBatch:
    """Several graphs as one disjoint graph: node arrays concatenated, edges offset;
    ``batch`` (N,) gives each node's graph and ``root_index`` (B,) each graph's root."""

    x: np.ndarray
    edge_index: np.ndarray
    edge_type: np.ndarray
    batch: np.ndarray
    root_index: np.ndarray
    vocabulary: tuple[str, ...]

    @property
    def num_graphs(self) -> int:
        return int(self.root_index.shape[0])


def graph_vocabulary(propositions: Sequence[str]) -> tuple[str, ...]:
    """The feature names: the operators, then ``propositions`` in the given order."""
    props = tuple(propositions)
    if len(set(props)) != len(props):
        raise ValueError("propositions must be distinct")
    return OPERATOR_VOCABULARY + props


def formula_graph(formula: Formula, propositions: Sequence[str]) -> FormulaGraph:
    """The graph of ``formula`` with propositions one-hot in the order of ``propositions``.
    Equal formulas give identical (cached, read-only) arrays."""
    return _graph(formula, tuple(propositions))


@functools.lru_cache(maxsize=1 << 16)
def _graph(formula: Formula, props: tuple[str, ...]) -> FormulaGraph:
    vocab = graph_vocabulary(props)
    prop_index = {p: len(OPERATOR_VOCABULARY) + i for i, p in enumerate(props)}
    feats: list[int] = []
    src: list[int] = []
    dst: list[int] = []
    etype: list[int] = []
    # Stack items: (op, args, name, parent, edge type).  A binarized tail of an n-ary
    # operator is a pseudo node (op, args[1:], None).
    stack: list[tuple[str, tuple[Formula, ...], str | None, int, int]] = [
        (formula.op, formula.args, formula.name, -1, _SELF)
    ]
    while stack:
        op, args, name, parent, kind = stack.pop()
        node = len(feats)
        if op is PROP:
            if name not in prop_index:
                raise ValueError(f"proposition {name!r} is not in the propositions list")
            feats.append(prop_index[name])
        else:
            feats.append(_OP_INDEX[op])
        if parent >= 0:
            src.append(node)
            dst.append(parent)
            etype.append(kind)
        if op in _BINARY:
            first = args[0]
            if len(args) > 2:
                second = (op, args[1:], None)
            else:
                second = (args[1].op, args[1].args, args[1].name)
            # Push the second child first so the first child gets the next (pre-order) id.
            stack.append((*second, node, _ARG2))
            stack.append((first.op, first.args, first.name, node, _ARG1))
        elif args:
            child = args[0]
            stack.append((child.op, child.args, child.name, node, _ARG))
    n = len(feats)
    x = np.zeros((n, len(vocab)), dtype=np.float32)
    x[np.arange(n), feats] = 1.0
    nodes = np.arange(n, dtype=np.int64)
    edge_index = np.stack(
        [
            np.concatenate([nodes, np.asarray(src, dtype=np.int64)]),
            np.concatenate([nodes, np.asarray(dst, dtype=np.int64)]),
        ]
    )
    edge_type = np.concatenate(
        [np.full(n, _SELF, dtype=np.int64), np.asarray(etype, dtype=np.int64)]
    )
    for arr in (x, edge_index, edge_type):
        arr.flags.writeable = False
    return FormulaGraph(x=x, edge_index=edge_index, edge_type=edge_type, vocabulary=vocab)


def batch_graphs(graphs: Sequence[FormulaGraph]) -> GraphBatch:
    """Concatenate graphs (same vocabulary) into one :class:`GraphBatch`."""
    if not graphs:
        raise ValueError("batch_graphs needs at least one graph")
    vocab = graphs[0].vocabulary
    for g in graphs:
        if g.vocabulary != vocab:
            raise ValueError("all graphs in a batch must share one vocabulary")
    sizes = np.array([g.num_nodes for g in graphs], dtype=np.int64)
    offsets = np.concatenate([[0], np.cumsum(sizes)[:-1]]).astype(np.int64)
    edge_index = np.concatenate(
        [g.edge_index + off for g, off in zip(graphs, offsets, strict=True)], axis=1
    )
    return GraphBatch(
        x=np.concatenate([g.x for g in graphs], axis=0),
        edge_index=edge_index,
        edge_type=np.concatenate([g.edge_type for g in graphs]),
        batch=np.repeat(np.arange(len(graphs), dtype=np.int64), sizes),
        root_index=offsets,
        vocabulary=vocab,
    )
