"""LTL progression (Bacchus & Kabanza), verdicts of finite runs and the paper's rewards.

One-step progression of a formula on a truth assignment sigma (the set of true
propositions), exactly the rules of the paper's Preliminaries plus the derived operators::

    prog(p)       = true if p in sigma else false
    prog(~a)      = ~prog(a)
    prog(a & b)   = prog(a) & prog(b)          (n-ary; likewise for |)
    prog(X a)     = a, or a & F true where a would hold on the empty remainder
    prog(a U b)   = prog(b) | (prog(a) & (a U b))
    prog(F a)     = prog(a) | F a              (F a = true U a)
    prog(G a)     = prog(a) & G a              (G a = ~F~a)

The results are built with the simplifying constructors of :mod:`.syntax` and their boolean
skeleton is put in conjunctive normal form (:mod:`.normalform`), so equal results are the same
object and the set of formulas reachable from a task by progression is finite.
:func:`progress` memoizes on (formula, assignment) because it is on the hot path of training
and planning; :func:`progress_naive` is the same recursion without the memo (the benchmark's
baseline).

Verdict at the end of a finite run (:func:`verdict` with ``final=True``) is LTLf's, with
strong next: a formula still open when the trace ends is judged by :func:`end_value` on the
empty remainder -- pending ``U``/``F``/``X`` obligations fail, ``G`` obligations hold,
propositions are false, and the boolean operators are classical (so ``~(a U b)`` holds).
That is exactly the formula's LTLf truth at the last letter (``X a`` false, ``F a``/``G a``/
``a U b`` judged on that letter alone) because of the ``F true`` that ``prog(X a)`` adds when
``a`` alone would hold on the empty remainder (``X ~p``, ``X G p``; ``X p`` and ``X F p``
need none): ``F true`` holds wherever a step exists, so on the step after the ``X`` it
progresses to ``true`` and changes nothing, but if the trace ends first it is judged on the
empty remainder and fails.  So ``X p``, ``X ~p`` and ``X G p`` all fail at the last step,
while ``~X p`` (LTLf's weak next of ``~p``: "if a step follows, ~p holds there") holds; weak
next needs no operator of its own, ``~X ~a`` says it.  Without the marker ``X ~p`` and
``~X p`` would both progress to ``~p`` and could not be told apart at the end.  On the empty trace
(no letter at all) the same rules apply; LTLf itself leaves it undefined.  Nested ``U`` is
judged in order, unlike LTLDoG's evaluator: for ``~p0 U (p1 & (~p2 U p3))`` the trace
``[{p3}, {p1}]`` is violated and ``[{p1}, {p3}]`` satisfied.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Sequence
from typing import Literal

from .normalform import cnf, cnf_uncached
from .syntax import (
    ALWAYS,
    AND,
    EVENTUALLY,
    FALSE,
    NEXT,
    NOT,
    OR,
    PROP,
    TRUE,
    TRUE_OP,
    UNTIL,
    And,
    Eventually,
    Formula,
    Not,
    Or,
)

__all__ = [
    "Verdict",
    "clear_progress_cache",
    "end_value",
    "option_reward",
    "progress",
    "progress_naive",
    "progress_trace",
    "step_reward",
    "verdict",
]

Verdict = Literal["satisfied", "violated", "open"]

# ``F true``: holds on any step, fails on the empty remainder after the last one.
_STEP_EXISTS = Eventually(TRUE)

_set_memo = object.__setattr__  # Formula.__setattr__ only admits _memo; skip its check


def _as_assignment(true_props: Iterable[str]) -> frozenset[str]:
    if type(true_props) is frozenset:
        return true_props
    if isinstance(true_props, str):
        # A bare string would be read as a set of characters: almost surely a mistake.
        raise TypeError("true_props must be a collection of proposition names, not a str")
    return frozenset(true_props)


def _prog(f: Formula, sigma: frozenset[str]) -> Formula:
    memo = f._memo
    if memo is None:
        memo = {}
        _set_memo(f, "_memo", memo)
    else:
        r = memo.get(sigma)
        if r is not None:
            return r
    r = _rule(f, sigma, _prog, cnf)
    memo[sigma] = r
    return r


def _rule(
    f: Formula,
    sigma: frozenset[str],
    rec: Callable[[Formula, frozenset[str]], Formula],
    normal: Callable[[Formula], Formula],
) -> Formula:
    """One progression rule at the root of ``f``; ``rec`` progresses the children."""
    op = f.op
    if op is PROP:
        return TRUE if f.name in sigma else FALSE
    if op is UNTIL:
        a, b = f.args
        return normal(Or(rec(b, sigma), And(rec(a, sigma), f)))
    if op is AND:
        parts = []
        for a in f.args:
            pa = rec(a, sigma)
            if pa is FALSE:  # short-circuit: one false conjunct decides
                return FALSE
            parts.append(pa)
        return normal(And(*parts))
    if op is OR:
        parts = []
        for a in f.args:
            pa = rec(a, sigma)
            if pa is TRUE:
                return TRUE
            parts.append(pa)
        return normal(Or(*parts))
    if op is NOT:
        return normal(Not(rec(f.args[0], sigma)))
    if op is EVENTUALLY:
        return normal(Or(rec(f.args[0], sigma), f))
    if op is ALWAYS:
        return normal(And(rec(f.args[0], sigma), f))
    if op is NEXT:
        # Strong next: what is left must not hold on the empty remainder (module docstring).
        a = f.args[0]
        return normal(And(a, _STEP_EXISTS) if end_value(a) else a)
    return f  # true / false


def progress(formula: Formula, true_props: Iterable[str]) -> Formula:
    """One-step progression of ``formula`` on the assignment whose true propositions are
    ``true_props`` (memoized on (formula, frozenset(true_props)))."""
    return _prog(formula, _as_assignment(true_props))


def progress_naive(formula: Formula, true_props: Iterable[str]) -> Formula:
    """:func:`progress` without any memo or cache (same results); the benchmark's baseline."""
    sigma = _as_assignment(true_props)

    def rec(f: Formula, sigma: frozenset[str]) -> Formula:
        return _rule(f, sigma, rec, cnf_uncached)

    return rec(formula, sigma)


