"""LTLDoG's verdict of a finite trace: its DTL evaluator, with nested temporal operators
anchored at the trace's first step, as a second judge beside the exact LTLf verdict.

Why it exists: LTLDoG's published figures (the baselines' rows of the paper's Table I) are
judged by LTLDoG's own evaluator (clear-nus/ltldog, ``maze2d/dtl/tl/evaluator.py``, called by
``maze2d/scripts/test_maze2d.py``), not by LTLf.  :func:`anchored_verdict` is that judge on a
label trace, so a row judged by it is comparable with those figures; the exact verdict
(:func:`doppler_cli.ltl.verdict` after progressing the formula along the trace) stays the
project's default and the correct one.

What the evaluator computes.  Every sub-formula denotes a *signal*, one value per step of the
trace; the formula's value is its signal at step 0 and the verdict is "value > 0".  On labels
(the limit of its smooth min / max, with a proposition's value positive exactly when it holds)
the signals are booleans:

* a proposition: its label at each step; ``~``, ``&``, ``|``: pointwise;
* ``G a``: one value for every step, ``a`` at *all* steps of the trace from step 0;
  ``F a`` (``~G~a``): one value, ``a`` at *some* step from step 0;
* ``a U b`` (the evaluator's ``(a W b) & F b``): one value, "``b`` at some step m and ``a`` at
  every step before the first such m", all counted from step 0;
* ``X a``: ``a``'s signal shifted one step, true at the last step (the evaluator pads with a
  positive value: a weak next at the end, where the project's ``X`` is strong).

So a temporal operator's value does not depend on the step it is read at: nested inside
another operator it is still evaluated from step 0, not from the step where the parent reads
it.  At the top level (no temporal operator inside another) this is exactly LTLf, and the two
verdicts agree; with nesting they differ, in either direction.  Worked example,
``~a U (b & (~c U d))``:

* trace ``[{d}, {b}]``: LTLf needs ``~c U d`` *from the step of* ``b`` (step 1), where no
  ``d`` follows: **violated**.  Anchored, ``~c U d`` holds from step 0 (``d`` at once), so the
  inner value is true at every step and ``b`` at step 1 (with ``~a`` at step 0) satisfies the
  outer until: **satisfied**;
* trace ``[{c}, {b, d}]``: LTLf, ``b`` and ``d`` at step 1 discharge both untils:
  **satisfied**.  Anchored, ``~c U d`` read from step 0 fails (``c`` before any ``d``):
  **violated**.

What is not reproduced: the evaluator's smooth min / max (log-sum-exp with rho = 1e3 over
region margins) can move a value within about log(steps) / rho of zero to the other side, and
its ``true`` / ``false`` constants have value 0; here constants are booleans (the project's
constructors simplify them away except in ``true``, ``false``, ``X true``, ``F true``).  The
evaluator cannot judge an empty trace (it reads step 0); here the empty trace gets the exact
verdict's value on it (:func:`.progression.end_value`), so the two judges agree there.

Pure Python, like the rest of the LTL core.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence

from .progression import end_value
from .syntax import (
    ALWAYS,
    AND,
    EVENTUALLY,
    FALSE_OP,
    NEXT,
    NOT,
    OR,
    PROP,
    TRUE_OP,
    UNTIL,
    Formula,
)

__all__ = ["anchored_verdict"]

# A signal: one bool (the same value at every step: a temporal operator's, or a constant)
# or a list of one bool per step.
Signal = bool | list[bool]


def anchored_verdict(formula: Formula, labels: Sequence[Iterable[str]]) -> bool:
    """Whether LTLDoG's evaluator judges ``labels`` (one collection of true propositions per
    step, step 0 first) to satisfy ``formula`` (module docstring)."""
    trace = []
    for sigma in labels:
        if isinstance(sigma, str):  # a bare string would be read as a set of characters
            raise TypeError("each step of labels must be a collection of proposition names, "
                            "not a str")
        trace.append(frozenset(sigma))
    if not trace:
        return end_value(formula)
    s = _signal(formula, trace)
    return s if isinstance(s, bool) else s[0]


def _signal(f: Formula, trace: list[frozenset[str]]) -> Signal:
    op = f.op
    if op is PROP:
        return [f.name in sigma for sigma in trace]
    if op is TRUE_OP:
        return True
    if op is FALSE_OP:
        return False
    if op is NOT:
        a = _signal(f.args[0], trace)
        return (not a) if isinstance(a, bool) else [not v for v in a]
    if op is AND or op is OR:
        return _boolean(op is AND, [_signal(g, trace) for g in f.args])
    if op is EVENTUALLY:
        a = _signal(f.args[0], trace)
        return a if isinstance(a, bool) else any(a)
    if op is ALWAYS:
        a = _signal(f.args[0], trace)
        return a if isinstance(a, bool) else all(a)
    if op is UNTIL:
        return _until(_signal(f.args[0], trace), _signal(f.args[1], trace), len(trace))
    if op is NEXT:
        a = _signal(f.args[0], trace)
        n = len(trace)
        shifted = [a] * (n - 1) if isinstance(a, bool) else a[1:]
        return [*shifted, True]
    raise ValueError(f"unknown operator {op!r}")  # pragma: no cover - every op is above


def _boolean(conj: bool, signals: list[Signal]) -> Signal:
    """Pointwise ``&`` (``conj``) or ``|`` of the operands' signals."""
    consts = [s for s in signals if isinstance(s, bool)]
    lists = [s for s in signals if not isinstance(s, bool)]
    if conj and not all(consts):
        return False
    if not conj and any(consts):
        return True
    if not lists:
        return conj  # every operand a constant, none deciding: all true (&) / all false (|)
    if len(lists) == 1:
        return list(lists[0])
    fold = all if conj else any
    return [fold(step) for step in zip(*lists, strict=True)]


def _until(a: Signal, b: Signal, n: int) -> bool:
    """``a U b`` read from step 0: ``b`` at some step, ``a`` at every step before the first."""
    a_steps = [a] * n if isinstance(a, bool) else a
    b_steps = [b] * n if isinstance(b, bool) else b
    for k in range(n):
        if b_steps[k]:
            return True
        if not a_steps[k]:
            return False
    return False
