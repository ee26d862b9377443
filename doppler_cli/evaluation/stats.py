"""Statistics a reviewer accepts: sample std over seeds, task-bootstrap confidence intervals,
paired differences, and the verdict against a published figure (DESIGN §7).

The unit of evidence is the episode ``(seed, task, start)``. Model seeds are the independent
replicates of training; tasks are the sample of the task distribution; the starts of one task
are not independent of each other (they share the formula). So a confidence interval resamples
*tasks*, each with all its starts, within every seed, and averages the per-seed rates over the
seeds as the point estimate does:

    rate_b = mean over seeds s of ( mean over the episodes of tasks drawn with replacement
                                     from seed s's tasks )

and the 95% interval is the 2.5 and 97.5 percentiles of ``rate_b`` over the bootstrap draws.
A paired difference (two methods on the same episodes) draws the same tasks for both.

With a single task (every seed holds one formula, as the quadruped's paper task) a task draw
has nothing to resample, and the bootstrap would call 30 successes of 30 an exact 100 %. There
the starts are the sample: a rate of 0/1 values gets the Wilson score interval of its pooled
episodes (which stays wide at 0 % and 100 %) when every seed has as many (so the pooled rate
is the seed average), any other value (a score, a paired difference, seeds of unequal
counts) a percentile bootstrap of the starts within each seed.

Everything here is deterministic: the bootstrap's generator is seeded (``seed``), so a report
is the same bytes each time it is made.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

__all__ = ["DEFAULT_BOOTSTRAP", "Estimate", "bootstrap_rate", "paired_difference",
           "sample_std", "versus_paper", "wilson_interval"]

DEFAULT_BOOTSTRAP = 2000
_LEVEL = 0.95

# seed -> task -> per-start values (1.0 satisfied / 0.0 not, or any per-episode number)
Episodes = Mapping[int, Mapping[str, Sequence[float]]]


@dataclass(frozen=True)
class Estimate:
    """A mean with its 95% interval and the sample std over seeds (ddof = 1; None for one
    seed), in the units of the values (rates: multiply by 100 for percent)."""

    mean: float
    low: float
    high: float
    std: float | None
    seeds: int
    episodes: int

    def scaled(self, factor: float) -> Estimate:
        return Estimate(self.mean * factor, self.low * factor, self.high * factor,
                        None if self.std is None else self.std * factor, self.seeds,
                        self.episodes)


def sample_std(values: Sequence[float]) -> float | None:
    """The sample standard deviation (ddof = 1), None for fewer than two values."""
    v = np.asarray(values, dtype=np.float64)
    return float(v.std(ddof=1)) if v.size >= 2 else None


def _per_seed(episodes: Episodes) -> list[list[np.ndarray]]:
    """Per seed (sorted), the per-task value arrays (tasks sorted): a canonical order, so the
    bootstrap's draws do not depend on how the episodes were read."""
    out = []
    for seed in sorted(episodes):
        tasks = episodes[seed]
        arrays = [np.asarray(tasks[t], dtype=np.float64) for t in sorted(tasks)]
        arrays = [a for a in arrays if a.size]
        if arrays:
            out.append(arrays)
    return out


def _rate(arrays: Sequence[np.ndarray]) -> float:
    return float(np.concatenate(arrays).mean())


def _draws(per_seed: list[list[np.ndarray]], n_boot: int, rng: np.random.Generator
           ) -> list[np.ndarray]:
    """Per seed, ``(n_boot, n_tasks)`` task indices drawn with replacement."""
    return [rng.integers(0, len(tasks), size=(n_boot, len(tasks))) for tasks in per_seed]


def _boot_means(per_seed: list[list[np.ndarray]], draws: list[np.ndarray]) -> np.ndarray:
    """Bootstrap replicates of the seed-averaged rate for the given task draws."""
    reps = np.zeros(draws[0].shape[0]) if draws else np.zeros(0)
    for tasks, idx in zip(per_seed, draws, strict=True):
        sums = np.array([a.sum() for a in tasks])
        counts = np.array([a.size for a in tasks], dtype=np.float64)
        reps += sums[idx].sum(axis=1) / counts[idx].sum(axis=1)
    return reps / max(1, len(per_seed))


