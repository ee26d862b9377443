"""The dataset artifact (DESIGN §3.1): one reader/writer API over zarr and HDF5.

Layout: ``data/obs`` (T, obs_dim) float32, ``data/action`` (T, act_dim) float32,
``data/sim_state`` (T, ·) float64, ``meta/episode_ends`` (E,) int64 cumulative; optionally
``data/labels`` (T, P) uint8 and any other ``data/*`` / ``meta/*`` arrays. Text arrays
(``meta/task``, ``meta/formula``) are numpy ``str`` arrays in memory and UTF-8 fixed-width
bytes on disk (an array attribute ``encoding: utf-8`` marks them), which both backends store
natively. Root attrs are JSON: ``schema_version``, ``env_id``, ``env_spec``, ``collector``,
``provenance``, ``content_hash`` and, once labeled, ``propositions`` and ``regions``.
"""

from __future__ import annotations

import os
import re
from collections.abc import Iterable, Iterator, Mapping
from pathlib import Path
from typing import Any

import numpy as np

from doppler_cli.errors import InputError, WorkError

from .atomic import atomic_output, refuse_existing
from .hashing import content_hash_arrays, hash_array_into, is_text_array
from .jsonutil import to_jsonable
from .provenance import finalize

SCHEMA_VERSION = "doppler.dataset/1"
SUFFIXES = (".zarr", ".zarr.zip", ".h5", ".hdf5")
TEXT_ENCODING = "utf-8"
# ~1 MiB per chunk: large enough for fast sequential reads, small enough for random windows.
_CHUNK_BYTES = 1 << 20

# name -> (ndim, dtype, description) of the arrays every dataset has.
REQUIRED: dict[str, tuple[int, np.dtype, str]] = {
    "data/obs": (2, np.dtype(np.float32), "(T, obs_dim)"),
    "data/action": (2, np.dtype(np.float32), "(T, act_dim)"),
    "data/sim_state": (2, np.dtype(np.float64), "(T, state_dim)"),
    "meta/episode_ends": (1, np.dtype(np.int64), "(E,)"),
}
OPTIONAL: dict[str, tuple[int, np.dtype, str]] = {
    "data/labels": (2, np.dtype(np.uint8), "(T, P)"),
}
# Attrs that describe the file rather than its content (not compared as content by diff).
BOOKKEEPING_ATTRS = ("provenance", "content_hash")


def backend_of(path: str | os.PathLike[str]) -> str:
    """``"zarr"``, ``"zarr.zip"`` or ``"hdf5"`` from the suffix; InputError otherwise."""
    name = Path(path).name.lower()
    if name.endswith(".zarr.zip"):
        return "zarr.zip"
    if name.endswith(".zarr"):
        return "zarr"
    if name.endswith(".h5") or name.endswith(".hdf5"):
        return "hdf5"
    raise InputError(
        f"unsupported dataset suffix (supported: {', '.join(SUFFIXES)})", path=str(path)
    )


def is_dataset_path(path: str | os.PathLike[str]) -> bool:
    """True when the suffix names a dataset backend."""
    try:
        backend_of(path)
    except InputError:
        return False
    return True


def _unreadable(path: Path, exc: BaseException) -> InputError:
    detail = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
    return InputError(f"not a readable dataset ({type(exc).__name__}: {detail})", path=str(path))


