"""Input checks the plan and rollout stages share, so bad input fails before any work.

Every check raises :class:`~doppler_cli.errors.InputError` (exit 2) with a one-line message
that names the flag, file or record at fault.
"""

from __future__ import annotations

import math
import os
from collections.abc import Iterable, Sequence
from typing import Any

from doppler_cli.artifacts.atomic import check_not_input
from doppler_cli.errors import InputError

__all__ = ["check_finite", "check_outputs", "check_propositions", "check_seed"]


def check_finite(name: str, value: float, *, low: float | None = None,
                 high: float | None = None) -> float:
    """``value`` as a float; InputError unless it is finite and within [low, high]
    (``name`` is what the message calls it, e.g. ``--zeta``)."""
    v = float(value)
    if not math.isfinite(v):
        raise InputError(f"{name} must be a finite number, got {value}")
    if low is not None and v < low:
        raise InputError(f"{name} must be >= {low:g}, got {value}")
    if high is not None and v > high:
        raise InputError(f"{name} must be <= {high:g}, got {value}")
    return v


def check_seed(name: str, value: int | None) -> None:
    """Seeds key numpy's SeedSequence, which takes non-negative integers only."""
    if value is not None and int(value) < 0:
        raise InputError(f"{name} must be >= 0, got {value}")


def check_outputs(outputs: Iterable[str | os.PathLike[str]],
                  inputs: Sequence[str | os.PathLike[str]]) -> None:
    """No output may be one of the inputs (the same path or the same file), even with
    ``--force``: a stage never overwrites what it reads."""
    for out in outputs:
        check_not_input(out, inputs)


def check_propositions(env_props: Sequence[str], models: Any) -> None:
    """The critic's formula vocabulary must be the env's propositions (same order)."""
    if "critic" in models:
        critic_props = list(models["critic"].config.propositions)
        if critic_props != list(env_props):
            raise InputError(f"critic was trained on propositions {critic_props}, the env has "
                             f"{list(env_props)}", path=str(models["critic"].path))
