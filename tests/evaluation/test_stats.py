"""Task-bootstrap intervals, sample std and the verdict against the paper (evaluation.stats),
checked against direct computations of their definitions."""

from __future__ import annotations

import numpy as np
import pytest

from doppler_cli.evaluation.stats import (
    bootstrap_rate,
    paired_difference,
    sample_std,
    versus_paper,
    wilson_interval,
)


def test_sample_std_is_ddof_one() -> None:
    assert sample_std([1.0, 2.0, 3.0]) == pytest.approx(1.0)  # sqrt(((1)^2+0+1^2)/2)
    assert sample_std([5.0]) is None


def test_mean_is_the_seed_average_of_per_seed_rates() -> None:
    # seed 0: 3 of 4 episodes satisfied; seed 1: 1 of 2 -> (0.75 + 0.5) / 2, not 4 / 6.
    eps = {0: {"a": [1, 1], "b": [1, 0]}, 1: {"a": [1], "b": [0]}}
    est = bootstrap_rate(eps, n_boot=500)
    assert est is not None
    assert est.mean == pytest.approx(0.625)
    assert est.std == pytest.approx(np.std([0.75, 0.5], ddof=1))
    assert est.seeds == 2 and est.episodes == 6
    assert est.low <= est.mean <= est.high


def test_interval_is_a_point_when_every_task_agrees() -> None:
    eps = {s: {t: [1.0] * 10 for t in "abcd"} for s in range(3)}
    est = bootstrap_rate(eps)
    assert est is not None and (est.low, est.mean, est.high) == (1.0, 1.0, 1.0)


def test_interval_matches_a_direct_bootstrap_of_one_seed() -> None:
    rng = np.random.default_rng(3)
    tasks = {f"t{i}": list(rng.integers(0, 2, size=10).astype(float)) for i in range(40)}
    est = bootstrap_rate({0: tasks}, n_boot=4000, seed=1)
    # A direct percentile bootstrap over tasks (each with its starts), independent draws.
    arr = np.array([tasks[t] for t in sorted(tasks)])
    draws = np.random.default_rng(99).integers(0, 40, size=(4000, 40))
    reps = arr[draws].mean(axis=(1, 2))
    lo, hi = np.quantile(reps, [0.025, 0.975])
    assert est is not None
    assert est.low == pytest.approx(lo, abs=0.02) and est.high == pytest.approx(hi, abs=0.02)


def test_interval_resamples_tasks_not_episodes() -> None:
    # 20 tasks, each all-satisfied or all-violated over its 10 starts: the task is the unit,
    # so the interval is as wide as 20 coin flips, not 200.
    tasks = {f"t{i}": [float(i % 2)] * 10 for i in range(20)}
    est = bootstrap_rate({0: tasks}, n_boot=4000)
    assert est is not None
    half_width = (est.high - est.low) / 2
    assert half_width == pytest.approx(1.96 * np.sqrt(0.25 / 20), rel=0.2)


def test_same_seed_same_interval() -> None:
    eps = {0: {f"t{i}": [float(i % 3 == 0), 1.0] for i in range(12)}}
    assert bootstrap_rate(eps, seed=5) == bootstrap_rate(eps, seed=5)


def test_paired_difference_uses_shared_episodes_only() -> None:
    a = {0: {"x": [1, 1], "y": [1, 0], "z": [1, 1]}}
    b = {0: {"x": [1, 0], "y": [1, 0]}}
    d = paired_difference(a, b, n_boot=500)
    assert d is not None
    assert d.mean == pytest.approx((0 + 1 + 0 + 0) / 4)
    assert d.episodes == 4
    assert paired_difference(a, {1: {"x": [1]}}) is None


def test_paired_difference_of_identical_methods_is_exactly_zero() -> None:
    a = {s: {f"t{i}": [float((i + s) % 2)] * 3 for i in range(10)} for s in range(3)}
    d = paired_difference(a, a)
    assert d is not None and (d.low, d.mean, d.high) == (0.0, 0.0, 0.0)