class Dataset:
    """A read-only dataset. Arrays load lazily on first access and are cached.

    Use as a context manager (or call :meth:`close`) to release the file.
    """

    def __init__(self, path: Path, reader: Any) -> None:
        self.path = path
        self._reader = reader
        self._cache: dict[str, np.ndarray] = {}
        try:
            self._names = reader.names()
            self._attrs = reader.attrs()
            self._text = {
                n for n in self._names
                if reader.array_attrs(n).get("encoding") == TEXT_ENCODING
                and reader.dtype(n).kind == "S"
            }
        except Exception as exc:
            reader.close()
            raise _unreadable(path, exc) from exc

    # -- structure ---------------------------------------------------------------------------
    @property
    def arrays(self) -> list[str]:
        """Names of all arrays (``data/obs``, ``meta/episode_ends``, ...), sorted."""
        return list(self._names)

    @property
    def attrs(self) -> dict[str, Any]:
        """Root attributes (a copy; the dataset is read-only)."""
        return to_jsonable(self._attrs)

    def __contains__(self, name: object) -> bool:
        return name in self._names

    def _require(self, name: str) -> None:
        if name not in self._names:
            raise InputError(f"missing array {name}", path=str(self.path))

    def shape(self, name: str) -> tuple[int, ...]:
        """Shape of one array without reading it."""
        self._require(name)
        return self._reader.shape(name)

    def dtype(self, name: str) -> np.dtype:
        """In-memory dtype of one array without reading it (text arrays report ``<U0``)."""
        self._require(name)
        if name in self._text:
            return np.dtype("U")
        return self._reader.dtype(name)

    def is_text(self, name: str) -> bool:
        """True for text arrays (decoded to numpy ``str`` when read)."""
        return name in self._text

    def __getitem__(self, name: str) -> np.ndarray:
        """The whole array ``name`` as numpy (read once, then cached)."""
        if name in self._cache:
            return self._cache[name]
        self._require(name)
        try:
            arr = self._reader.read(name)
        except InputError:
            raise  # already one line naming the file (a damaged chunk)
        except Exception as exc:
            raise _unreadable(self.path, exc) from exc
        if name in self._text:
            arr = np.char.decode(arr, TEXT_ENCODING)
        arr.setflags(write=False)  # cached and shared: nobody may edit it in place
        self._cache[name] = arr
        return arr

    def load_all(self) -> dict[str, np.ndarray]:
        """Every array, as a dict of (writable) copies."""
        return {name: np.array(self[name]) for name in self._names}

    # -- episodes ----------------------------------------------------------------------------
    @property
    def episode_ends(self) -> np.ndarray:
        """``meta/episode_ends`` (E,) int64, cumulative."""
        return self["meta/episode_ends"]

    @property
    def n_steps(self) -> int:
        """T, the number of steps (rows of ``data/obs``)."""
        if "data/obs" in self._names:
            return self.shape("data/obs")[0]
        ends = self.episode_ends
        return int(ends[-1]) if len(ends) else 0

    @property
    def n_episodes(self) -> int:
        """E, the number of episodes."""
        return self.shape("meta/episode_ends")[0]

    def episode_slices(self) -> list[slice]:
        """One ``slice(start, end)`` per episode, in order."""
        ends = [int(e) for e in self.episode_ends]
        starts = [0] + ends[:-1]
        return [slice(s, e) for s, e in zip(starts, ends, strict=True)]

    # -- hashes ------------------------------------------------------------------------------
    def content_hash(self) -> str:
        """The content hash recomputed from the arrays (not the stored attr)."""
        import hashlib

        # Same as content_hash_arrays, but one array in memory at a time beyond the cache.
        h = hashlib.sha256()
        for name in sorted(self._names):
            cached = name in self._cache
            hash_array_into(h, name, self[name])
            if not cached:
                del self._cache[name]
        return "sha256:" + h.hexdigest()

    @property
    def stored_content_hash(self) -> str | None:
        """The ``content_hash`` attr as written (None when absent)."""
        value = self._attrs.get("content_hash")
        return value if isinstance(value, str) else None

    # -- lifetime ----------------------------------------------------------------------------
    def close(self) -> None:
        """Release the underlying file or store."""
        self._reader.close()

    def __enter__(self) -> Dataset:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __repr__(self) -> str:
        return f"Dataset({str(self.path)!r}, arrays={self._names})"


def open_dataset(path: str | os.PathLike[str]) -> Dataset:
    """Open a dataset read-only; the backend is chosen by suffix.

    Raises InputError for an unsupported suffix, a missing path, or a file that is not a
    readable dataset (truncated zip, garbage HDF5, ...). Does not validate: see
    :func:`validate`.
    """
    p = Path(path)
    backend = backend_of(p)
    if not p.exists():
        raise InputError("no such file or directory", path=str(p))
    try:
        if backend == "hdf5":
            from .hdf5_store import H5Reader

            reader: Any = H5Reader(p)
        else:
            from .zarr_store import ZarrReader

            reader = ZarrReader(p, is_zip=backend == "zarr.zip")
    except Exception as exc:
        raise _unreadable(p, exc) from exc
    return Dataset(p, reader)


