"""Learning-rate schedules of the trainers (``--lr-schedule``): the rate of a step as a
function of the step alone, so a resumed run sets exactly the rates an uninterrupted one
would.

- ``constant``: ``lr`` at every step (the default; the optimizer's rate is never touched);
- ``cosine``: ``lr · (1 + cos(π s / S)) / 2`` at step s of S (from ``lr`` down to 0 at the
  end, no warm-up): the schedule that lets a run with fewer steps end at a small rate, where
  a constant rate stops wherever the last step left the weights.

Torch-free (the config modules declare their ``lr_schedule`` field with
:func:`lr_schedule_setting` and check it with :func:`check_lr_schedule`); ``apply_schedule``
takes any optimizer with ``param_groups``.
"""

from __future__ import annotations

import math
from typing import Any

LR_SCHEDULES = ("constant", "cosine")


def lr_schedule_setting() -> Any:
    """The ``lr_schedule`` field of a trainer's config (``--lr-schedule``), the same in every
    trainer that has one."""
    from .settings import setting

    return setting(
        "Learning-rate schedule: constant (the rate at every step) or cosine (from the rate "
        "down to 0 over --steps; for runs with fewer steps).", kind="choice",
        choices=LR_SCHEDULES, default="constant")


def check_lr_schedule(schedule: str) -> None:
    """InputError unless ``schedule`` is one of :data:`LR_SCHEDULES`."""
    from doppler_cli.errors import InputError

    if schedule not in LR_SCHEDULES:
        raise InputError(f"--lr-schedule must be one of {', '.join(LR_SCHEDULES)}, got "
                         f"'{schedule}'")


def lr_at(schedule: str, lr: float, step: int, steps: int) -> float:
    """The learning rate of step ``step`` (0-based) of ``steps``."""
    if schedule == "constant":
        return lr
    if schedule == "cosine":
        return lr * 0.5 * (1.0 + math.cos(math.pi * step / max(steps, 1)))
    raise ValueError(f"unknown lr schedule '{schedule}' (known: {', '.join(LR_SCHEDULES)})")


def apply_schedule(optimizer: Any, schedule: str, lr: float, step: int,
                   steps: int) -> None:
    """Set every parameter group's rate for step ``step``; nothing under ``constant``."""
    if schedule == "constant":
        return
    rate = lr_at(schedule, lr, step, steps)
    for group in optimizer.param_groups:
        group["lr"] = rate
