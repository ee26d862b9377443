"""The plan stream a rollout reads: its records, checked, in stream order.

A stream is one method, one set of models and one planner configuration
(:func:`.rollout.check_consistent`), with formulas over the env's propositions and no episode
twice. Bad input must mean nothing run, nothing printed and nothing written, so the whole
stream is checked before any episode runs whenever that costs nothing: files (and stdin
redirected from a file) are read and checked at once. A pipe (``plan | rollout``) is read as
it comes, so the rollout overlaps the planner; its records are checked as they arrive and
:attr:`PlanStream.complete` says when all have been, which the rollout stage waits for before
it reports any result.
"""

from __future__ import annotations

import io
import os
import stat
import sys
from collections.abc import Iterable, Iterator, Sequence
from typing import Any

from doppler_cli.errors import InputError

from .records import PlanRecord
from .rollout import check_consistent

__all__ = ["PlanStream", "is_seekable_input"]


def is_seekable_input(path: str) -> bool:
    """Whether ``path`` ('-': stdin) is read whole at no cost: a regular file, or an in-memory
    stdin (tests); not a pipe, FIFO, socket or terminal."""
    if path != "-":
        try:
            return stat.S_ISREG(os.stat(path).st_mode)
        except OSError:
            return True  # read_jsonl names the missing file
    try:
        fd = sys.stdin.fileno()
    except (AttributeError, ValueError, io.UnsupportedOperation):
        return True
    try:
        return stat.S_ISREG(os.fstat(fd).st_mode)
    except OSError:
        return False


def _read(paths: Sequence[str]) -> Iterator[tuple[PlanRecord, str, int]]:
    """(record, file, line) of every record, each one validated on its own."""
    from doppler_cli.artifacts import read_jsonl

    from .records import parse_record

    for path in paths:
        where = "<stdin>" if path == "-" else path
        for line, raw in read_jsonl(path, skip_provenance=True):
            yield parse_record(raw, where=where, line=line), where, line


def _props_of(formula: Any) -> set[str]:
    from doppler_cli.ltl import propositions_of

    return set(propositions_of(formula))


class PlanStream:
    """The records of ``paths`` ('-': stdin). Opening reads the first record (it fixes the
    env, method and models); :meth:`select` yields the records of a shard, checked."""

    def __init__(self, paths: Sequence[str]) -> None:
        self.paths = list(paths) or ["-"]
        if self.paths.count("-") > 1:
            raise InputError("'-' (stdin) given more than once")
        self.names = ", ".join("<stdin>" if p == "-" else p for p in self.paths)
        self.whole = all(is_seekable_input(p) for p in self.paths)
        self._rest = _read(self.paths)
        try:
            self.first, self.where, self.line = next(self._rest)
        except StopIteration:
            raise InputError("empty plan stream: no plan records", path=self.names) from None
        self.complete = False
        self.total: int | None = None  # records selected, once known

    def check_first(self, propositions: Sequence[str]) -> None:
        """The first record's formula must use the env's propositions only."""
        self._check_props(self.first, propositions, self.where, self.line)

    def _check_props(self, rec: PlanRecord, propositions: Sequence[str], where: str,
                     line: int) -> None:
        bad = sorted(_props_of(rec.formula) - set(propositions))
        if bad:
            raise InputError(f"formula uses {', '.join(bad)}, which env {self.first.env} "
                             "lacks", path=where, line=line)

    def select(self, *, propositions: Sequence[str], batch: int,
               shard: tuple[int, int] | None) -> Iterable[PlanRecord]:
        """The records to run: all, or shard (I, N)'s chunks I, I+N, ... of ``batch``
        consecutive records (so every chunk holds the episodes it holds unsharded and gives
        the same results). Read and checked now when the stream is whole (files); else a
        lazy iterator that checks each record as it arrives."""
        records = self._checked(propositions, batch, shard)
        if self.whole:
            kept = list(records)
            self.total = len(kept)
            return kept
        return records

    def _checked(self, propositions: Sequence[str], batch: int,
                 shard: tuple[int, int] | None) -> Iterator[PlanRecord]:
        seen: set[str] = set()
        n = 0
        for rec, where, line in self._all():
            if n:
                check_consistent(self.first, rec, where, line)
                self._check_props(rec, propositions, where, line)
            if rec.key in seen:
                raise InputError(f"episode {rec.key} appears twice in the plan stream",
                                 path=where, line=line)
            seen.add(rec.key)
            if shard is None or (n // batch) % shard[1] == shard[0]:
                yield rec
            n += 1
        if shard is not None and n <= shard[0] * batch:
            raise InputError(f"empty shard: the stream's {n} records make "
                             f"{-(-n // batch)} chunk(s) of {batch}, none for shard "
                             f"{shard[0]}/{shard[1]}", path=self.names)
        self.complete = True

    def _all(self) -> Iterator[tuple[PlanRecord, str, int]]:
        yield self.first, self.where, self.line
        yield from self._rest
