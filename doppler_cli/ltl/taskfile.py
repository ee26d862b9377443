"""Task files: UTF-8 text, one formula per line.

``#`` starts a comment (full-line or trailing; ``#`` is not an LTL operator, so a line is
cut at its first ``#``), and blank lines are ignored.  Errors are :class:`LTLSyntaxError`
with ``path``, ``line`` and ``col`` (columns count characters of the original line), so
``str(err)`` reads ``tasks.txt:3:14: expected ')'``.  A file without any formula is an error.
"""

from __future__ import annotations

import os
import sys
from collections.abc import Collection, Iterable
from dataclasses import dataclass

from .syntax import Formula, LTLSyntaxError, parse

__all__ = ["Task", "format_tasks", "parse_tasks", "read_tasks"]


@dataclass(frozen=True)
class Task:
    """One formula of a task file: its 1-based ``line``, its ``text`` as written (comment
    and surrounding space removed) and the parsed ``formula``."""

    line: int
    text: str
    formula: Formula


def parse_tasks(
    text: str, path: str = "<string>", props: Collection[str] | None = None
) -> list[Task]:
    """Parse the content of a task file (see the module docstring)."""
    tasks: list[Task] = []
    for lineno, raw in enumerate(text.splitlines(), start=1):
        body = raw.split("#", 1)[0]
        if not body.strip():
            continue
        try:
            formula = parse(body, props)
        except LTLSyntaxError as err:
            raise LTLSyntaxError(err.message, err.col, line=lineno, path=path, text=raw) from None
        tasks.append(Task(line=lineno, text=body.strip(), formula=formula))
    if not tasks:
        raise LTLSyntaxError("task file has no formulas", path=path)
    return tasks


def read_tasks(path: str | os.PathLike[str], props: Collection[str] | None = None) -> list[Task]:
    """Read a task file (``'-'`` for stdin).  ``props`` restricts the proposition names."""
    name = os.fspath(path)
    if name == "-":
        data = sys.stdin.buffer.read() if hasattr(sys.stdin, "buffer") else sys.stdin.read()
        name = "<stdin>"
    else:
        with open(name, "rb") as fh:
            data = fh.read()
    if isinstance(data, bytes):
        try:
            text = data.decode("utf-8-sig")  # tolerate a BOM from Windows editors
        except UnicodeDecodeError as err:
            line = data[: err.start].count(b"\n") + 1
            raise LTLSyntaxError("not valid UTF-8", line=line, path=name) from None
    else:
        text = data
    return parse_tasks(text, name, props)


def format_tasks(
    formulas: Iterable[Formula | str], header_comment_lines: Iterable[str] = ()
) -> str:
    """A task file: ``# ``-prefixed header lines, then one canonical formula per line."""
    lines = []
    for h in header_comment_lines:
        for part in str(h).splitlines() or [""]:
            lines.append(f"# {part}".rstrip())
    lines.extend(str(parse(f)) for f in formulas)
    return "\n".join(lines) + "\n"
