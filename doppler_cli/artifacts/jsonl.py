"""JSON-lines streams (plan streams, summaries): one JSON object per line.

A stream written by a stage starts with a provenance header record ``{"provenance": {...}}``;
readers that want only the data skip it (``skip_provenance=True``).
"""

from __future__ import annotations

import json
import os
import sys
from collections.abc import Iterable, Iterator, Mapping
from pathlib import Path
from typing import IO, Any

from doppler_cli.errors import InputError

from .atomic import STDIO, atomic_output
from .jsonutil import to_jsonable

PROVENANCE_KEY = "provenance"


def dumps_record(record: Mapping[str, Any]) -> str:
    """One record as a single JSON line (no newline); numpy values become lists/scalars.

    Keys keep the caller's order (readable streams); floats print with ``repr`` precision.
    """
    return json.dumps(to_jsonable(record), ensure_ascii=False, separators=(",", ":"))


def provenance_record(provenance: Mapping[str, Any]) -> dict[str, Any]:
    """The header record that carries a stream's provenance."""
    return {PROVENANCE_KEY: dict(provenance)}


def is_provenance_record(record: Mapping[str, Any]) -> bool:
    """True for a provenance header record (its only key is ``provenance``)."""
    return set(record) == {PROVENANCE_KEY} and isinstance(record[PROVENANCE_KEY], Mapping)


def _write_lines(f: IO[str], records: Iterable[Mapping[str, Any]], flush: bool) -> int:
    n = 0
    for rec in records:
        f.write(dumps_record(rec) + "\n")
        n += 1
        if flush:
            # Downstream stages in a pipe (plan | rollout) start on each record as it comes.
            f.flush()
    return n


def write_jsonl(
    path: str | os.PathLike[str],
    records: Iterable[Mapping[str, Any]],
    first: Mapping[str, Any] | None = None,
    *,
    force: bool = False,
) -> int:
    """Write ``records`` (any iterable, consumed lazily) as JSON lines; return how many.

    ``first`` (normally :func:`provenance_record`) is written before them. ``-`` streams to
    stdout, flushing each line; a file is written atomically (nothing appears at ``path``
    unless every record was written). The count excludes ``first``.
    """
    head = [first] if first is not None else []
    if str(path) == STDIO:
        _write_lines(sys.stdout, head, flush=True)
        return _write_lines(sys.stdout, records, flush=True)
    with atomic_output(path, force=force) as tmp, open(tmp, "w", encoding="utf-8") as f:
        _write_lines(f, head, flush=False)
        return _write_lines(f, records, flush=False)


def read_jsonl(
    path: str | os.PathLike[str], *, skip_provenance: bool = False
) -> Iterator[tuple[int, dict[str, Any]]]:
    """Yield ``(line_no, record)`` for each non-blank line (1-based numbers); ``-`` is stdin.

    A line that is not JSON, or not a JSON object, raises InputError ``file:line: ...``.
    """
    name = "<stdin>" if str(path) == STDIO else str(path)
    if str(path) == STDIO:
        yield from _parse(sys.stdin, name, skip_provenance)
        return
    p = Path(path)
    if not p.is_file():
        raise InputError("no such file" if not p.exists() else "not a file", path=name)
    with open(p, encoding="utf-8") as f:
        yield from _parse(f, name, skip_provenance)


def _parse(
    f: Iterable[str], name: str, skip_provenance: bool
) -> Iterator[tuple[int, dict[str, Any]]]:
    line_no = 0
    try:
        for line_no, line in enumerate(f, start=1):
            if not line.strip():
                continue
            try:
                rec = json.loads(line)
            except json.JSONDecodeError as exc:
                raise InputError(
                    f"invalid JSON ({exc.msg} at column {exc.colno})", path=name, line=line_no
                ) from None
            if not isinstance(rec, dict):
                raise InputError(
                    f"expected a JSON object, got {type(rec).__name__}", path=name, line=line_no
                )
            if skip_provenance and is_provenance_record(rec):
                continue
            yield line_no, rec
    except UnicodeDecodeError as exc:
        raise InputError(f"not UTF-8 text ({exc.reason})", path=name, line=line_no + 1) from None
