"""Options shared by the stage commands, so every stage spells them the same way."""

from __future__ import annotations

import os
import re
from collections.abc import Callable
from typing import Any

import click

from doppler_cli.console import State
from doppler_cli.errors import InputError

_SHARD = re.compile(r"^\s*(\d+)\s*/\s*(\d+)\s*$")


def force_option(f: Callable[..., Any]) -> Callable[..., Any]:
    return click.option(
        "--force", is_flag=True, help="Overwrite an existing output (never an input)."
    )(f)


def seed_option(f: Callable[..., Any]) -> Callable[..., Any]:
    return click.option(
        "--seed",
        type=int,
        default=None,
        help="Seed for this stage (default: the global --seed, else 0). Same seed, same bytes.",
    )(f)


def state() -> State:
    """The global flags (``doppler --debug --seed``) of the running command."""
    ctx = click.get_current_context()
    obj = ctx.find_object(State)
    return obj if obj is not None else State()


def parse_shard(text: str) -> tuple[int, int]:
    """``"I/N"`` -> (I, N) with 0 <= I < N; InputError otherwise."""
    m = _SHARD.match(text)
    if not m or int(m.group(2)) < 1 or not int(m.group(1)) < int(m.group(2)):
        raise InputError(f"--shard {text!r}: expected I/N with 0 <= I < N (e.g. 0/4)")
    return int(m.group(1)), int(m.group(2))


def shard_from_environment(environ: os._Environ[str] | dict[str, str] | None = None
                           ) -> tuple[int, int] | None:
    """The shard of a SLURM array task: (TASK_ID - TASK_MIN, TASK_COUNT), or None outside one.

    SLURM arrays may start at 1 (``--array=1-8``), so the index is taken relative to
    ``SLURM_ARRAY_TASK_MIN`` when set.
    """
    env = os.environ if environ is None else environ
    task, count = env.get("SLURM_ARRAY_TASK_ID"), env.get("SLURM_ARRAY_TASK_COUNT")
    if task is None or count is None:
        return None
    try:
        index = int(task) - int(env.get("SLURM_ARRAY_TASK_MIN", "0"))
        n = int(count)
    except ValueError as exc:
        raise InputError(f"SLURM_ARRAY_TASK_ID={task!r} / SLURM_ARRAY_TASK_COUNT={count!r}: "
                         "not integers") from exc
    if not 0 <= index < n:
        raise InputError(f"SLURM array task {task} (min {env.get('SLURM_ARRAY_TASK_MIN', '0')})"
                         f" is outside 0..{n - 1}; pass --shard I/N explicitly")
    return index, n
