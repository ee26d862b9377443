"""HDF5 backend of the dataset layout (``.h5`` / ``.hdf5``): groups ``data/`` and ``meta/``.

HDF5 attributes cannot hold nested dicts, so every root attribute is stored as a JSON string
and decoded on read (a foreign attribute that is not JSON is returned as it is).
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from .jsonutil import to_jsonable


def _attr_value(value: Any) -> Any:
    if isinstance(value, bytes):
        value = value.decode("utf-8", errors="replace")
    if isinstance(value, str):
        try:
            return json.loads(value)
        except json.JSONDecodeError:
            return value
    return to_jsonable(value)


class H5Reader:
    """Read-only access to the datasets and attrs of an HDF5 file."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self._file = h5py.File(path, "r")
        self._arrays: dict[str, h5py.Dataset] = {}

        def visit(name: str, node: Any) -> None:
            if isinstance(node, h5py.Dataset):
                self._arrays[name] = node

        self._file.visititems(visit)

    def names(self) -> list[str]:
        """All dataset paths (``data/obs``), sorted."""
        return sorted(self._arrays)

    def shape(self, name: str) -> tuple[int, ...]:
        """Stored shape of one array."""
        return tuple(int(n) for n in self._arrays[name].shape)

    def dtype(self, name: str) -> np.dtype:
        """Stored numpy dtype of one array."""
        return np.dtype(self._arrays[name].dtype)

    def array_attrs(self, name: str) -> dict[str, Any]:
        """Attributes of one array (JSON-decoded)."""
        return {k: _attr_value(v) for k, v in self._arrays[name].attrs.items()}

    def read(self, name: str) -> np.ndarray:
        """The whole array as numpy."""
        return np.asarray(self._arrays[name][()])

    def attrs(self) -> dict[str, Any]:
        """Root attributes (JSON-decoded)."""
        return {k: _attr_value(v) for k, v in self._file.attrs.items()}

    def close(self) -> None:
        """Close the file."""
        try:
            self._file.close()
        except Exception:  # closing a broken file must not mask the real error
            pass


def write_h5(
    target: Path,
    arrays: Mapping[str, np.ndarray],
    array_attrs: Mapping[str, Mapping[str, Any]],
    attrs: Mapping[str, Any],
    chunks: Mapping[str, tuple[int, ...]],
) -> None:
    """Write the arrays and attrs to a new HDF5 file at ``target`` (a temporary path)."""
    # track_times=False keeps object timestamps out of the file, so equal content gives equal
    # bytes (the file is then reproducible, not just its arrays).
    with h5py.File(target, "w", track_order=True) as f:
        for key in sorted(attrs):
            f.attrs[key] = json.dumps(to_jsonable(attrs[key]), sort_keys=True, ensure_ascii=False)
        for name in sorted(arrays):
            arr = arrays[name]
            kwargs: dict[str, Any] = {"track_times": False}
            if arr.size > 0:
                # HDF5 chunks may not exceed the data shape, so empty arrays stay contiguous.
                kwargs.update(chunks=chunks[name], compression="gzip", compression_opts=4,
                              shuffle=True)
            ds = f.create_dataset(name, data=arr, **kwargs)
            for k, v in sorted(array_attrs.get(name, {}).items()):
                ds.attrs[k] = json.dumps(to_jsonable(v), sort_keys=True, ensure_ascii=False)
