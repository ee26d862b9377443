"""Atomic outputs: write to a temporary sibling, rename into place on success.

A stage that fails (or is killed) never leaves a partial artifact at its output path, and an
existing output is refused unless ``--force``.

Temporaries are named ``.<name>.tmp-<host>-<pid>-<random>`` (``<host>`` a short hash of the
host name): a process killed outright (``kill -9``) cannot remove its own, so each new write
of an output first removes the temporaries of that output whose process is gone -- only
those made on this host by a pid that no longer exists, never a live process's (nor one of
another host, whose processes cannot be seen from here).

Failures of the environment (permission denied, no space left, a parent that is a regular
file) are reported as :class:`WorkError` ``cannot write <output>: <reason>``, naming the
output rather than its hidden temporary.
"""

from __future__ import annotations

import errno
import hashlib
import os
import re
import secrets
import shutil
import socket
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


def _host_tag() -> str:
    return hashlib.sha256(socket.gethostname().encode("utf-8")).hexdigest()[:6]


def _sibling(path: Path, tag: str) -> Path:
    """A hidden, unique name beside ``path`` (same directory, so rename is atomic) that
    names this host and process, so a later write can tell a dead writer's leftovers."""
    return path.with_name(f".{path.name}.{tag}-{_host_tag()}-{os.getpid()}-"
                          f"{secrets.token_hex(4)}")


def _pid_alive(pid: int) -> bool:
    if pid == os.getpid():
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except OSError:
        return True  # exists but is not ours to signal (EPERM): alive
    return True


def _stale_siblings(path: Path) -> list[tuple[str, bool, Path]]:
    """``(tag, derived, entry)`` for the temporaries of ``path`` left by dead processes of
    this host (``tmp``: a write in progress; ``old``: a replaced output being moved aside;
    ``derived``: a name built on one of those, such as a zip's staging directory)."""
    pattern = re.compile(
        rf"\.{re.escape(path.name)}\.(tmp|old)-([0-9a-f]{{6}})-(\d+)-[0-9a-f]{{8}}(\..*)?")
    try:
        entries = sorted(path.parent.iterdir())
    except OSError:
        return []
    host = _host_tag()
    stale = []
    for entry in entries:
        m = pattern.fullmatch(entry.name)
        if m and m.group(2) == host and not _pid_alive(int(m.group(3))):
            stale.append((m.group(1), m.group(4) is not None, entry))
    return stale


def remove_stale_temporaries(path: str | os.PathLike[str]) -> list[Path]:
    """Remove the temporaries a killed writer of ``path`` left beside it; return them.

    A dead writer's ``old`` copy (an output moved aside during a ``--force`` replace) is put
    back when ``path`` itself is missing -- the kill came between the two renames -- and
    removed otherwise.
    """
    out = Path(path)
    removed = []
    for tag, derived, entry in _stale_siblings(out):
        if tag == "old" and not derived and not os.path.lexists(out):
            try:
                os.replace(entry, out)
                continue
            except OSError:
                pass
        _remove(entry)
        removed.append(entry)
    return removed


def _env_error(out: Path, exc: OSError) -> WorkError:
    """``cannot write <out>: <reason>`` for an OSError met while writing ``out``."""
    reason = exc.strerror or (errno.errorcode.get(exc.errno or 0) if exc.errno else None)
    reason = reason or str(exc) or type(exc).__name__
    if isinstance(exc, (NotADirectoryError, FileExistsError)) and not os.path.isdir(out.parent):
        reason = f"{reason} (a parent of it is not a directory)"
    return WorkError(f"cannot write {out}: {reason}")


def output_of_temporary(name: str) -> str:
    """The output a temporary path (``dir/.NAME.tmp-...``) belongs to (``dir/NAME``); other
    paths are returned as they are. Messages name outputs, never hidden temporaries."""
    head, _, base = name.rpartition(os.sep)
    m = re.match(r"\.(.+?)\.(?:tmp|old|stage)-[0-9a-f]", base)
    if not m:
        return name
    return f"{head}{os.sep}{m.group(1)}" if head else m.group(1)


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
    remove_stale_temporaries(out)
    refuse_existing(out, force)
    tmp = _sibling(out, "tmp")
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
        if is_dir:
            tmp.mkdir()
    except OSError as exc:
        raise _env_error(out, exc) from exc
    try:
        yield tmp
        if not os.path.lexists(tmp):
            raise WorkError(f"{out}: nothing was written")
        if tmp.is_file():
            _fsync_file(tmp)
        _publish(tmp, out, force)
    except OSError as exc:
        _remove(tmp)
        if _about_output(exc, tmp, out):
            raise _env_error(out, exc) from exc
        raise
    except BaseException:
        _remove(tmp)
        raise


def _about_output(exc: OSError, tmp: Path, out: Path) -> bool:
    """Whether an OSError met inside :func:`atomic_output` concerns the output being written
    (no file named, or the temporary, something in it, or the output itself) rather than
    some other file the block touched (an input, say)."""
    if isinstance(exc, BrokenPipeError):
        return False
    names = [n for n in (exc.filename, exc.filename2) if n is not None]
    if not names:
        return True
    for n in names:
        text = os.fsdecode(n) if isinstance(n, (bytes, os.PathLike)) else str(n)
        for mine in (str(tmp), str(out)):
            if text == mine or text.startswith(mine + os.sep) or text.startswith(mine + "."):
                return True
    return False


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