@pytest.mark.parametrize(("low", "high", "paper", "verdict"), [
    (0.91, 0.95, 0.90, "above"), (0.85, 0.95, 0.90, "level"), (0.80, 0.89, 0.90, "below"),
    (0.90, 0.95, 0.90, "level"),
])
def test_versus_paper(low: float, high: float, paper: float, verdict: str) -> None:
    from doppler_cli.evaluation.stats import Estimate

    assert versus_paper(Estimate((low + high) / 2, low, high, None, 1, 10), paper) == verdict
    assert versus_paper(None, paper) is None


def test_wilson_interval_matches_its_formula() -> None:
    # 19 of 20 (the paper's robot runs): centre and half-width of the Wilson score interval
    z, n, p = 1.959963984540054, 20, 0.95
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z * np.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    assert wilson_interval(19, 20) == pytest.approx((centre - half, centre + half))
    low, high = wilson_interval(30, 30)
    assert high == 1.0 and 0.88 < low < 0.89  # 30 of 30 does not make 100 % certain


def test_one_task_gets_the_interval_of_its_starts_not_a_point() -> None:
    """A single formula (the quadruped's paper task) has no task to resample: the rate's
    interval is Wilson's over its pooled episodes, so 30 of 30 stays level with 95 %."""
    eps = {s: {"paper": [1.0] * 10} for s in range(3)}
    est = bootstrap_rate(eps)
    assert est is not None and est.mean == 1.0
    assert (est.low, est.high) == pytest.approx(wilson_interval(30, 30))
    assert versus_paper(est.scaled(100), 95.0) == "level"
    mixed = {0: {"paper": [1.0] * 9 + [0.0]}, 1: {"paper": [1.0] * 10}}
    m = bootstrap_rate(mixed)
    assert m is not None and (m.low, m.high) == pytest.approx(wilson_interval(19, 20))


def test_one_task_paired_difference_resamples_the_starts() -> None:
    """Differences are not a proportion even when they are all 0 or 1: the starts are
    bootstrapped within each seed, so a difference on some starts only has a spread."""
    a = {0: {"paper": [1.0] * 10}, 1: {"paper": [1.0] * 10}}
    b = {0: {"paper": [1.0] * 5 + [0.0] * 5}, 1: {"paper": [1.0] * 10}}
    d = paired_difference(a, b)
    assert d is not None and d.mean == pytest.approx(0.25)
    assert 0.0 <= d.low < 0.25 < d.high <= 0.5
    assert (d.low, d.high) != pytest.approx(wilson_interval(5, 20))


def test_one_task_with_unequal_starts_per_seed_has_an_interval_around_its_mean() -> None:
    """The pooled rate of unequal seeds is not the seed average (here 2/22 against 0.5), so
    Wilson's interval of it would miss the row's own mean: the starts are bootstrapped."""
    eps = {0: {"paper": [1.0] * 2}, 1: {"paper": [0.0] * 20}}
    est = bootstrap_rate(eps)
    assert est is not None and est.mean == pytest.approx(0.5)
    assert est.low <= est.mean <= est.high
    assert (est.low, est.high) != pytest.approx(wilson_interval(2, 22))


def test_a_single_task_score_is_not_read_as_a_proportion() -> None:
    """A score of 0 or 1 on every start (PushT's coverage can be) is still a score: its
    single-task interval is the starts' bootstrap, not Wilson's."""
    eps = {s: {"paper": [1.0] * 9 + [0.0]} for s in range(3)}
    rate = bootstrap_rate(eps)
    score = bootstrap_rate(eps, proportion=False)
    assert rate is not None and score is not None and rate.mean == score.mean == 0.9
    assert (rate.low, rate.high) == pytest.approx(wilson_interval(27, 30))
    assert (score.low, score.high) != pytest.approx(wilson_interval(27, 30))
    assert score.low < 0.9 < score.high <= 1.0
