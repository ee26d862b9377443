"""What each region means for a formula right now: the colours of figures and videos.

``region_roles(task, current, propositions)`` gives every proposition one of the schematic's
roles (``envs.schematic.ROLE_COLORS``):

* ``avoid``   -- entering it now would make the formula false (``prog(φ, {p}) = false``);
* ``next``    -- entering it now makes progress (``prog(φ, {p})`` is ``true`` or a new formula
  that is not ``false``) and ``p`` occurs positively: the goal currently pursued;
* ``goal``    -- a positive occurrence still to come (a later goal of the sequence);
* ``done``    -- a positive occurrence in the task that the formula no longer mentions (it was
  achieved), or every goal once the task is satisfied;
* ``neutral`` -- anything else (irrelevant now, or an obligation that only starts later).
"""

from __future__ import annotations

from collections.abc import Sequence

from doppler_cli.ltl import FALSE, TRUE, Formula, progress

__all__ = ["positive_propositions", "region_roles"]

_POSITIVE_FLIP = {"not"}


def positive_propositions(f: Formula) -> set[str]:
    """Propositions with an occurrence under an even number of negations, in the right-hand
    (goal) side of Until / inside F, or plain: the ones the formula asks to reach. The left
    side of an Until (``~p U q``: ``~p`` is a constraint, not a goal) does not count."""
    out: set[str] = set()

    def walk(g: Formula, positive: bool, constraint: bool) -> None:
        if g.op == "prop":
            if positive and not constraint and g.name is not None:
                out.add(g.name)
            return
        if g.op == "not":
            walk(g.args[0], not positive, constraint)
            return
        if g.op == "until":
            walk(g.args[0], positive, True)
            walk(g.args[1], positive, constraint)
            return
        if g.op == "implies":
            walk(g.args[0], not positive, constraint)
            walk(g.args[1], positive, constraint)
            return
        if g.op == "always":
            walk(g.args[0], positive, True)
            return
        for a in g.args:
            walk(a, positive, constraint)

    walk(f, True, False)
    return out


def region_roles(task: Formula, current: Formula, propositions: Sequence[str]
                 ) -> dict[str, str]:
    """``{proposition: role}`` for ``current`` (the task progressed so far); module docstring."""
    goals_task = positive_propositions(task)
    if current is TRUE:
        return {p: ("done" if p in goals_task else "neutral") for p in propositions}
    if current is FALSE:
        return {p: "neutral" for p in propositions}
    goals_now = positive_propositions(current)
    roles: dict[str, str] = {}
    for p in propositions:
        nxt = progress(current, frozenset((p,)))
        if nxt is FALSE:
            roles[p] = "avoid"
        elif p in goals_now and nxt is not current:
            roles[p] = "next"
        elif p in goals_now:
            roles[p] = "goal"
        elif p in goals_task:
            roles[p] = "done"
        else:
            roles[p] = "neutral"
    return roles
