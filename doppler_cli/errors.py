"""Errors the CLI maps to exit codes: InputError -> 2 (bad usage or input), WorkError -> 1."""

from __future__ import annotations


class DopplerError(Exception):
    """Base class; ``exit_code`` is what the CLI exits with."""

    exit_code = 1


class InputError(DopplerError):
    """Bad input or usage. Printed as one line ``path:line:col: message``; exit code 2."""

    exit_code = 2

    def __init__(
        self,
        message: str,
        *,
        path: str | None = None,
        line: int | None = None,
        col: int | None = None,
    ) -> None:
        super().__init__(message)
        self.message = message
        self.path = path
        self.line = line
        self.col = col

    def __str__(self) -> str:
        where = [str(p) for p in (self.path, self.line, self.col) if p is not None]
        return ":".join(where + [" " + self.message]) if where else self.message


class WorkError(DopplerError):
    """The work itself failed (exit code 1)."""

    exit_code = 1