# -- validation -------------------------------------------------------------------------------
def _check_layout(
    shapes: Mapping[str, tuple[tuple[int, ...], np.dtype]],
    attrs: Mapping[str, Any],
    get: Any,
    where: str,
) -> None:
    """Check the layout given array shapes/dtypes, attrs and a loader ``get(name)``."""

    def fail(msg: str) -> InputError:
        return InputError(msg, path=where)

    version = attrs.get("schema_version")
    if version is None:
        raise fail("schema_version: missing (not a doppler dataset?)")
    if version != SCHEMA_VERSION:
        raise fail(f"schema_version: unknown {version!r} (expected {SCHEMA_VERSION!r})")
    for name in REQUIRED:
        if name not in shapes:
            raise fail(f"{name}: missing required array")
    for name, (ndim, dtype, desc) in {**REQUIRED, **OPTIONAL}.items():
        if name not in shapes:
            continue
        shape, got = shapes[name]
        if len(shape) != ndim:
            raise fail(f"{name}: expected {ndim}-D {desc}, got shape {tuple(shape)}")
        if got != dtype:
            raise fail(f"{name}: expected dtype {dtype}, got {got}")
    T = shapes["data/obs"][0][0]
    for name, (shape, _) in sorted(shapes.items()):
        if name.startswith("data/") and (len(shape) == 0 or shape[0] != T):
            rows = shape[0] if shape else "no"
            raise fail(f"{name}: has {rows} rows but data/obs has {T} (T mismatch)")
    ends = np.asarray(get("meta/episode_ends"))
    if ends.size == 0:
        raise fail("meta/episode_ends: is empty (a dataset needs at least one episode)")
    if ends[0] <= 0:
        raise fail(f"meta/episode_ends: must be positive (first value is {int(ends[0])})")
    steps = np.diff(ends)
    if np.any(steps <= 0):
        i = int(np.argmax(steps <= 0)) + 1
        raise fail(
            f"meta/episode_ends: not strictly increasing at index {i} "
            f"({int(ends[i])} after {int(ends[i - 1])})"
        )
    if int(ends[-1]) != T:
        raise fail(f"meta/episode_ends: last value {int(ends[-1])} != T = {T} (rows of data/obs)")
    props = attrs.get("propositions")
    if "data/labels" in shapes:
        if not isinstance(props, list):
            raise fail("propositions: attr missing or not a list (required with data/labels)")
        shape = shapes["data/labels"][0]
        if tuple(shape) != (T, len(props)):
            raise fail(
                f"data/labels: shape {tuple(shape)} but expected (T, len(propositions)) = "
                f"({T}, {len(props)})"
            )


def validate(ds: Dataset, *, check_hash: bool = True) -> None:
    """Raise InputError (naming the file and the field) if ``ds`` breaks the layout.

    Checks schema_version, required arrays with their ndim and dtype, T agreement across
    ``data/*``, episode_ends (non-empty, positive, strictly increasing, last == T), labels
    against ``propositions``, and (with ``check_hash``) that the stored content_hash matches
    the arrays, which catches hand-edited or damaged files.
    """
    where = str(ds.path)
    shapes = {n: (ds.shape(n), ds.dtype(n)) for n in ds.arrays}
    _check_layout(shapes, ds.attrs, ds.__getitem__, where)
    if check_hash:
        stored = ds.stored_content_hash
        if stored is None:
            raise InputError("content_hash: missing", path=where)
        actual = ds.content_hash()
        if actual != stored:
            raise InputError(
                f"content_hash: stored {stored} does not match the arrays ({actual}); "
                "edited by hand or damaged?",
                path=where,
            )


