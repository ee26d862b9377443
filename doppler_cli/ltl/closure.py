"""The progression closure cl(D) of a task set and its transition table.

:func:`build_closure` runs a breadth-first search over progression from the given formulas
under a fixed list of truth assignments, and tabulates ``next[f, a]`` (the index of
``prog(formula_f, assignment_a)``) and ``reward[f, a]`` (the paper's step reward), so that
training and planning progress formulas by table lookup, vectorized over a batch.

Truth assignments (``assignments=``):

``"exclusive"`` (default)
    the labelers' regions are disjoint, so at most one proposition holds at a step: index 0
    is the empty assignment and index ``i + 1`` is ``{propositions[i]}`` (P + 1 of them);
``"all"``
    every subset, index ``a`` = bit mask with bit ``i`` for ``propositions[i]`` (index 0 is
    empty, 1 is ``{p0}``, 2 is ``{p1}``, 3 is ``{p0, p1}``, ...; 2**P of them).

Formula order: the given tasks first in the given order (duplicates dropped), then the
discovered formulas in BFS order (formula by formula, assignment by assignment), then
``true`` and ``false`` if progression did not reach them.  The same input always gives the
same closure, byte for byte.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from typing import Any

import numpy as np

from .progression import step_reward
from .syntax import FALSE, TRUE, Formula, LTLSyntaxError, Prop, ast_height, formula_depth, parse

__all__ = ["ASSIGNMENT_MODES", "Closure", "SCHEMA", "assignments_for", "build_closure"]

SCHEMA = "doppler.closure/1"
ASSIGNMENT_MODES = ("exclusive", "all")
_MAX_ALL_PROPS = 16  # 2**16 assignments per formula is already more than any env needs


def assignments_for(propositions: Sequence[str], mode: str = "exclusive") -> list[frozenset[str]]:
    """The truth assignments of ``mode`` over ``propositions``, in table-column order."""
    props = list(propositions)
    if mode == "exclusive":
        return [frozenset()] + [frozenset((p,)) for p in props]
    if mode == "all":
        if len(props) > _MAX_ALL_PROPS:
            raise ValueError(f"assignments='all' over {len(props)} propositions is too many")
        return [
            frozenset(p for i, p in enumerate(props) if a >> i & 1) for a in range(1 << len(props))
        ]
    raise ValueError(f"unknown assignment mode {mode!r} (choose from exclusive, all)")


def _check_props(propositions: Iterable[str]) -> tuple[str, ...]:
    props = tuple(propositions)
    if not props:
        raise ValueError("propositions must not be empty")
    if len(set(props)) != len(props):
        raise ValueError("propositions must be distinct")
    for p in props:
        Prop(p)  # validates the name
    return props


class Closure:
    """A progression closure with its transition table (build with :func:`build_closure`).

    Attributes: ``propositions`` (tuple of names), ``assignment_mode``, ``assignments``
    (tuple of frozensets, the table columns), ``formulas`` (tuple of formulas, the rows),
    ``n_tasks`` (the first ``n_tasks`` rows are the given tasks), ``next`` ((F, A) int32),
    ``reward`` ((F, A) int8, values in {-1, 0, 1}), ``true_index``, ``false_index`` and
    ``terminal`` ((F,) bool, True at ``true`` and ``false``).  Arrays are read-only.
    """

    def __init__(
        self,
        propositions: Sequence[str],
        assignment_mode: str,
        formulas: Sequence[Formula],
        n_tasks: int,
        next_table: np.ndarray,
        reward_table: np.ndarray,
    ) -> None:
        self.propositions = tuple(propositions)
        self.assignment_mode = assignment_mode
        self.assignments = tuple(assignments_for(self.propositions, assignment_mode))
        self.formulas = tuple(formulas)
        self.n_tasks = int(n_tasks)
        self.next = np.ascontiguousarray(next_table, dtype=np.int32)
        self.reward = np.ascontiguousarray(reward_table, dtype=np.int8)
        self.next.flags.writeable = False
        self.reward.flags.writeable = False
        self._index = {f: i for i, f in enumerate(self.formulas)}
        self._assign_index = {a: i for i, a in enumerate(self.assignments)}
        self.true_index = self._index[TRUE]
        self.false_index = self._index[FALSE]
        self.terminal = np.zeros(len(self.formulas), dtype=bool)
        self.terminal[[self.true_index, self.false_index]] = True
        self.terminal.flags.writeable = False
        # Flat views make one np.take per lookup instead of 2-D fancy indexing (faster).
        self._next_flat = self.next.reshape(-1)
        self._reward_flat = self.reward.reshape(-1)
        self._bits = (1 << np.arange(len(self.propositions), dtype=np.int64)).astype(np.int64)

    # ------------------------------------------------------------------ basic access

    def __len__(self) -> int:
        return len(self.formulas)

    def __repr__(self) -> str:
        return (
            f"Closure({self.n_tasks} tasks, {len(self.formulas)} formulas, "
            f"{len(self.assignments)} {self.assignment_mode} assignments)"
        )

    @property
    def tasks(self) -> tuple[Formula, ...]:
        """The given task formulas (the first ``n_tasks`` rows)."""
        return self.formulas[: self.n_tasks]

    def index(self, formula: Formula | str) -> int:
        """Row of ``formula`` (a formula or its text); KeyError if it is not in the closure."""
        f = parse(formula, self.propositions)
        try:
            return self._index[f]
        except KeyError:
            raise KeyError(f"formula {str(f)!r} is not in the closure") from None

    def __contains__(self, formula: object) -> bool:
        return formula in self._index

    def assignment_index(self, true_props: Iterable[str]) -> int:
        """Column of the assignment whose true propositions are ``true_props``; ValueError if
        the assignment mode does not allow it (e.g. two propositions under ``exclusive``)."""
        sigma = frozenset(true_props)
        try:
            return self._assign_index[sigma]
        except KeyError:
            unknown = sorted(sigma - set(self.propositions))
            if unknown:
                raise ValueError(f"unknown proposition {unknown[0]!r}") from None
            raise ValueError(
                f"assignment {sorted(sigma)} is not allowed with "
                f"assignments={self.assignment_mode!r}"
            ) from None

    def assignment_indices(self, labels: np.ndarray) -> np.ndarray:
        """Map a label matrix ``(..., P)`` of 0/1 (column ``i`` = ``propositions[i]``) to
        assignment indices ``(...)`` int64; ValueError names the first row the assignment
        mode does not allow."""
        lab = np.asarray(labels)
        P = len(self.propositions)
        if lab.ndim == 0 or lab.shape[-1] != P:
            raise ValueError(f"labels must have shape (..., {P}), got {lab.shape}")
        if lab.dtype != np.bool_:
            if lab.size and (lab.min() < 0 or lab.max() > 1):
                raise ValueError("labels must be 0/1")
            lab = lab.astype(bool)
        if self.assignment_mode == "all":
            return lab.astype(np.int64) @ self._bits
        count = lab.sum(axis=-1)
        bad = np.argwhere(count > 1)
        if bad.size:
            row = tuple(int(i) for i in bad[0])
            names = [p for p, v in zip(self.propositions, lab[row], strict=True) if v]
            where = row[0] if len(row) == 1 else row
            raise ValueError(
                f"label row {where} has {len(names)} true propositions ({', '.join(names)}) "
                "but assignments='exclusive' allows at most one"
            )
        return np.where(count == 0, 0, lab.argmax(axis=-1) + 1).astype(np.int64)

    # ------------------------------------------------------------------ vectorized steps

    def lookup(self, formula_idx: Any, assign_idx: Any) -> tuple[np.ndarray, np.ndarray]:
        """``(next[formula_idx, assign_idx], reward[formula_idx, assign_idx])`` for arrays of
        non-negative indices of any (broadcastable) shape."""
        flat = np.asarray(formula_idx, dtype=np.int64) * len(self.assignments)
        flat += np.asarray(assign_idx, dtype=np.int64)
        return np.take(self._next_flat, flat), np.take(self._reward_flat, flat)

    def rollout(self, formula_idx: Any, assign_idx: Any) -> tuple[np.ndarray, np.ndarray]:
        """Progress along assignment sequences.

        ``assign_idx`` is ``(..., T)`` and ``formula_idx`` broadcasts to its leading shape.
        Returns ``(formulas (..., T+1) int32, rewards (..., T) int8)`` where
        ``formulas[..., 0]`` is the start and ``formulas[..., t+1]`` the formula after step
        ``t``.  ``true``/``false`` are absorbing with reward 0, so the episode's rewards stop
        where it ends."""
        a = np.asarray(assign_idx, dtype=np.int64)
        if a.ndim == 0:
            raise ValueError("assign_idx must have a time axis (..., T)")
        f = np.broadcast_to(np.asarray(formula_idx, dtype=np.int64), a.shape[:-1]).copy()
        T = a.shape[-1]
        seq = np.empty(a.shape[:-1] + (T + 1,), dtype=np.int32)
        rew = np.empty(a.shape, dtype=np.int8)
        seq[..., 0] = f
        for t in range(T):
            nf, r = self.lookup(f, a[..., t])
            seq[..., t + 1] = nf
            rew[..., t] = r
            f = nf
        return seq, rew

    def progress_labels(
        self, formula_idx: Any, labels: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`rollout` on a label matrix ``(..., T, P)`` (see :meth:`assignment_indices`);
        ``formula_idx`` is a scalar or ``(...)`` array of rows."""
        return self.rollout(formula_idx, self.assignment_indices(labels))

    def option_reward(
        self, formula_idx: Any, labels: np.ndarray, gamma: float
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Vectorized option reward over labels ``(..., T, P)``: returns
        ``(sum_t gamma**t r_t (...) float64, done (...) bool, phi_k rows (...) int32)``."""
        seq, rew = self.progress_labels(formula_idx, labels)
        disc = np.power(float(gamma), np.arange(rew.shape[-1], dtype=np.float64))
        last = seq[..., -1]
        return rew.astype(np.float64) @ disc, self.terminal[last], last

    # ------------------------------------------------------------------ reporting, JSON

    def summary(self) -> dict[str, Any]:
        """Sizes for logs and the CLI's JSON summary line."""
        return {
            "tasks": self.n_tasks,
            "formulas": len(self.formulas),
            "assignments": len(self.assignments),
            "assignment_mode": self.assignment_mode,
            "propositions": len(self.propositions),
            "max_depth": max(formula_depth(f) for f in self.formulas),
            "max_height": max(ast_height(f) for f in self.formulas),
        }

    def to_json_dict(self) -> dict[str, Any]:
        """A JSON-ready dict (``schema`` ``doppler.closure/1``); deterministic."""
        return {
            "schema": SCHEMA,
            "propositions": list(self.propositions),
            "assignment_mode": self.assignment_mode,
            "assignments": [[p for p in self.propositions if p in a] for a in self.assignments],
            "formulas": [str(f) for f in self.formulas],
            "tasks": self.n_tasks,
            "next": self.next.tolist(),
            "reward": self.reward.tolist(),
        }

    @classmethod
    def from_json_dict(cls, d: Mapping[str, Any], verify: bool = True) -> Closure:
        """Rebuild from :meth:`to_json_dict` output, validating every field (ValueError
        naming the field).  ``verify`` also re-checks each table entry by progression."""
        if not isinstance(d, Mapping):
            raise ValueError("closure: expected a JSON object")
        if d.get("schema") != SCHEMA:
            got = d.get("schema")
            raise ValueError(f"closure field 'schema': expected {SCHEMA!r}, got {got!r}")
        for key in ("propositions", "assignments", "formulas", "tasks", "next", "reward"):
            if key not in d:
                raise ValueError(f"closure field {key!r} is missing")
        try:
            if not isinstance(d["propositions"], list):
                raise ValueError("expected a list")
            props = _check_props(d["propositions"])
        except ValueError as err:
            raise ValueError(f"closure field 'propositions': {err}") from None
        mode = d.get("assignment_mode")
        assigns = d["assignments"]
        if not isinstance(assigns, list) or not all(isinstance(a, list) for a in assigns):
            raise ValueError("closure field 'assignments': expected a list of lists of names")
        given = [frozenset(a) for a in assigns]
        if mode is None:  # infer it from the columns
            mode = "exclusive" if len(given) == len(props) + 1 else "all"
        if mode not in ASSIGNMENT_MODES:
            raise ValueError(f"closure field 'assignment_mode': unknown mode {mode!r}")
        if given != assignments_for(props, mode):
            raise ValueError(
                f"closure field 'assignments': not the {mode!r} assignments over {list(props)}"
            )
        texts = d["formulas"]
        if not isinstance(texts, list) or not all(isinstance(t, str) for t in texts):
            raise ValueError("closure field 'formulas': expected a list of strings")
        formulas = []
        for i, t in enumerate(texts):
            try:
                formulas.append(parse(t, props))
            except LTLSyntaxError as err:
                raise ValueError(f"closure field 'formulas[{i}]': {err}") from None
        if len(set(formulas)) != len(formulas):
            raise ValueError("closure field 'formulas': two entries are the same formula")
        for const in (TRUE, FALSE):
            if const not in formulas:
                raise ValueError(f"closure field 'formulas': {const} is missing")
        n_tasks = d["tasks"]
        if isinstance(n_tasks, bool) or not isinstance(n_tasks, int):
            raise ValueError("closure field 'tasks': expected an integer")
        if not 0 <= n_tasks <= len(formulas):
            raise ValueError(f"closure field 'tasks': {n_tasks} is not in [0, {len(formulas)}]")
        F, A = len(formulas), len(given)
        tables = {}
        for key, lo, hi in (("next", 0, F - 1), ("reward", -1, 1)):
            try:
                arr = np.asarray(d[key])
            except (ValueError, TypeError):
                raise ValueError(f"closure field {key!r}: not a rectangular table") from None
            if arr.shape != (F, A):
                raise ValueError(f"closure field {key!r}: shape {arr.shape}, expected {(F, A)}")
            if arr.size and not np.issubdtype(arr.dtype, np.integer):
                raise ValueError(f"closure field {key!r}: entries must be integers")
            if arr.size and (arr.min() < lo or arr.max() > hi):
                raise ValueError(f"closure field {key!r}: entries must be in [{lo}, {hi}]")
            tables[key] = arr
        if verify:
            nxt, rew = tables["next"], tables["reward"]
            for i, f in enumerate(formulas):
                for j, sigma in enumerate(given):
                    g, r = step_reward(f, sigma)
                    if formulas[nxt[i, j]] is not g:
                        raise ValueError(
                            f"closure field 'next[{i}][{j}]': progression of {str(f)!r} on "
                            f"{sorted(sigma)} is {str(g)!r}, table says "
                            f"{str(formulas[nxt[i, j]])!r}"
                        )
                    if rew[i, j] != r:
                        raise ValueError(f"closure field 'reward[{i}][{j}]': expected {r}")
        return cls(props, mode, formulas, n_tasks, tables["next"], tables["reward"])


def build_closure(
    formulas: Iterable[Formula | str],
    propositions: Sequence[str],
    assignments: str = "exclusive",
    max_formulas: int = 1_000_000,
) -> Closure:
    """BFS closure of ``formulas`` (formulas or texts) under progression over the
    ``assignments`` of ``propositions`` (see the module docstring for the orders).

    ``max_formulas`` guards against a blow-up (ValueError).  Every formula's propositions
    must be among ``propositions``."""
    props = _check_props(propositions)
    assigns = assignments_for(props, assignments)
    index: dict[Formula, int] = {}
    order: list[Formula] = []
    for f in formulas:
        g = parse(f, props)
        if g not in index:
            index[g] = len(order)
            order.append(g)
    n_tasks = len(order)
    next_rows: list[list[int]] = []
    reward_rows: list[list[int]] = []
    i = 0
    while True:
        while i < len(order):
            f = order[i]
            nrow, rrow = [], []
            for sigma in assigns:
                g, r = step_reward(f, sigma)
                j = index.get(g)
                if j is None:
                    if len(order) >= max_formulas:
                        raise ValueError(f"closure exceeds max_formulas={max_formulas}")
                    j = index[g] = len(order)
                    order.append(g)
                nrow.append(j)
                rrow.append(r)
            next_rows.append(nrow)
            reward_rows.append(rrow)
            i += 1
        missing = [c for c in (TRUE, FALSE) if c not in index]
        if not missing:
            break
        for c in missing:
            index[c] = len(order)
            order.append(c)
    A = len(assigns)
    next_table = np.array(next_rows, dtype=np.int32).reshape(len(order), A)
    reward_table = np.array(reward_rows, dtype=np.int8).reshape(len(order), A)
    return Closure(props, assignments, order, n_tasks, next_table, reward_table)
