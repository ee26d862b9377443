"""Which of the M candidate options an option method executes (``plan --option-select``).

``critic`` is Algorithm 1's rule: ``o* = argmax_o Q(s, φ, o)``. ``progress`` first ranks the
candidates by what their own imagined states do to φ, then by Q within the best class:

    satisfied  >  progressed  >  unchanged  >  regressed  >  violated

where φ is progressed on the labels of the rows the planner will execute before it decides
again (rows 1..replan_every), and progressed / unchanged / regressed compare the
:func:`~doppler_cli.ltl.distance` of φ before and after: the least number of labelled steps
after which it is satisfied (a formula no finite trace satisfies counts as violated). The
labels of an option's states are exact (the env's labelling function), while the critic has
to infer them from the flattened trajectory; on PushT it often ranks a candidate that enters
no region above one whose path reaches the formula's next region, so the robot wanders
until the step limit (docs/experiments/pusht.md, "Why argmax Q fell short"). Under ``true``
(PushT's push phase) or when every candidate has the same outcome the rule is the critic's.

Why a distance and not "φ changed": on a nested Until such as
``~door U (corridor & (~table U seat))`` entering the corridor gives
``φ | (~table U seat)`` (one step from the seat), and touching the table from there takes it
back to φ (two steps); ranking every change as progress lets an office rollout loop
corridor → table → corridor until it runs out of options. A formula whose progression
graph is too large to search (:data:`~doppler_cli.ltl.satisfaction_distance.MAX_STATES`)
falls back to "any change is progress" rather than stopping the run.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np

from doppler_cli.ltl import TRUE, Formula, distance, progress

__all__ = ["OUTCOMES", "SELECTIONS", "candidate_outcomes", "outcome", "rank_by_outcome",
           "select_by_progress"]

SELECTIONS = ("critic", "progress")
OUTCOMES = ("violated", "regressed", "unchanged", "progressed", "satisfied")  # worst to best


def outcome(phi: Formula, trace: Sequence[frozenset[str]],
            alphabet: Sequence[frozenset[str]]) -> int:
    """Index into :data:`OUTCOMES` of ``phi`` progressed along ``trace`` (true propositions
    per step; φ has already been progressed on the start state's label); ``alphabet`` is the
    assignments the labeller can produce, over which distances are measured."""
    now = phi
    for sigma in trace:
        if now.is_const:
            break
        now = progress(now, sigma)
    if now.is_const:
        return 4 if now == TRUE else 0
    try:
        after, before = distance(now, alphabet), distance(phi, alphabet)
    except ValueError:  # a progression graph too large to search: any change counts
        return 2 if now == phi else 3
    if after is None:
        return 0  # nothing the labeller can produce satisfies it any more
    assert before is not None  # ``now`` is reachable from ``phi``
    return 3 if after < before else 2 if after == before else 1


def candidate_outcomes(formulas: Sequence[Formula], candidates: np.ndarray, *, act_dim: int,
                       steps: int, label: Callable[[np.ndarray], np.ndarray],
                       sigma: Callable[[np.ndarray], frozenset[str]],
                       alphabet: Sequence[frozenset[str]]) -> np.ndarray:
    """Outcome index (n, M) into :data:`OUTCOMES` of each candidate's imagined rows 1..steps.

    ``candidates`` (n, M, H, D) ``[action, obs]`` rows in data units with row 0 at the state;
    ``label`` maps obs rows (N, obs_dim) to truth rows (N, P) and ``sigma`` one truth row to
    its true propositions; ``alphabet`` is as in :func:`outcome`.
    """
    n, m, h, _ = candidates.shape
    rows = min(int(steps), h - 1)
    obs = candidates[:, :, 1:rows + 1, act_dim:]
    truth = np.asarray(label(obs.reshape(n * m * rows, -1))).reshape(n, m, rows, -1)
    return np.array([[outcome(formulas[i], [sigma(t) for t in truth[i, j]], alphabet)
                       for j in range(m)]
                     for i in range(n)], dtype=np.int64).reshape(n, m)


def rank_by_outcome(formulas: Sequence[Formula], outcomes: np.ndarray,
                    values: np.ndarray) -> np.ndarray:
    """Index (n,) of each episode's chosen candidate: best outcome class, then highest value
    (under a decided φ, such as PushT's ``true``, the value alone)."""
    chosen = np.empty(len(formulas), dtype=np.int64)
    for i, phi in enumerate(formulas):
        if phi.is_const:
            chosen[i] = int(np.argmax(values[i]))
            continue
        best = outcomes[i] == outcomes[i].max()
        chosen[i] = int(np.flatnonzero(best)[np.argmax(values[i][best])])
    return chosen


def select_by_progress(formulas: Sequence[Formula], candidates: np.ndarray, values: np.ndarray,
                       *, act_dim: int, steps: int,
                       label: Callable[[np.ndarray], np.ndarray],
                       sigma: Callable[[np.ndarray], frozenset[str]],
                       alphabet: Sequence[frozenset[str]]) -> np.ndarray:
    """Index (n,) of each episode's chosen candidate (:func:`rank_by_outcome` of
    :func:`candidate_outcomes`); ``values`` (n, M) are the critic's scores."""
    outcomes = candidate_outcomes(formulas, candidates, act_dim=act_dim, steps=steps,
                                  label=label, sigma=sigma, alphabet=alphabet)
    return rank_by_outcome(formulas, outcomes, values)
