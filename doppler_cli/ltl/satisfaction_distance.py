"""How many labelled steps a formula is from being satisfied: a progress measure on cl(φ).

``distance(φ, alphabet)`` is the least number of steps, each labelled by one assignment of
``alphabet`` (the truth assignments the labeller can produce, e.g.
:func:`.closure.assignments_for`), after which φ progressed on them holds on a trace that
ends there (:func:`.progression.end_value`; ``true`` is at distance 0). It is ``None`` when
no such finite trace exists over the alphabet: φ is then as good as false.

Why it exists: "φ changed" is not "φ got closer". On the nested Until
``~door U (corridor & (~table U seat))`` entering the corridor gives
``φ | (~table U seat)`` (distance 1: reach the seat), and touching the table from there
takes it back to φ (distance 2): a change that undoes progress. The distance ranks the first
change as progress and the second as a regression, which comparing formulas cannot do.

The search is a breadth-first search backwards from the accepting formulas over the
progression graph reachable from φ; each graph is searched once per alphabet and the
distances of every formula in it are kept (formulas are hash-consed, so they are keys).
"""

from __future__ import annotations

from collections import deque
from collections.abc import Iterable, Sequence

from .progression import end_value, progress
from .syntax import Formula

__all__ = ["MAX_STATES", "distance"]

MAX_STATES = 20_000  # progression graphs of the committed tasks have tens of formulas

_known: dict[tuple[frozenset[str], ...], dict[Formula, int | None]] = {}
# Searches that overflowed, with the MAX_STATES they overflowed at: the planner falls back on
# every candidate of every decision, and must not redo a MAX_STATES-formula search each time.
_too_large: dict[tuple[frozenset[str], ...], dict[Formula, int]] = {}


def distance(formula: Formula, alphabet: Sequence[Iterable[str]]) -> int | None:
    """Least number of steps over ``alphabet`` after which ``formula`` is satisfied on a
    trace that ends there (0 if it already is), or ``None`` if no finite trace satisfies it.

    Raises ``ValueError`` if the progression graph from ``formula`` has more than
    :data:`MAX_STATES` formulas.
    """
    key = tuple(frozenset(a) for a in alphabet)
    if not key:
        raise ValueError("the alphabet must hold at least one assignment")
    known = _known.setdefault(key, {})
    if formula not in known:
        failed = _too_large.setdefault(key, {})
        if failed.get(formula, -1) >= MAX_STATES:
            raise ValueError(f"progression graph of {formula} exceeds {MAX_STATES} formulas")
        try:
            known.update(_search(formula, key))
        except ValueError:
            failed[formula] = MAX_STATES
            raise
    return known[formula]


def _search(start: Formula, alphabet: tuple[frozenset[str], ...]) -> dict[Formula, int | None]:
    # forward: the reachable graph, with each formula's predecessors
    preds: dict[Formula, set[Formula]] = {start: set()}
    todo = deque([start])
    while todo:
        f = todo.popleft()
        for sigma in alphabet:
            g = progress(f, sigma)
            if g not in preds:
                if len(preds) >= MAX_STATES:
                    raise ValueError(f"progression graph of {start} exceeds {MAX_STATES} "
                                     "formulas")
                preds[g] = set()
                todo.append(g)
            preds[g].add(f)
    # backward from the formulas a trace may end on
    dist: dict[Formula, int | None] = {f: None for f in preds}
    todo = deque(f for f in preds if end_value(f))
    for f in todo:
        dist[f] = 0
    while todo:
        g = todo.popleft()
        d = dist[g]
        assert d is not None
        for f in preds[g]:
            if dist[f] is None:
                dist[f] = d + 1
                todo.append(f)
    return dist
