"""Options and helpers shared by `doppler plan` and `doppler rollout`."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import click

from doppler_cli.errors import InputError


def device_options(f: Callable[..., Any]) -> Callable[..., Any]:
    """``--device`` and ``--threads``."""
    f = click.option("--threads", type=int, default=1, show_default=True,
                     help="CPU threads for torch. A batch of decisions is small and bound by "
                          "per-call overhead: one thread is fastest on a busy 2-core machine "
                          "(16x faster than 2 threads under load, measured); raise it for "
                          "large --batch on idle cores.")(f)
    f = click.option("--device", type=click.Choice(["cpu", "cuda", "auto"]), default="cpu",
                     show_default=True,
                     help="Where the models sample and score (auto: cuda when available).")(f)
    return f


def setup_torch(device: str, threads: int | None) -> str:
    """Apply ``--threads`` and resolve ``--device`` to ``cpu`` or ``cuda`` (runtime's rules,
    the trainers' too)."""
    from doppler_cli.runtime import resolve_device, set_threads

    set_threads(threads)
    return resolve_device(device).type


def check_propositions(env_props: list[str], models: Any) -> None:
    """The critic's formula vocabulary must be the env's propositions (same order)."""
    if "critic" in models:
        critic_props = list(models["critic"].config.propositions)
        if critic_props != list(env_props):
            raise InputError(f"critic was trained on propositions {critic_props}, the env has "
                             f"{list(env_props)}", path=str(models["critic"].path))
