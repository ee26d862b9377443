"""Zarr backend of the dataset layout: a ``.zarr`` directory or a ``.zarr.zip`` archive.

Written in zarr format 2 (zarr-python 3 writes it natively), because the Diffusion Policy
ReplayBuffer and other zarr-python 2 readers cannot open format 3; reading accepts both.
Archives are built as a directory store and then zipped here with fixed timestamps and sorted
entries: zarr's ZipStore cannot rewrite an entry (metadata updated twice becomes a duplicate
zip member), and our own zip makes identical content give identical bytes.

Blosc chunks are checked before zarr decodes them: the blosc decoder trusts the sizes in a
chunk's 16-byte header and reads past the end of a truncated buffer (a segfault, not an
error), so a chunk whose length is not the header's compressed size ``cbytes`` (or whose
uncompressed size ``nbytes`` is not the chunk's) is refused with an InputError naming the
array and the chunk file.
"""

from __future__ import annotations

import itertools
import math
import os
import shutil
import tempfile
import zipfile
from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import Any

import numpy as np
import zarr
import zarr.storage

from doppler_cli.errors import InputError

ZARR_FORMAT = 2
_ZIP_TIME = (1980, 1, 1, 0, 0, 0)
_BLOSC_HEADER = 16  # version, versionlz, flags, typesize, nbytes, blocksize, cbytes (LE u32)


def _blosc_layout(arr: Any) -> tuple[bool, int | None]:
    """(chunks are blosc-compressed, their uncompressed size in bytes when known).

    The size is known when blosc is the only codec on the raw chunk bytes (zarr 2 with no
    filters, or zarr 3 ``bytes`` + ``blosc``); sharded or otherwise layered arrays report
    False (their inner chunks are not files of their own).
    """
    meta = arr.metadata
    chunk_bytes = math.prod(int(n) for n in arr.chunks) * np.dtype(arr.dtype).itemsize
    if getattr(meta, "zarr_format", None) == 2:
        compressor = getattr(meta, "compressor", None)
        if getattr(compressor, "codec_id", None) != "blosc":
            return False, None
        return True, (chunk_bytes if not meta.filters else None)
    codecs = list(getattr(meta, "codecs", ()))
    names = [type(c).__name__ for c in codecs]
    if not names or names[-1] != "BloscCodec" or "ShardingCodec" in names:
        return False, None
    return True, (chunk_bytes if names == ["BytesCodec", "BloscCodec"] else None)


def _chunk_keys(arr: Any) -> Iterator[str]:
    """The store keys (relative to the array) of every chunk of ``arr``."""
    grid = [range(math.ceil(int(s) / int(c))) for s, c in zip(arr.shape, arr.chunks, strict=True)]
    for coords in itertools.product(*grid):
        yield arr.metadata.encode_chunk_key(coords)


def check_blosc_header(head: bytes, size: int, expected_nbytes: int | None) -> str | None:
    """Why a blosc chunk of ``size`` bytes starting with ``head`` is damaged, else None."""
    if size < _BLOSC_HEADER:
        return f"{size} bytes, shorter than a blosc header"
    nbytes = int.from_bytes(head[4:8], "little")
    cbytes = int.from_bytes(head[12:16], "little")
    if cbytes != size:
        return f"{size} bytes, but its blosc header says {cbytes}: truncated or damaged"
    if expected_nbytes is not None and nbytes != expected_nbytes:
        return (f"its blosc header says {nbytes} bytes uncompressed, but a chunk holds "
                f"{expected_nbytes}: damaged")
    return None


