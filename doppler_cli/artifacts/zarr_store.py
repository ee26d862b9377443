"""Zarr backend of the dataset layout: a ``.zarr`` directory or a ``.zarr.zip`` archive.

Written in zarr format 2 (zarr-python 3 writes it natively), because the Diffusion Policy
ReplayBuffer and other zarr-python 2 readers cannot open format 3; reading accepts both.
Archives are built as a directory store and then zipped here with fixed timestamps and sorted
entries: zarr's ZipStore cannot rewrite an entry (metadata updated twice becomes a duplicate
zip member), and our own zip makes identical content give identical bytes.
"""

from __future__ import annotations

import shutil
import tempfile
import zipfile
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import zarr
import zarr.storage

ZARR_FORMAT = 2
_ZIP_TIME = (1980, 1, 1, 0, 0, 0)


class ZarrReader:
    """Read-only access to the arrays and attrs of a zarr group (directory or zip)."""

    def __init__(self, path: Path, *, is_zip: bool) -> None:
        self.path = path
        if is_zip:
            # Open the zip eagerly so a truncated archive (its central directory is at the end)
            # fails here, not at the first read. Member CRCs are checked as chunks are read.
            with zipfile.ZipFile(path):
                pass
            self._store: Any = zarr.storage.ZipStore(path, mode="r")
        else:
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

    def read(self, name: str) -> np.ndarray:
        """The whole array as numpy."""
        return np.asarray(self._arrays[name][...])

    def attrs(self) -> dict[str, Any]:
        """Root attributes (plain JSON)."""
        return dict(self._group.attrs.asdict())

    def close(self) -> None:
        """Release the store (the zip file handle)."""
        close = getattr(self._store, "close", None)
        if callable(close):
            close()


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
    stage = Path(tempfile.mkdtemp(prefix=f".{target.name}.stage-", dir=target.parent))
    try:
        _write_group(stage, arrays, array_attrs, attrs, chunks)
        _zip_dir(stage, target)
    finally:
        shutil.rmtree(stage, ignore_errors=True)
