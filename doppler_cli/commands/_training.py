"""Options and flag parsing shared by the trainer commands (``train-diffusion``,
``train-critic``, ``train-regressor``), so every trainer spells its run control the same way.

The options of a trainer's settings are generated from its config dataclass
(:func:`settings_options`, declared once in ``learn.settings`` style); the run-control
options (``--resume``, ``--snapshot-every``, ``--device``, ``--threads``, ``--force``,
``--seed``) are the same for every trainer that has them.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Mapping
from typing import Any

import click

from doppler_cli.commands._options import force_option, seed_option
from doppler_cli.errors import InputError
from doppler_cli.learn.settings import Setting, flag_of, parse_list, preset_note, settings_of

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


def _setting_option(f: dataclasses.Field, s: Setting, note: str) -> Decorator:
    """One config field's click option (None: keep the preset's value)."""
    text = f"{s.help} {note}".strip()
    name = flag_of(f, s)
    if s.kind == "switch":
        off = s.off or "--no-" + name[2:]
        return click.option(f"{name}/{off}", f.name, default=None, help=text)
    if s.kind == "flag":
        return click.option(name, f.name, is_flag=True, help=text)
    kind: Any = {"int": int, "float": float, "str": str, "sizes": str, "dims": str}.get(s.kind)
    if s.kind == "choice":
        kind = click.Choice(list(s.choices))
    return click.option(name, f.name, type=kind, default=None, help=text)


def settings_options(config_cls: type, presets: Mapping[str, Mapping[str, Any]]) -> Decorator:
    """The click options of every declared setting of ``config_cls`` (``learn.settings``), in
    field order, each help text ending with the presets' values; the command receives them as
    keyword arguments named after the fields (``learn.settings.parse_overrides``)."""
    return _stack(*(_setting_option(f, s, preset_note(config_cls, presets, f.name))
                    for f, s in settings_of(config_cls) if s.cli))


def resume_option(f: Callable[..., Any]) -> Callable[..., Any]:
    """``--resume``: continue an interrupted run from its training state."""
    return click.option(
        "--resume", is_flag=True,
        help="Continue from the training state beside the output (starts fresh when there is "
             "none); --steps may be raised to train longer. Never replaces a finished output: "
             "with an existing output it is refused unless --force, which continues from the "
             "state when there is one (else trains a new model) and replaces the output.")(f)


def snapshot_option(f: Callable[..., Any]) -> Callable[..., Any]:
    """``--snapshot-every N``: also write the model every N steps (checked by
    ``learn.loop.check_snapshot_every``)."""
    return click.option(
        "--snapshot-every", type=int, default=None, metavar="N",
        help="Also write the model as it was after steps N, 2N, ... beside OUTPUT as "
             "<stem>.step-<step>.pt (e.g. RUN/diffusion.step-10000.pt), each a checkpoint "
             "loadable like OUTPUT, for curves against training steps from one run. Under "
             "--lr-schedule constant a snapshot has the weights of a run with --steps at its "
             "step; under cosine it is this run's model at that step of a schedule decaying "
             "over --steps, not a shorter run's. It observes the run, not what it trains: "
             "the final checkpoint is the same without it, --resume does not compare it, and "
             "a resumed run writes the snapshots of the steps it takes. A new run refuses "
             "existing snapshots of OUTPUT unless --force, and a forced run removes those it "
             "does not rewrite once it ends.")(f)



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
    ``flag`` and an ``example`` otherwise."""
    return parse_list(value, flag, example, minimum=0)


def parse_sizes(value: str | None, flag: str, example: str) -> tuple[int, ...] | None:
    """A comma-separated list of positive integers (``"1,2,4"``), None when not given;
    InputError naming ``flag`` and an ``example`` otherwise."""
    return parse_list(value, flag, example, minimum=1)
