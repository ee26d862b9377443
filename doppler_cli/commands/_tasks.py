"""Reading task files for the commands: LTL syntax errors become one-line InputErrors."""

from __future__ import annotations

import re
from collections.abc import Collection

from doppler_cli.errors import InputError
from doppler_cli.ltl import LTLSyntaxError, Task, read_tasks


def load_tasks(path: str, props: Collection[str] | None = None) -> list[Task]:
    """The formulas of a task file (``-`` for stdin), or an InputError ``file:line:col: ...``."""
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