def wilson_interval(successes: int, n: int) -> tuple[float, float]:
    """The 95% Wilson score interval of a binomial proportion ``successes / n`` (n >= 1)."""
    z = 1.959963984540054  # the standard normal's 97.5th percentile
    p = successes / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z * np.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    low = 0.0 if successes == 0 else max(0.0, float(centre - half))
    high = 1.0 if successes == n else min(1.0, float(centre + half))
    return low, high


def _single_task_interval(per_seed: list[list[np.ndarray]], n_boot: int,
                          rng: np.random.Generator, proportion: bool) -> tuple[float, float]:
    """The interval when every seed holds one task: Wilson for a rate of 0/1 values
    (``proportion``) with as many starts in every seed (then the pooled rate is the
    seed-averaged mean the interval stands beside), else the starts resampled within each
    seed."""
    values = [tasks[0] for tasks in per_seed]
    pooled = np.concatenate(values)
    if proportion and np.isin(pooled, (0.0, 1.0)).all() and len({v.size for v in values}) == 1:
        return wilson_interval(int(pooled.sum()), pooled.size)
    reps = np.zeros(n_boot)
    for v in values:
        reps += v[rng.integers(0, v.size, size=(n_boot, v.size))].mean(axis=1)
    reps /= len(values)
    low, high = np.quantile(reps, [(1 - _LEVEL) / 2, (1 + _LEVEL) / 2])
    return float(low), float(high)


def bootstrap_rate(episodes: Episodes, *, n_boot: int = DEFAULT_BOOTSTRAP, seed: int = 0,
                   proportion: bool = True) -> Estimate | None:
    """The seed-averaged mean of per-episode values with its task-bootstrap 95% interval and
    the sample std of the per-seed means; None without episodes. With one task per seed, the
    starts' interval instead (the module's docstring): Wilson's only for a ``proportion``
    (0/1 verdicts), never for a score that happens to be 0 or 1 on every episode."""
    per_seed = _per_seed(episodes)
    if not per_seed:
        return None
    rates = [_rate(tasks) for tasks in per_seed]
    rng = np.random.default_rng(seed)
    if all(len(tasks) == 1 for tasks in per_seed):
        low, high = _single_task_interval(per_seed, n_boot, rng, proportion)
    else:
        reps = _boot_means(per_seed, _draws(per_seed, n_boot, rng))
        low, high = np.quantile(reps, [(1 - _LEVEL) / 2, (1 + _LEVEL) / 2])
    n = sum(sum(a.size for a in tasks) for tasks in per_seed)
    return Estimate(float(np.mean(rates)), float(low), float(high), sample_std(rates),
                    len(per_seed), n)


def paired_difference(a: Episodes, b: Episodes, *, n_boot: int = DEFAULT_BOOTSTRAP,
                      seed: int = 0) -> Estimate | None:
    """``a − b`` on the episodes both hold (same seed, task and start index), with the same
    task draws for both sides; None when they share no episode. Values are paired by their
    position among a task's starts, so both sides must list a task's starts in one order."""
    shared_a: dict[int, dict[str, list[float]]] = {}
    for s in sorted(set(a) & set(b)):
        for t in sorted(set(a[s]) & set(b[s])):
            n = min(len(a[s][t]), len(b[s][t]))
            if n:
                diff = (np.asarray(a[s][t][:n], np.float64) - np.asarray(b[s][t][:n],
                                                                          np.float64))
                shared_a.setdefault(s, {})[t] = list(diff)
    return bootstrap_rate(shared_a, n_boot=n_boot, seed=seed, proportion=False)


def versus_paper(estimate: Estimate | None, paper: float | None) -> str | None:
    """``above`` when the whole interval lies above the paper's figure, ``below`` when it lies
    below, ``level`` when it contains it; None without an estimate or a figure."""
    if estimate is None or paper is None:
        return None
    if estimate.low > paper:
        return "above"
    if estimate.high < paper:
        return "below"
    return "level"
