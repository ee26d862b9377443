"""Atomic outputs: write to a temporary sibling, rename into place on success.

A stage that fails (or is killed) never leaves a partial artifact at its output path, and an
existing output is refused unless ``--force``.
"""

from __future__ import annotations

import os
import secrets
import shutil
import sys
from collections.abc import Iterable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from doppler_cli.errors import InputError, WorkError

from .jsonutil import pretty_json

STDIO = "-"


def _remove(path: Path) -> None:
    """Remove a file, link or directory tree if it exists (best effort)."""
    try:
        if path.is_dir() and not path.is_symlink():
            shutil.rmtree(path, ignore_errors=True)
        elif os.path.lexists(path):
            path.unlink()
    except OSError:
        pass


def _sibling(path: Path, tag: str) -> Path:
    """A hidden, unique name beside ``path`` (same directory, so rename is atomic)."""
    return path.with_name(f".{path.name}.{tag}-{secrets.token_hex(4)}")


def refuse_existing(path: str | os.PathLike[str], force: bool) -> None:
    """Raise InputError if ``path`` exists and ``force`` is false."""
    p = Path(path)
    if not force and os.path.lexists(p):
        raise InputError("exists (use --force to overwrite)", path=str(p))


def _fsync_file(path: Path) -> None:
    # Data must be on disk before the rename publishes it, or a crash can leave an empty file.
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def _publish(tmp: Path, path: Path, force: bool) -> None:
    """Move ``tmp`` to ``path``; with force, replace what is there without a partial moment."""
    if os.path.lexists(path):
        if not force:
            raise InputError("exists (use --force to overwrite)", path=str(path))
        if (path.is_dir() and not path.is_symlink()) or tmp.is_dir():
            # rename(2) cannot replace a non-empty directory: move the old one aside first, so
            # `path` holds either the complete old output or the complete new one.
            old = _sibling(path, "old")
            os.replace(path, old)
            try:
                os.replace(tmp, path)
            except BaseException:
                os.replace(old, path)
                raise
            _remove(old)
            return
    os.replace(tmp, path)


@contextmanager
def atomic_output(
    path: str | os.PathLike[str], force: bool = False, is_dir: bool = False
) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; rename it to ``path`` when the block succeeds.

    The temporary is ``.<name>.tmp-<random>`` in the same directory (created if needed). With
    ``is_dir`` the temporary directory is created for the caller; otherwise the caller creates
    the file. If the block raises (including KeyboardInterrupt), the temporary is removed and an
    existing output is left untouched. An existing output is refused up front (before any work)
    with InputError unless ``force``.
    """
    out = Path(path)
    if str(path) == STDIO:
        raise InputError("'-' (stdout) is not a valid output here", path=STDIO)
    refuse_existing(out, force)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = _sibling(out, "tmp")
    if is_dir:
        tmp.mkdir()
    try:
        yield tmp
        if not os.path.lexists(tmp):
            raise WorkError(f"{out}: nothing was written")
        if tmp.is_file():
            _fsync_file(tmp)
        _publish(tmp, out, force)
    except BaseException:
        _remove(tmp)
        raise


def atomic_write_text(path: str | os.PathLike[str], text: str, force: bool = False) -> None:
    """Write ``text`` (UTF-8) atomically to ``path``; ``-`` writes it to stdout."""
    if str(path) == STDIO:
        sys.stdout.write(text)
        sys.stdout.flush()
        return
    with atomic_output(path, force=force) as tmp:
        tmp.write_text(text, encoding="utf-8")


def atomic_write_json(path: str | os.PathLike[str], obj: Any, force: bool = False) -> None:
    """Write ``obj`` as deterministic JSON (sorted keys, indent 2, trailing newline)."""
    atomic_write_text(path, pretty_json(obj), force=force)


def check_not_input(
    output: str | os.PathLike[str], inputs: Iterable[str | os.PathLike[str]]
) -> None:
    """Refuse (InputError) an output path that names one of the inputs.

    Stages must not modify their inputs (``label`` is the one exception and does not call
    this). Paths are compared after resolving links, so ``./a.zarr`` and ``a.zarr`` match.
    """
    if str(output) == STDIO:
        return
    out = Path(output)
    out_real = os.path.realpath(out)
    for inp in inputs:
        if str(inp) == STDIO:
            continue
        same = os.path.realpath(inp) == out_real
        if not same and out.exists() and Path(inp).exists():
            try:
                same = os.path.samefile(out, inp)
            except OSError:
                same = False
        if same:
            raise InputError(f"is also an input ({inp}); refusing to overwrite it", path=str(out))
