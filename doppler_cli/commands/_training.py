"""Options and flag parsing shared by the trainer commands (``train-diffusion``,
``train-critic``, ``train-regressor``), so every trainer spells its run control the same way.

Each decorator adds a run of options in ``--help`` order; the help texts that name a
trainer's preset values are passed in, since the presets differ.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import click

from doppler_cli.commands._options import force_option, seed_option
from doppler_cli.errors import InputError

Decorator = Callable[[Callable[..., Any]], Callable[..., Any]]
PRESET_NAMES = ("tiny", "small", "paper")


def _stack(*decorators: Decorator) -> Decorator:
    """Apply ``decorators`` as if written one above the other (the first shows first)."""

    def apply(f: Callable[..., Any]) -> Callable[..., Any]:
        for d in reversed(decorators):
            f = d(f)
        return f

    return apply


def preset_option(help: str) -> Decorator:
    """``--preset tiny|small|paper`` (default small); ``help`` says what each one is."""
    return click.option("--preset", type=click.Choice(list(PRESET_NAMES)), default="small",
                        show_default=True, help=help)


def schedule_options(*, steps: str, batch_size: str, lr: str) -> Decorator:
    """``--steps``, ``--batch-size``, ``--lr``: preset overrides (None keeps the preset's)."""
    return _stack(
        click.option("--steps", type=int, default=None, help=steps),
        click.option("--batch-size", type=int, default=None, help=batch_size),
        click.option("--lr", type=float, default=None, help=lr),
    )


def checkpoint_options(*, checkpoint_every: str, log_every: str) -> Decorator:
    """``--checkpoint-every``, ``--log-every`` (preset overrides) and ``--resume``."""
    return _stack(
        click.option("--checkpoint-every", type=int, default=None, help=checkpoint_every),
        click.option("--log-every", type=int, default=None, help=log_every),
        click.option("--resume", is_flag=True,
                     help="Continue from the training state beside the output (starts fresh "
                          "when there is none); --steps may be raised to train longer."),
    )


def device_options(*, threads: str) -> Decorator:
    """``--device cpu|cuda|auto``, ``--threads`` (checked by :func:`check_threads`),
    ``--force`` and ``--seed``."""
    return _stack(
        click.option("--device", type=click.Choice(["cpu", "cuda", "auto"]), default="auto",
                     show_default=True, help="Where to train (auto: cuda when available)."),
        click.option("--threads", type=int, default=None, help=threads),
        force_option,
        seed_option,
    )


def check_threads(threads: int | None) -> None:
    """InputError for ``--threads`` below 1 (None: torch's default)."""
    if threads is not None and threads < 1:
        raise InputError(f"--threads must be >= 1, got {threads}")


def parse_dims(value: str | None, flag: str, example: str) -> tuple[int, ...] | None:
    """A comma-separated list of integers (``"0,1"``), None when not given; InputError naming
    ``flag`` and an ``example`` otherwise (ranges are the caller's to check)."""
    if value is None:
        return None
    try:
        return tuple(int(v) for v in value.replace(" ", "").split(",") if v)
    except ValueError:
        raise InputError(f"{flag}: expected integers like {example}, got '{value}'") from None


def parse_sizes(value: str | None, flag: str, example: str) -> tuple[int, ...] | None:
    """A comma-separated list of positive integers (``"1,2,4"``), None when not given;
    InputError naming ``flag`` and an ``example`` otherwise."""
    sizes = parse_dims(value, flag, example)
    if sizes is None:
        return None
    if not sizes or any(s < 1 for s in sizes):
        raise InputError(f"{flag}: expected positive integers like {example}, got '{value}'")
    return sizes
