"""Training settings declared once: a config dataclass whose fields carry their own CLI meaning.

A trainer's config (``TrainConfig``, ``CriticTrainConfig``, ``RegressorTrainConfig``) is the
one place a hyperparameter is declared: :func:`setting` gives the field its help text, flag
kind, minimum and flag name, and the trainer's ``PRESETS`` table (next to the config) gives
the values that differ by size. Everything else is derived from that declaration:

- the click options and their help (with each preset's value: :func:`preset_note`) are built
  by ``commands._training.settings_options``;
- the overrides handed to ``resolve_config`` are the command's keyword arguments, parsed by
  :func:`parse_overrides` (comma-separated lists, on/off switches);
- :func:`resolve` applies the preset and the overrides and checks every declared minimum.

Checks that relate several settings (``--bank-states`` a multiple of ``--bank-chunks``) stay
with the config's ``resolve_config``.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass
from typing import Any

from doppler_cli.errors import InputError

# How a setting is spelled on the command line:
#   int, float, str  -- one value (``--steps 200``);
#   choice           -- one of ``choices`` (``--targets bank``);
#   sizes            -- comma-separated positive integers (``--hidden 256,256``);
#   dims             -- comma-separated integers >= 0 (``--option-dims 0,1``);
#   switch           -- ``--name/--no-name`` (``--on`` / ``--off`` to rename the pair);
#   flag             -- ``--name`` turns it on; absent keeps the preset's.
KINDS = ("int", "float", "str", "choice", "sizes", "dims", "switch", "flag")
_META = "doppler.setting"


@dataclass(frozen=True)
class Setting:
    """What the command line knows of one config field (the field's ``metadata``)."""

    help: str
    kind: str
    minimum: float | None = None
    flag: str | None = None  # the flag when it is not the field's name (``--mults``)
    choices: tuple[str, ...] = ()
    example: str = ""  # for sizes/dims: what a valid value looks like in an error
    off: str | None = None  # switch: the "no" flag (default ``--no-<name>``)
    cli: bool = True  # False: a config field without a flag (fixed by the code's default)


def setting(help: str, *, kind: str = "int", default: Any = dataclasses.MISSING,
            minimum: float | None = None, flag: str | None = None,
            choices: tuple[str, ...] = (), example: str = "", off: str | None = None,
            cli: bool = True) -> Any:
    """A config dataclass field declared with its CLI meaning (see :class:`Setting`);
    ``default`` is the value presets that do not name the field use."""
    if kind not in KINDS:
        raise ValueError(f"unknown setting kind '{kind}' (known: {', '.join(KINDS)})")
    meta = Setting(help=help, kind=kind, minimum=minimum, flag=flag, choices=tuple(choices),
                   example=example, off=off, cli=cli)
    return dataclasses.field(default=default, metadata={_META: meta})


def settings_of(config_cls: type) -> Iterator[tuple[dataclasses.Field, Setting]]:
    """``(field, setting)`` of every declared field of ``config_cls``, in field order."""
    for f in dataclasses.fields(config_cls):
        meta = f.metadata.get(_META)
        if meta is not None:
            yield f, meta


def flag(name: str) -> str:
    """The CLI flag of a config field: ``batch_size`` -> ``--batch-size``."""
    return "--" + name.replace("_", "-")


def flag_of(f: dataclasses.Field, s: Setting) -> str:
    """The flag a declared field is spelled with."""
    return s.flag or flag(f.name)


def preset_values(config_cls: type, presets: Mapping[str, Mapping[str, Any]], name: str
                  ) -> dict[str, Any]:
    """``{preset: value}`` of field ``name`` (a preset without it uses the field default)."""
    f = config_cls.__dataclass_fields__[name]
    return {p: values.get(name, f.default) for p, values in presets.items()}


def _show(value: Any) -> str:
    if value is None:
        return "none"
    if isinstance(value, bool):
        return "on" if value else "off"
    if isinstance(value, (tuple, list)):
        return ",".join(str(v) for v in value)
    return f"{value:g}" if isinstance(value, float) else str(value)


def preset_note(config_cls: type, presets: Mapping[str, Mapping[str, Any]], name: str) -> str:
    """What ``--help`` adds to a setting's text: ``(preset: tiny 8 / small 32 / paper 32)``
    where the presets differ, ``(default 5)`` where they agree, nothing for a default None."""
    shown = {p: _show(v) for p, v in preset_values(config_cls, presets, name).items()}
    if len(set(shown.values())) > 1:
        return "(preset: " + " / ".join(f"{p} {v}" for p, v in shown.items()) + ")"
    value = next(iter(shown.values()), "none")
    return "" if value == "none" else f"(default {value})"


def check_lr(lr: float) -> None:
    """InputError unless the learning rate is a positive finite number."""
    if not (lr > 0 and math.isfinite(lr)):
        raise InputError(f"--lr must be a positive number, got {lr}")


def check_holdout(holdout: float) -> None:
    """InputError unless the held-out fraction of episodes is in [0, 1)."""
    if not 0.0 <= holdout < 1.0:
        raise InputError(f"--holdout must be in [0, 1), got {holdout}")


# -- from the command line to a config ----------------------------------------------------------
def parse_list(value: str | None, flag_name: str, example: str, *, minimum: int
               ) -> tuple[int, ...] | None:
    """A comma-separated list of integers >= ``minimum`` (``"1,2,4"``), None when not given;
    InputError naming ``flag_name`` and an ``example`` otherwise."""
    if value is None:
        return None
    try:
        values = tuple(int(v) for v in value.replace(" ", "").split(",") if v)
    except ValueError:
        raise InputError(f"{flag_name}: expected integers like {example}, got '{value}'"
                         ) from None
    if minimum >= 1 and (not values or any(v < minimum for v in values)):
        raise InputError(f"{flag_name}: expected positive integers like {example}, got "
                         f"'{value}'")
    return values


def parse_overrides(config_cls: type, given: Mapping[str, Any]) -> dict[str, Any]:
    """The config overrides of a command's keyword arguments (one per declared setting with a
    flag; None keeps the preset's value): lists parsed, an absent ``flag`` kept as None."""
    out: dict[str, Any] = {}
    for f, s in settings_of(config_cls):
        if not s.cli or f.name not in given:
            continue
        value = given[f.name]
        if s.kind == "sizes":
            value = parse_list(value, flag_of(f, s), s.example, minimum=1)
        elif s.kind == "dims":
            value = parse_list(value, flag_of(f, s), s.example, minimum=0)
        elif s.kind == "flag":
            value = True if value else None
        out[f.name] = value
    return out


def apply_preset(presets: Mapping[str, Mapping[str, Any]], preset: str,
                 overrides: Mapping[str, Any] | None, fields: Mapping[str, Any],
                 what: str = "training") -> dict[str, Any]:
    """The preset's values with the non-None ``overrides`` applied (keys must be in
    ``fields``, the config dataclass's fields); InputError for an unknown preset or key."""
    if preset not in presets:
        raise InputError(f"unknown preset '{preset}' (known: {', '.join(presets)})")
    values = dict(presets[preset])
    for key, value in (overrides or {}).items():
        if value is None:
            continue
        if key not in fields:
            raise InputError(f"unknown {what} setting '{key}'")
        values[key] = value
    return values


def resolve(config_cls: type, presets: Mapping[str, Mapping[str, Any]], preset: str,
            overrides: Mapping[str, Any] | None, what: str = "training",
            convert: Callable[[dict[str, Any]], None] | None = None) -> Any:
    """``config_cls`` of the preset with its overrides; list settings become tuples
    (``convert`` may adjust the values further) and every declared ``minimum`` is checked,
    in field order (InputError naming the flag)."""
    values = apply_preset(presets, preset, overrides, config_cls.__dataclass_fields__, what)
    for f, s in settings_of(config_cls):
        if s.kind in ("sizes", "dims") and values.get(f.name) is not None:
            values[f.name] = tuple(int(v) for v in values[f.name])
    if convert is not None:
        convert(values)
    cfg = config_cls(**values)
    for f, s in settings_of(config_cls):
        value = getattr(cfg, f.name)
        if s.minimum is not None and s.kind in ("int", "float") and value is not None \
                and value < s.minimum:
            shown = int(s.minimum) if float(s.minimum).is_integer() else s.minimum
            raise InputError(f"{flag_of(f, s)} must be >= {shown}, got {value}")
    return cfg