# -- writing ----------------------------------------------------------------------------------
def _chunk_shape(shape: tuple[int, ...], itemsize: int, chunk_rows: int | None) -> tuple[int, ...]:
    if not shape:
        return ()
    rest = [max(1, n) for n in shape[1:]]
    if chunk_rows is None:
        row_bytes = max(1, itemsize * int(np.prod(rest, dtype=np.int64)))
        chunk_rows = max(1, _CHUNK_BYTES // row_bytes)
    rows = max(1, min(int(chunk_rows), shape[0]))
    return (rows, *rest)


def _prepare(
    arrays: Mapping[str, Any],
) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray], dict[str, dict[str, Any]]]:
    """(canonical in-memory arrays, on-disk arrays, per-array attrs) for writing."""
    mem: dict[str, np.ndarray] = {}
    disk: dict[str, np.ndarray] = {}
    array_attrs: dict[str, dict[str, Any]] = {}
    for name, value in arrays.items():
        if not re.fullmatch(r"[A-Za-z0-9_.\-]+(/[A-Za-z0-9_.\-]+)*", name):
            raise WorkError(f"invalid array name {name!r}")
        arr = np.asarray(value)
        if is_text_array(arr):
            text = np.asarray(arr, dtype=str)
            encoded = np.array([s.encode(TEXT_ENCODING) for s in text.flat], dtype=bytes)
            width = max(1, encoded.dtype.itemsize)
            mem[name] = text
            disk[name] = encoded.astype(f"S{width}").reshape(text.shape)
            array_attrs[name] = {"encoding": TEXT_ENCODING}
        elif arr.dtype.kind == "O":
            raise WorkError(f"{name}: object arrays cannot be stored (only numbers or strings)")
        else:
            arr = np.ascontiguousarray(arr)
            mem[name] = arr
            disk[name] = arr
    return mem, disk, array_attrs


def write_dataset(
    path: str | os.PathLike[str],
    arrays: Mapping[str, Any],
    attrs: Mapping[str, Any],
    *,
    force: bool = False,
    chunk_rows: int | None = None,
    check: bool = True,
) -> str:
    """Write a dataset atomically to ``path`` (backend by suffix) and return its content hash.

    ``attrs`` are the root attrs (JSON-serializable); ``schema_version`` defaults to the
    current one, ``content_hash`` is computed and set, and a ``provenance`` dict gets the same
    hash. ``chunk_rows`` sets rows per chunk (default: about 1 MiB per chunk). With ``check``
    the layout is validated before anything is written (a WorkError: the stage produced a
    bad dataset). An existing ``path`` is refused unless ``force``.
    """
    out = Path(path)
    backend = backend_of(out)
    refuse_existing(out, force)
    mem, disk, array_attrs = _prepare(arrays)
    digest = content_hash_arrays(mem)
    root = to_jsonable(dict(attrs))
    root.setdefault("schema_version", SCHEMA_VERSION)
    root["content_hash"] = digest
    if isinstance(root.get("provenance"), dict):
        root["provenance"] = finalize(root["provenance"], digest)
    if check:
        shapes = {n: (a.shape, a.dtype if n not in array_attrs else np.dtype("<U1"))
                  for n, a in mem.items()}
        try:
            _check_layout(shapes, root, mem.__getitem__, str(out))
        except InputError as exc:
            raise WorkError(f"refusing to write an invalid dataset: {exc}") from exc
    chunks = {n: _chunk_shape(a.shape, a.dtype.itemsize, chunk_rows) for n, a in disk.items()}
    with atomic_output(out, force=force, is_dir=backend == "zarr") as tmp:
        if backend == "hdf5":
            from .hdf5_store import write_h5

            write_h5(tmp, disk, array_attrs, root, chunks)
        else:
            from .zarr_store import write_zarr

            write_zarr(tmp, disk, array_attrs, root, chunks, is_zip=backend == "zarr.zip")
    return digest


