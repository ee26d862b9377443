"""Task files and propositions for the commands: the readers are ``artifacts.task_files``'
(re-exported here), ``--props`` parsing is here."""

from __future__ import annotations

import re

from doppler_cli.artifacts.task_files import (  # noqa: F401 - the commands' names for them
    TASKS_DIR,
    load_tasks,
    resolve_task_file,
    shipped_task_sets,
)
from doppler_cli.errors import InputError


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