class ZarrReader:
    """Read-only access to the arrays and attrs of a zarr group (directory or zip)."""

    def __init__(self, path: Path, *, is_zip: bool) -> None:
        self.path = path
        if is_zip:
            # Open the zip eagerly so a truncated archive (its central directory is at the end)
            # fails here, not at the first read. Member CRCs are checked as chunks are read.
            self._zip: zipfile.ZipFile | None = zipfile.ZipFile(path)
            self._store: Any = zarr.storage.ZipStore(path, mode="r")
        else:
            self._zip = None
            self._store = zarr.storage.LocalStore(path, read_only=True)
        self._group = zarr.open_group(self._store, mode="r")
        self._arrays: dict[str, Any] = {
            name: node
            for name, node in self._group.members(max_depth=None)
            if isinstance(node, zarr.Array)
        }

    def names(self) -> list[str]:
        """All array paths (``data/obs``), sorted."""
        return sorted(self._arrays)

    def shape(self, name: str) -> tuple[int, ...]:
        """Stored shape of one array."""
        return tuple(int(n) for n in self._arrays[name].shape)

    def dtype(self, name: str) -> np.dtype:
        """Stored numpy dtype of one array."""
        return np.dtype(self._arrays[name].dtype)

    def array_attrs(self, name: str) -> dict[str, Any]:
        """Attributes of one array."""
        return dict(self._arrays[name].attrs)

    def _raw_head(self, key: str) -> tuple[bytes, int] | None:
        """(first bytes, size) of the stored object ``key``, None when it is absent."""
        if self._zip is not None:
            try:
                info = self._zip.getinfo(key)
            except KeyError:
                return None
            with self._zip.open(info) as f:
                return f.read(_BLOSC_HEADER), info.file_size
        file = self.path / key
        try:
            with open(file, "rb") as f:
                return f.read(_BLOSC_HEADER), os.fstat(f.fileno()).st_size
        except FileNotFoundError:
            return None  # a chunk never written reads as the fill value

    def check_chunks(self, name: str) -> None:
        """Refuse (InputError naming the array and chunk file) a damaged blosc chunk of
        ``name`` before the decoder sees it."""
        arr = self._arrays[name]
        is_blosc, nbytes = _blosc_layout(arr)
        if not is_blosc:
            return
        for key in _chunk_keys(arr):
            member = f"{arr.path}/{key}" if arr.path else key
            raw = self._raw_head(member)
            if raw is None:
                continue
            why = check_blosc_header(raw[0], raw[1], nbytes)
            if why is not None:
                raise InputError(f"not a readable dataset: array {name}: damaged chunk file "
                                 f"{member} ({why})", path=str(self.path))

    def read(self, name: str) -> np.ndarray:
        """The whole array as numpy (its chunks checked first, see :meth:`check_chunks`)."""
        self.check_chunks(name)
        return np.asarray(self._arrays[name][...])

    def attrs(self) -> dict[str, Any]:
        """Root attributes (plain JSON)."""
        return dict(self._group.attrs.asdict())

    def close(self) -> None:
        """Release the store (the zip file handle)."""
        close = getattr(self._store, "close", None)
        if callable(close):
            close()
        if self._zip is not None:
            self._zip.close()


def _write_group(
    target: Path,
    arrays: Mapping[str, np.ndarray],
    array_attrs: Mapping[str, Mapping[str, Any]],
    attrs: Mapping[str, Any],
    chunks: Mapping[str, tuple[int, ...]],
) -> None:
    store = zarr.storage.LocalStore(target)
    # Root attrs go in at creation: one metadata write, no later rewrite.
    root = zarr.open_group(store, mode="w", zarr_format=ZARR_FORMAT, attributes=dict(attrs))
    for name in sorted(arrays):
        arr = arrays[name]
        root.create_array(
            name,
            data=arr,
            chunks=chunks[name],
            attributes=dict(array_attrs.get(name, {})),
        )


def _zip_dir(src: Path, dest: Path) -> None:
    """Zip a directory store with entries at the archive root, sorted, fixed timestamps."""
    files = sorted(p for p in src.rglob("*") if p.is_file())
    # Chunks are already compressed by the codec, so the archive stores them as they are
    # (which also lets readers seek straight into members).
    with zipfile.ZipFile(dest, "w", compression=zipfile.ZIP_STORED, allowZip64=True) as zf:
        for p in files:
            info = zipfile.ZipInfo(p.relative_to(src).as_posix(), date_time=_ZIP_TIME)
            info.external_attr = 0o644 << 16
            info.compress_type = zipfile.ZIP_STORED
            with open(p, "rb") as f, zf.open(info, "w", force_zip64=True) as out:
                shutil.copyfileobj(f, out, 1 << 20)


def write_zarr(
    target: Path,
    arrays: Mapping[str, np.ndarray],
    array_attrs: Mapping[str, Mapping[str, Any]],
    attrs: Mapping[str, Any],
    chunks: Mapping[str, tuple[int, ...]],
    *,
    is_zip: bool,
) -> None:
    """Write the arrays and attrs to ``target`` (a directory, or a zip file with ``is_zip``).

    ``target`` is a temporary path from :func:`atomic_output`; an existing empty directory is
    fine. For a zip the directory store is staged beside it and removed afterwards.
    """
    if not is_zip:
        _write_group(target, arrays, array_attrs, attrs, chunks)
        return
    stage = Path(tempfile.mkdtemp(prefix=f"{target.name}.stage-", dir=target.parent))
    try:
        _write_group(stage, arrays, array_attrs, attrs, chunks)
        _zip_dir(stage, target)
    finally:
        shutil.rmtree(stage, ignore_errors=True)