def clear_progress_cache() -> None:
    """Drop every memoized progression and normal form (formulas themselves stay interned);
    for benchmarks that time a cold start."""
    from . import normalform
    from .syntax import _INTERN  # local: the intern table is private to syntax

    for f in _INTERN.values():
        if f._memo is not None:
            _set_memo(f, "_memo", None)
    normalform._CACHE.clear()


def progress_trace(formula: Formula, trace: Iterable[Iterable[str]]) -> list[Formula]:
    """Progress along ``trace`` (one collection of true propositions per step).

    Returns ``[phi_0, phi_1, ..., phi_T]`` with ``phi_0 = formula`` and
    ``phi_{t+1} = progress(phi_t, trace[t])`` (``true``/``false`` are fixed points)."""
    out = [formula]
    f = formula
    for sigma in trace:
        f = _prog(f, _as_assignment(sigma))
        out.append(f)
    return out


def end_value(formula: Formula) -> bool:
    """Truth of ``formula`` on the empty remainder of a finished trace: propositions and
    pending ``U``/``F``/``X`` are false, ``G`` is true, boolean operators are classical.
    For a formula progressed over the whole trace this is the LTLf verdict of the original
    formula (module docstring)."""
    op = formula.op
    if op is TRUE_OP or op is ALWAYS:
        return True
    if op is NOT:
        return not end_value(formula.args[0])
    if op is AND:
        return all(end_value(a) for a in formula.args)
    if op is OR:
        return any(end_value(a) for a in formula.args)
    return False  # false, prop, next, until, eventually


def verdict(formula: Formula, final: bool = False) -> Verdict:
    """``"satisfied"`` for ``true``, ``"violated"`` for ``false``, else ``"open"``; with
    ``final=True`` an open formula is judged by :func:`end_value` (the run has ended)."""
    if formula is TRUE:
        return "satisfied"
    if formula is FALSE:
        return "violated"
    if final:
        return "satisfied" if end_value(formula) else "violated"
    return "open"


def step_reward(formula: Formula, true_props: Iterable[str]) -> tuple[Formula, int]:
    """One step of the product MDP: ``(prog(formula), r)`` with the paper's reward
    r = +1 if prog = true and formula != true, -1 if prog = false and formula != false,
    else 0."""
    nxt = _prog(formula, _as_assignment(true_props))
    if nxt is TRUE and formula is not TRUE:
        return nxt, 1
    if nxt is FALSE and formula is not FALSE:
        return nxt, -1
    return nxt, 0


def option_reward(
    formula: Formula, trace: Sequence[Iterable[str]], gamma: float
) -> tuple[float, bool, Formula]:
    """The option reward ``sum_t gamma**t r_t`` along ``trace``.

    Returns ``(reward, done, phi_k)``: accumulation stops at the step that reaches ``true``
    or ``false`` (the episode ends there; ``done`` is then True and ``phi_k`` is that
    constant), otherwise ``phi_k`` is the formula after the whole trace."""
    f = formula
    total = 0.0
    if f.is_const:
        return total, True, f
    discount = 1.0
    for sigma in trace:
        f, r = step_reward(f, sigma)
        total += discount * r
        if f.is_const:
            return total, True, f
        discount *= gamma
    return total, False, f
