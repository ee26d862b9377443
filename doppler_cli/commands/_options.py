"""Options shared by the stage commands, so every stage spells them the same way."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import click

from doppler_cli.console import State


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
