"""Conjunctive normal form of a formula's boolean skeleton (progression keeps results in it).

Why: progression rewrites temporal sub-formulas into boolean combinations of temporal
sub-formulas, e.g. ``prog(F a U F b) = prog(F b) | (prog(F a) & (F a U F b))``.  Left as it
is, the boolean nesting can grow by a level each step (``F b | (F a & (F b | (F a & ...))))``)
and the progression closure is infinite.  In CNF over a fixed, finite set of literals (the
temporal sub-formulas of the task, their arguments under ``X``, and their negations) there are
only finitely many formulas, so the closure is finite.  CNF rather than DNF because tasks are
conjunctions: ``(x1 | U1) & (x2 | U2)`` stays as it is.

:func:`cnf` treats every sub-formula that is not ``&``, ``|``, ``~`` or a constant as a
literal (temporal operators are *not* looked inside), pushes negations down to the literals,
distributes ``|`` over ``&``, and reduces the clause set: tautological clauses dropped, unit
propagation to a fixed point, subsumed clauses dropped.  The result is built with the
simplifying constructors and is a fixed point of them, so ``parse(str(cnf(f))) is cnf(f)``.
Equivalent skeletons can still give different CNFs (it is not a minimal form).
"""

from __future__ import annotations

from .syntax import AND, FALSE, NOT, OR, TRUE, And, Formula, Not, Or

__all__ = ["cnf"]

Clause = frozenset[Formula]
_TRUE_CNF: frozenset[Clause] = frozenset()
_FALSE_CNF: frozenset[Clause] = frozenset({frozenset()})

_CACHE: dict[Formula, Formula] = {}


def cnf(f: Formula) -> Formula:
    """The reduced CNF of ``f``'s boolean skeleton (cached; ``f`` itself if already CNF)."""
    hit = _CACHE.get(f)
    if hit is not None:
        return hit
    out = cnf_uncached(f)
    _CACHE[f] = out
    _CACHE[out] = out
    return out


def cnf_uncached(f: Formula) -> Formula:
    """:func:`cnf` without the cache (the benchmark's naive baseline uses it)."""
    op = f.op
    if op is not AND and op is not OR and not (op is NOT and _is_boolean(f.args[0])):
        return f  # a literal or a constant: already in normal form
    clauses = _reduce(_clauses(f, True))
    return And(*[Or(*c) for c in clauses])


def _is_boolean(f: Formula) -> bool:
    return f.op is AND or f.op is OR or f.op is NOT


def _clauses(f: Formula, positive: bool) -> frozenset[Clause]:
    """Clause set of ``f`` (or of ``~f`` when not ``positive``), before reduction."""
    op = f.op
    if op is NOT:
        return _clauses(f.args[0], not positive)
    if f is TRUE:
        return _TRUE_CNF if positive else _FALSE_CNF
    if f is FALSE:
        return _FALSE_CNF if positive else _TRUE_CNF
    if (op is AND and positive) or (op is OR and not positive):
        # a conjunction: the union of the operands' clauses
        out: set[Clause] = set()
        for a in f.args:
            out |= _clauses(a, positive)
        return frozenset(out)
    if op is OR or op is AND:
        # a disjunction: distribute, pruning tautologies early to limit the blow-up
        acc: set[Clause] = {frozenset()}
        for a in f.args:
            part = _clauses(a, positive)
            acc = {c | d for c in acc for d in part if not _tautology(c | d)}
            if not acc:
                return _TRUE_CNF
        return frozenset(acc)
    return frozenset({frozenset({f if positive else Not(f)})})


def _tautology(clause: Clause) -> bool:
    return any(lit.op is NOT and lit.args[0] in clause for lit in clause)


def _reduce(clauses: frozenset[Clause]) -> list[Clause]:
    """Drop tautologies, propagate units to a fixed point, drop subsumed clauses."""
    work = {c for c in clauses if not _tautology(c)}
    while True:
        if frozenset() in work:
            return [frozenset()]
        units = {next(iter(c)) for c in work if len(c) == 1}
        negated_units = {Not(u) for u in units}
        if units & negated_units:
            return [frozenset()]
        new: set[Clause] = set()
        for c in work:
            if len(c) > 1:
                if c & units:
                    continue  # satisfied by a unit
                if c & negated_units:
                    c = c - negated_units  # unit resolution
            new.add(c)
        if new == work:
            break
        work = new
    kept: list[Clause] = []
    for c in sorted(work, key=len):
        if not any(k <= c for k in kept):
            kept.append(c)
    return kept
