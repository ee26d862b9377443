"""What the episode benchmarks (train_budget.py, option_budget.py) share: the bad-input exit and
the percent cells of their markdown tables."""

from __future__ import annotations

import sys

from doppler_cli.evaluation.stats import Estimate


def fail(message: str) -> None:
    """One line on stderr, exit 2 (the project's bad-input convention)."""
    print(f"error: {message}", file=sys.stderr)
    raise SystemExit(2)


def percent(e: Estimate | None) -> dict[str, float] | None:
    """A rate's estimate in percent, one decimal, with its seeds and episodes (None stays)."""
    if e is None:
        return None
    e = e.scaled(100.0)
    return {"mean": round(e.mean, 1), "low": round(e.low, 1), "high": round(e.high, 1),
            "seeds": e.seeds, "episodes": e.episodes}


def interval_cell(e: dict[str, float] | None, sign: bool = False) -> str:
    """``mean [low, high]`` of a :func:`percent` cell (signed for a difference); – for None."""
    if e is None:
        return "–"
    f = "{:+.1f}" if sign else "{:.1f}"
    return f"{f.format(e['mean'])} [{f.format(e['low'])}, {f.format(e['high'])}]"
