"""Option transitions from dataset labels: rewards, dones and φ_k through the closure table.

A transition of Algorithm 1 is ``(s_0, φ, o, r, s_k, φ_k, done)`` for a k-step window of the
dataset and a formula φ of the training closure. Everything here is numpy, vectorized over
windows *and* formulas at once (broadcast index arrays): the only Python loop runs over the k
steps of a window, never over windows or formulas.

Label convention (training AND planning use it; the planner must follow it)
---------------------------------------------------------------------------
An option started at state ``s_0`` (dataset row ``i``) is charged with the labels of the
states it *reaches*: ``σ_t = L(s_{t+1})`` for t = 0..k-1, i.e. rows ``i+1 .. i+k``. The
label of the start state is not counted again. The invariant behind it:

    a pair (s, φ) always means "φ has already been progressed by L(s)".

* In training, φ_k (paired with s_k) has consumed L(s_k), so the next option from s_k
  correctly starts with the label of s_{k+1}; chained options label every state once.
* In planning, the planner progresses φ on ``L(s_0)`` once when the episode starts, then
  after executing steps it progresses on the labels of the executed states (steps 1..j for
  j executed steps, j = k or ``--replan-every``), which is exactly what the critic was
  trained on.

Why not the paper's literal ``σ_t = L(s_t, a_t)``, t = 0..k-1 (rows i .. i+k-1)? Both label
every state once along a chain, but with rows i+1..i+k the reward is a function of the option
itself (o = (a_t, s_{t+1}) holds exactly s_1..s_k), so an option that ends inside an avoided
region is charged −1 by its own reward instead of through the bootstrap of the next one, and
the planner's "progress on what was executed" needs no off-by-one shift.

Rewards are the paper's: +1 when a step progresses φ ≠ true to true, −1 when φ ≠ false goes
to false, else 0; the option reward is ``Σ_t γ^t r_t``; ``true``/``false`` are absorbing with
reward 0 (the episode ends there), so ``done`` = φ_k is ``true`` or ``false``.

Envs whose task is the formula AND a manipulation goal (PushT: finish the push)
------------------------------------------------------------------------------
Such an env has a task reward R(s) in [0, 1] (PushT: ``clip(coverage / 0.95, 0, 1)``, the
:func:`env_task_reward` lookup) and a weight w > 0 (a recorded critic setting, default per
env). Then, for a window from row i to row i+k:

* ``r = r_LTL(φ, labels) + w · (R(s_{i+k}) − R(s_i))`` (the LTL part exactly as above; the
  push's progress is not discounted inside the window, and summed along a chain it telescopes
  to w times the push made);
* with phase ``satisfied`` (``--task-reward-phase``) the push's part counts only under
  φ = ``true``: the regions are visited first and the manipulation completed after (the
  paper's Fig. 3 order), so pushing never competes with reaching a region the goal pose
  covers (PushT's p0 sits at the goal T's centre); the value of the push still reaches every
  formula through the bootstrap on Q(s_k, true, ·) once it is satisfied;
* ``true`` is no longer absorbing: the task still wants the push finished, so an episode whose
  formula became true runs on with φ = ``true`` (LTL reward 0 from then on) and the critic is
  trained on φ = ``true`` too (it is added to the training formulas);
* ``done`` = φ_k is ``false``, or φ_k is ``true`` and the push is finished
  (R(s_{i+k}) = 1, DP's success), so a satisfied formula bootstraps on Q(s_k, true, ·).

With w = 0 (Maze2d, quadruped, or ``--task-reward-weight 0``) nothing of this applies and
every array is bit-identical to the LTL-only transitions.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from doppler_cli.ltl import Closure

__all__ = [
    "TaskProgress",
    "TransitionTable",
    "Transitions",
    "TASK_PHASES",
    "known_terms",
    "monte_carlo_outcomes",
    "option_steps",
    "progress_windows",
    "task_progress",
    "unique_sequences",
    "window_assignments",
]

# Under which formulas the task's progress is rewarded (module docstring).
TASK_PHASES = ("always", "satisfied")

@dataclass(frozen=True)
class TaskProgress:
    """The push's part of every window: ``progress`` (N,) float64 = R(s_{i+k}) − R(s_i),
    ``success`` (N,) bool = R(s_{i+k}) >= 1 (the task is finished at the window's end)."""

    progress: np.ndarray
    success: np.ndarray


def task_progress(reward_rows: np.ndarray, starts: np.ndarray, k: int) -> TaskProgress:
    """Per-window progress from per-row task rewards ``reward_rows`` (T,) (e.g.
    ``task_reward(data.obs)``) for windows starting at ``starts`` (N,) of k steps."""
    r = np.asarray(reward_rows, dtype=np.float64)
    s = np.asarray(starts, dtype=np.int64)
    if s.size and (s.min() < 0 or s.max() + k >= len(r)):
        raise ValueError("a window runs past the end of the task rewards")
    end = r[s + k]
    return TaskProgress(progress=end - r[s], success=end >= 1.0)


def option_steps(horizon: int) -> int:
    """k, the steps an option of ``horizon`` = k+1 trajectory rows executes."""
    if horizon < 2:
        raise ValueError(f"horizon must be >= 2 (k+1 rows), got {horizon}")
    return horizon - 1


def window_assignments(assign: np.ndarray, starts: np.ndarray, k: int) -> np.ndarray:
    """Assignment indices of the k labelled steps of each window: ``assign[start + 1 + t]``,
    t = 0..k-1, as (N, k) (the label convention of the module docstring).

    ``assign`` (T,) are per-row assignment indices (``Closure.assignment_indices(labels)``);
    ``starts`` (N,) window start rows whose ``start + k`` lies inside the same episode."""
    a = np.asarray(assign)
    s = np.asarray(starts, dtype=np.int64)
    if k < 1:
        raise ValueError("k must be >= 1")
    if s.size and (s.min() < 0 or s.max() + k >= len(a)):
        raise ValueError("a window runs past the end of the labels")
    # A strided view of all k-long runs, then one row gather: no (N, k) index array.
    runs = np.lib.stride_tricks.sliding_window_view(a, k)
    return runs[s + 1]


@dataclass(frozen=True)
class Transitions:
    """Vectorized option outcomes, all of one broadcast shape: ``reward`` float64
    (Σ γ^t r_t), ``done`` bool (φ_k terminal), ``next_formula`` int32 (φ_k's closure row)
    and ``steps`` int32 (steps until done, or k when the option ends open)."""

    reward: np.ndarray
    done: np.ndarray
    next_formula: np.ndarray
    steps: np.ndarray


def progress_windows(
    closure: Closure, formula_idx: np.ndarray | int, window_assign: np.ndarray, gamma: float
) -> Transitions:
    """Progress formulas along assignment sequences through the closure table.

    ``window_assign`` is (..., k); ``formula_idx`` broadcasts against its leading shape, so
    ``progress_windows(c, f[None, :], w[:, None, :], g)`` gives every (window, formula) pair
    (N, F) in one call. Equals step-by-step ``ltl.progress`` with the paper's reward and
    discounting, stopping at true/false (checked by the tests)."""
    a = np.asarray(window_assign, dtype=np.int64)
    if a.ndim == 0:
        raise ValueError("window_assign needs a step axis (..., k)")
    f = np.asarray(formula_idx, dtype=np.int64)
    shape = np.broadcast_shapes(f.shape, a.shape[:-1])
    f = np.broadcast_to(f, shape).copy()
    k = a.shape[-1]
    n_assign = len(closure.assignments)
    next_flat = closure.next.reshape(-1).astype(np.int64)
    reward_flat = closure.reward.reshape(-1).astype(np.float64)
    terminal = closure.terminal
    total = np.zeros(shape, dtype=np.float64)
    steps = np.full(shape, k, dtype=np.int32)
    open_ = ~terminal[f]
    steps[~open_] = 0  # a formula that is already true/false does nothing (absorbing)
    discount = 1.0
    for t in range(k):
        flat = f * n_assign + a[..., t]
        r = np.take(reward_flat, flat)
        total += discount * r  # absorbing rows have reward 0, so finished pairs add nothing
        f = np.take(next_flat, flat)
        ended = open_ & terminal[f]
        steps[ended] = t + 1
        open_ &= ~ended
        discount *= gamma
    return Transitions(reward=total, done=terminal[f], next_formula=f.astype(np.int32),
                       steps=steps)


def known_terms(closure: Closure, reward: np.ndarray, next_formula: np.ndarray,
                true_terminal: bool) -> tuple[np.ndarray, np.ndarray]:
    """The computed part of a ``known_reward`` critic (``models.critic``, "Known reward") for
    options with LTL reward ``reward`` ending at closure rows ``next_formula``: ``(r_Ψ, free)``
    float32, ``free`` 0 where φ_k ends the episode (``false``, or ``true`` where
    ``true_terminal``: an env without a task reward), else 1."""
    nxt = np.asarray(next_formula)
    end = (nxt == closure.false_index) | ((nxt == closure.true_index) & bool(true_terminal))
    return np.asarray(reward, dtype=np.float32), (~end).astype(np.float32)


def unique_sequences(window_assign: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Deduplicate the rows of (N, k) assignment sequences: returns ``(unique (U, k),
    inverse (N,) int32)``. Most windows of a dataset see the same few label patterns (none,
    or entering/leaving one region), so U is a few thousand where N is a million."""
    a = np.ascontiguousarray(window_assign, dtype=np.int8)
    n, k = a.shape
    if n == 0:
        return a.reshape(0, k), np.zeros(0, dtype=np.int32)
    # One opaque k-byte item per row: np.unique sorts these much faster than rows (axis=0).
    keys = a.view(np.dtype((np.void, k))).reshape(n)
    uniq, inverse = np.unique(keys, return_inverse=True)
    return uniq.view(np.int8).reshape(len(uniq), k), inverse.reshape(n).astype(np.int32)


@dataclass(frozen=True)
class TransitionTable:
    """Outcomes of every (window, formula) pair, stored per distinct label sequence.

    ``sequence`` (N,) maps a window to its row in the (U, F) tables ``reward`` (float32),
    ``done`` (bool), ``next_formula`` (int32). Memory is U x F x 9 bytes (the reference's
    per-window cache would be N x F).

    With a task reward (``task`` per window and ``task_weight`` w > 0, module docstring) the
    LTL tables keep ``true`` absorbing and :meth:`lookup` adds ``w · progress``, and makes
    ``true`` non-terminal until the task is finished; with w = 0 lookups are the LTL's."""

    sequence: np.ndarray
    reward: np.ndarray
    done: np.ndarray
    next_formula: np.ndarray
    k: int
    gamma: float
    task: TaskProgress | None = None
    task_weight: float = 0.0
    task_phase: str = "always"
    true_index: int = -1
    false_index: int = -1

    @classmethod
    def build(cls, closure: Closure, assign: np.ndarray, starts: np.ndarray, k: int,
              gamma: float, *, task_rewards: np.ndarray | None = None,
              task_weight: float = 0.0, task_phase: str = "always") -> TransitionTable:
        """Tabulate all windows starting at ``starts`` against all closure formulas;
        ``task_rewards`` (T,) per-row R(s) with ``task_weight`` w > 0 add the task's part,
        under every formula (``task_phase`` "always") or under ``true`` only ("satisfied")."""
        if task_phase not in TASK_PHASES:
            raise ValueError(f"task_phase must be one of {TASK_PHASES}, got {task_phase!r}")
        uniq, inverse = unique_sequences(window_assignments(assign, starts, k))
        formulas = np.arange(len(closure), dtype=np.int64)
        tr = progress_windows(closure, formulas[None, :], uniq[:, None, :], gamma)
        task = None
        weight = float(task_weight)
        if weight != 0.0:
            if task_rewards is None:
                raise ValueError("a task reward weight needs the per-row task rewards")
            task = task_progress(task_rewards, starts, k)
        return cls(sequence=inverse, reward=tr.reward.astype(np.float32), done=tr.done,
                   next_formula=tr.next_formula, k=k, gamma=float(gamma), task=task,
                   task_weight=weight if task is not None else 0.0, task_phase=task_phase,
                   true_index=closure.true_index, false_index=closure.false_index)

    @property
    def n_sequences(self) -> int:
        return int(self.reward.shape[0])

    @property
    def nbytes(self) -> int:
        extra = (self.task.progress.nbytes + self.task.success.nbytes
                 if self.task is not None else 0)
        return int(self.sequence.nbytes + self.reward.nbytes + self.done.nbytes
                   + self.next_formula.nbytes + extra)

    def ltl_lookup(self, windows: np.ndarray, formulas: np.ndarray
                   ) -> tuple[np.ndarray, np.ndarray]:
        """``(LTL reward, next_formula)`` of window numbers and closure rows: the option's own
        r_Ψ and φ_k, without the task reward (what a ``known_reward`` critic computes)."""
        u = self.sequence[np.asarray(windows, dtype=np.int64)]
        f = np.asarray(formulas, dtype=np.int64)
        return self.reward[u, f], self.next_formula[u, f]

    def lookup(self, windows: np.ndarray, formulas: np.ndarray
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(reward, done, next_formula)`` for window numbers and closure rows (same shape)."""
        w = np.asarray(windows, dtype=np.int64)
        u = self.sequence[w]
        f = np.asarray(formulas, dtype=np.int64)
        reward, done, nxt = self.reward[u, f], self.done[u, f], self.next_formula[u, f]
        if self.task is None:
            return reward, done, nxt
        push = self.task.progress[w]
        if self.task_phase == "satisfied":
            push = np.where(f == self.true_index, push, 0.0)
        reward = (reward.astype(np.float64) + self.task_weight * push).astype(np.float32)
        # true is not the end while the push is unfinished (module docstring).
        done = (nxt == self.false_index) | ((nxt == self.true_index) & self.task.success[w])
        return reward, done, nxt


def monte_carlo_outcomes(
    closure: Closure,
    assign: np.ndarray,
    episode_ends: np.ndarray,
    starts: np.ndarray,
    formula_idx: np.ndarray,
    gamma: float,
) -> Transitions:
    """Progress each (start row, formula) pair along the rest of its episode (labels of rows
    ``start+1 ..`` to the episode's last row, the same convention as options).

    Returns the discounted return of the dataset's own continuation, whether it decided the
    formula (``done``), the last formula and the steps taken. Vectorized over pairs; the loop
    runs over the longest remaining episode."""
    a = np.asarray(assign, dtype=np.int64)
    s = np.asarray(starts, dtype=np.int64)
    f = np.asarray(formula_idx, dtype=np.int64).copy()
    ends = np.asarray(episode_ends, dtype=np.int64)
    last = ends[np.searchsorted(ends, s, side="right")] - 1  # last row of each start's episode
    remaining = last - s
    n_assign = len(closure.assignments)
    next_flat = closure.next.reshape(-1).astype(np.int64)
    reward_flat = closure.reward.reshape(-1).astype(np.float64)
    terminal = closure.terminal
    total = np.zeros(len(s), dtype=np.float64)
    steps = np.zeros(len(s), dtype=np.int32)
    discount = np.ones(len(s), dtype=np.float64)
    active = ~terminal[f] & (remaining > 0)
    t = 0
    while active.any():
        idx = np.nonzero(active)[0]
        flat = f[idx] * n_assign + a[s[idx] + 1 + t]
        total[idx] += discount[idx] * np.take(reward_flat, flat)
        f[idx] = np.take(next_flat, flat)
        steps[idx] = t + 1
        discount[idx] *= gamma
        t += 1
        active[idx] = ~terminal[f[idx]] & (remaining[idx] > t)
    return Transitions(reward=total, done=terminal[f], next_formula=f.astype(np.int32),
                       steps=steps)