def add_arrays(
    path: str | os.PathLike[str],
    arrays: Mapping[str, Any],
    attrs_update: Mapping[str, Any] | None = None,
    *,
    force: bool = False,
) -> str:
    """Add arrays (and update attrs) of an existing dataset in place, atomically.

    Used by ``doppler label``. A complete new copy is written beside the dataset and swapped
    in, so a failure leaves the old dataset intact. An array that already exists is refused
    unless ``force``. A new ``provenance`` in ``attrs_update`` keeps the old one under
    ``previous``, so the history (collect, then label) stays visible. Returns the new hash.
    """
    p = Path(path)
    with open_dataset(p) as ds:
        validate(ds)
        clash = sorted(set(arrays) & set(ds.arrays))
        if clash and not force:
            raise InputError(
                f"{', '.join(clash)}: already in the dataset (use --force to overwrite)",
                path=str(p),
            )
        merged = ds.load_all()
        attrs = ds.attrs
    merged.update(arrays)
    update = dict(attrs_update or {})
    if isinstance(update.get("provenance"), dict) and isinstance(attrs.get("provenance"), dict):
        update["provenance"] = {**update["provenance"], "previous": attrs["provenance"]}
    attrs.update(update)
    return write_dataset(p, merged, attrs, force=True)


def concat_datasets(paths: Iterable[str | os.PathLike[str]]) -> dict[str, np.ndarray]:
    """Read several datasets (shard parts, in the given order) as one dict of arrays.

    All parts must hold the same arrays with the same trailing shapes and dtypes;
    ``meta/episode_ends`` is re-offset so it stays cumulative. Each part is validated.
    """
    parts = [Path(p) for p in paths]
    if not parts:
        raise InputError("no dataset parts given")
    pieces: dict[str, list[np.ndarray]] = {}
    names: list[str] | None = None
    offset = 0
    for part in parts:
        with open_dataset(part) as ds:
            validate(ds)
            if names is None:
                names = ds.arrays
            elif ds.arrays != names:
                raise InputError(
                    f"holds arrays {ds.arrays}, but {parts[0]} holds {names}", path=str(part)
                )
            for name in names:
                arr = np.array(ds[name])
                first = pieces.get(name)
                if first and (first[0].shape[1:] != arr.shape[1:]
                              or first[0].dtype.kind != arr.dtype.kind
                              or (arr.dtype.kind != "U" and first[0].dtype != arr.dtype)):
                    raise InputError(
                        f"{name}: shape {arr.shape} {arr.dtype} does not match "
                        f"{first[0].shape} {first[0].dtype} of {parts[0]}",
                        path=str(part),
                    )
                if name == "meta/episode_ends":
                    arr = arr + offset
                pieces.setdefault(name, []).append(arr)
            offset += ds.n_steps
    return {name: np.concatenate(chunks, axis=0) for name, chunks in pieces.items()}


_PART = re.compile(r"^part-(\d+)-of-(\d+)(\..+)$")


def part_name(index: int, count: int, suffix: str = ".zarr") -> str:
    """The file name of shard ``index`` of ``count``: ``part-0000-of-0004.zarr``."""
    if not 0 <= index < count:
        raise InputError(f"shard {index}/{count}: index must be in [0, {count})")
    return f"part-{index:04d}-of-{count:04d}{suffix}"


def find_parts(directory: str | os.PathLike[str]) -> list[Path]:
    """The complete, ordered list of ``part-IIII-of-NNNN.*`` artifacts in ``directory``.

    InputError when none are there, the counts disagree, or some parts are missing (a shard
    job that has not finished or failed).
    """
    d = Path(directory)
    found: dict[int, Path] = {}
    counts: set[int] = set()
    if not d.is_dir():
        raise InputError("not a directory of part artifacts", path=str(d))
    for entry in sorted(d.iterdir()):
        m = _PART.match(entry.name)
        if m:
            found[int(m.group(1))] = entry
            counts.add(int(m.group(2)))
    if not found:
        raise InputError("no part-IIII-of-NNNN artifacts here", path=str(d))
    if len(counts) != 1:
        raise InputError(f"parts disagree on the shard count: {sorted(counts)}", path=str(d))
    (n,) = counts
    missing = [i for i in range(n) if i not in found]
    if missing:
        raise InputError(f"missing parts {missing} of {n}", path=str(d))
    return [found[i] for i in range(n)]


def iter_episodes(ds: Dataset, names: Iterable[str] = ("data/obs",)) -> Iterator[dict]:
    """Yield one dict ``name -> array slice`` per episode."""
    arrays = {n: ds[n] for n in names}
    for sl in ds.episode_slices():
        yield {n: a[sl] for n, a in arrays.items()}
