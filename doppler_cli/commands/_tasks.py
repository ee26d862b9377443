"""Reading task files for the commands: a path, ``-`` for stdin, or the name of a task set
shipped with the package (``maze2d-until-test``); LTL syntax errors become one-line
InputErrors."""

from __future__ import annotations

import os
import re
from collections.abc import Collection
from pathlib import Path

from doppler_cli.errors import InputError
from doppler_cli.ltl import LTLSyntaxError, Task, read_tasks

# The shipped task sets: package data, one ``<name>.txt`` per set (data/tasks links here).
TASKS_DIR = Path(__file__).resolve().parent.parent / "tasks"


def shipped_task_sets() -> dict[str, Path]:
    """The task sets shipped with the package: name (the file's stem) -> path, by name."""
    if not TASKS_DIR.is_dir():
        return {}
    sets = {p.name[: -len(".txt")]: p for p in TASKS_DIR.glob("*.txt")}
    return {name: sets[name] for name in sorted(sets)}


def resolve_task_file(arg: str) -> str:
    """The task file ``arg`` names: ``-`` and an existing path as they are (a path wins over a
    name), a shipped set's name (``maze2d-until-test``, or with ``.txt``) as its path.

    A bare word that is neither is an InputError listing the shipped sets; anything else that
    looks like a path is returned as it is, for the reader to report as missing."""
    if arg == "-" or os.path.lexists(arg):
        return arg
    if "/" in arg or os.sep in arg:
        return arg
    sets = shipped_task_sets()
    name = arg[: -len(".txt")] if arg.endswith(".txt") else arg
    if name in sets:
        return str(sets[name])
    if arg.endswith(".txt"):
        return arg
    known = ", ".join(sets) or "none"
    raise InputError(f"no such task file or task set '{arg}' (shipped sets: {known})")


def load_tasks(path: str, props: Collection[str] | None = None) -> list[Task]:
    """The formulas of a task file (``-`` for stdin, or a shipped set's name), or an
    InputError ``file:line:col: ...``."""
    path = resolve_task_file(path)
    try:
        return read_tasks(path, props)
    except LTLSyntaxError as e:
        raise InputError(e.message, path=e.path or path, line=e.line, col=e.col) from e
    except FileNotFoundError as e:
        raise InputError("no such task file", path=path) from e
    except IsADirectoryError as e:
        raise InputError("is a directory, not a task file", path=path) from e
    except OSError as e:
        raise InputError(f"cannot read task file ({e.strerror})", path=path) from e


def parse_props(text: str, option: str = "--props") -> list[str]:
    """``p0,p1,p2`` or a range shorthand ``p0..p5`` -> proposition names."""
    m = re.fullmatch(r"([a-z_][a-z_]*)(\d+)\.\.\1?(\d+)", text.strip())
    if m:
        lo, hi = int(m.group(2)), int(m.group(3))
        if hi < lo:
            raise InputError(f"{option}: empty range '{text}'")
        return [f"{m.group(1)}{i}" for i in range(lo, hi + 1)]
    names = [p.strip() for p in text.split(",") if p.strip()]
    bad = [p for p in names if not re.fullmatch(r"[a-z_][a-z0-9_]*", p)]
    if not names or bad:
        raise InputError(f"{option}: invalid proposition name(s) {bad or [text]}")
    if len(set(names)) != len(names):
        raise InputError(f"{option}: duplicate propositions in '{text}'")
    return names


def natural_key(name: str) -> tuple:
    """Sort p2 before p10."""
    return tuple(int(t) if t.isdigit() else t for t in re.split(r"(\d+)", name))
