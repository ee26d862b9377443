"""Task files as the stages read them: a path, ``-`` for stdin, or the name of a task set
shipped with the package (``maze2d-until-test``); LTL syntax and read errors become one-line
InputErrors naming the file, line and column (DESIGN §3.2)."""

from __future__ import annotations

import os
from collections.abc import Collection
from pathlib import Path

from doppler_cli.errors import InputError
from doppler_cli.ltl import LTLSyntaxError, Task, read_tasks

__all__ = ["TASKS_DIR", "load_tasks", "resolve_task_file", "shipped_task_sets"]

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
