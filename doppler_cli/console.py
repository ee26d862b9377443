"""Logging and progress on stderr (rich), never on stdout, which carries data only."""

from __future__ import annotations

import sys
from dataclasses import dataclass
from functools import lru_cache

from rich.console import Console
from rich.progress import (
    BarColumn,
    MofNCompleteColumn,
    Progress,
    TextColumn,
    TimeElapsedColumn,
    TimeRemainingColumn,
)


@dataclass
class State:
    """Global flags of the `doppler` group, reachable from every command's context."""

    debug: bool = False
    seed: int | None = None

    def resolve_seed(self, seed: int | None, default: int = 0) -> int:
        """A command's own --seed, else the global one, else ``default``."""
        if seed is not None:
            return seed
        return self.seed if self.seed is not None else default


_INVOCATION: list[str] = []


def set_invocation(argv: list[str]) -> None:
    """Record the command line of this run (the CLI's, even when called in-process)."""
    _INVOCATION[:] = argv


def invocation() -> list[str]:
    """The recorded command line, else ``sys.argv``; provenance stores it."""
    return list(_INVOCATION) if _INVOCATION else list(sys.argv)


@lru_cache(maxsize=1)
def err_console() -> Console:
    """The stderr console every log line and bar goes to."""
    return Console(stderr=True, highlight=False)


def log(message: str, *, style: str | None = None) -> None:
    """One log line on stderr."""
    err_console().print(message, style=style, markup=False, soft_wrap=True)


def progress(*extra_columns: object, redirect_stdout: bool = True) -> Progress:
    """A rich progress bar on stderr, disabled when stderr is not a terminal (logs, CI).
    ``redirect_stdout=False`` leaves stdout alone for stages that write data there while the
    bar is live (rich would otherwise route it to the stderr console)."""
    return Progress(
        TextColumn("[bold]{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        *extra_columns,  # type: ignore[arg-type]
        TimeElapsedColumn(),
        TimeRemainingColumn(),
        console=err_console(),
        disable=not sys.stderr.isatty(),
        transient=False,
        redirect_stdout=redirect_stdout,
    )
