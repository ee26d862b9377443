"""Content hashes: sha256 over array bytes (or canonical JSON), excluding provenance.

Two artifacts with the same content have the same hash whatever their backend, file layout,
compression or creation time; provenance is never hashed.
"""

from __future__ import annotations

import hashlib
import json
import os
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

import numpy as np

from doppler_cli.errors import InputError

from .jsonutil import canonical_json

PREFIX = "sha256:"
_BLOCK = 1 << 20


def is_text_array(arr: np.ndarray) -> bool:
    """True for arrays of strings (numpy unicode, or object arrays holding str)."""
    if arr.dtype.kind == "U":
        return True
    if arr.dtype.kind == "O":
        return all(isinstance(v, str) for v in arr.flat)
    return False


def _canonical(arr: np.ndarray) -> tuple[str, bytes]:
    """(dtype tag, bytes) of ``arr`` independent of byte order, width and memory layout."""
    if is_text_array(arr):
        # A string's width ('<U7' vs '<U9') is storage detail; hash the strings themselves.
        return "str", json.dumps([str(v) for v in arr.flat], ensure_ascii=False).encode("utf-8")
    if arr.dtype.kind == "O":
        raise TypeError("object arrays other than strings cannot be hashed")
    if arr.dtype.byteorder == ">" or (arr.dtype.byteorder == "=" and not np.little_endian):
        arr = arr.astype(arr.dtype.newbyteorder("<"))
    return arr.dtype.str, np.ascontiguousarray(arr).tobytes()


def hash_array_into(h: Any, name: str, arr: np.ndarray) -> None:
    """Feed one named array into the running hash ``h`` (length-framed, so unambiguous)."""
    arr = np.asarray(arr)
    tag, data = _canonical(arr)
    header = f"{name}\0{tag}\0{list(arr.shape)}\0{len(data)}\0".encode()
    h.update(header)
    h.update(data)


def content_hash_arrays(arrays: Mapping[str, np.ndarray]) -> str:
    """``sha256:<hex>`` over the arrays in sorted-name order: name, dtype, shape, C bytes."""
    h = hashlib.sha256()
    for name in sorted(arrays):
        hash_array_into(h, name, arrays[name])
    return PREFIX + h.hexdigest()


def json_content_hash(obj: Any, exclude: Iterable[str] = ("provenance",)) -> str:
    """``sha256:<hex>`` of canonical JSON of ``obj`` without the ``exclude`` keys of the top
    level object (provenance and any stored content hash, typically)."""
    ex = set(exclude)
    if isinstance(obj, Mapping):
        obj = {k: v for k, v in obj.items() if k not in ex}
    return PREFIX + hashlib.sha256(canonical_json(obj).encode("utf-8")).hexdigest()


def bytes_hash(path: str | os.PathLike[str]) -> str:
    """sha256 of a file's bytes."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        while block := f.read(_BLOCK):
            h.update(block)
    return PREFIX + h.hexdigest()


def tree_hash(path: str | os.PathLike[str]) -> str:
    """sha256 over a directory tree: each file's relative POSIX path and bytes, sorted."""
    root = Path(path)
    h = hashlib.sha256()
    files = sorted(p for p in root.rglob("*") if p.is_file())
    for p in files:
        rel = p.relative_to(root).as_posix()
        h.update(f"{rel}\0{bytes_hash(p)}\0".encode())
    return PREFIX + h.hexdigest()


def jsonl_content_hash(path: str | os.PathLike[str]) -> str:
    """Hash of a JSON-lines stream's records, ignoring a provenance header record."""
    from .jsonl import is_provenance_record, read_jsonl

    h = hashlib.sha256()
    for _, rec in read_jsonl(path):
        if is_provenance_record(rec):
            continue
        h.update(canonical_json(rec).encode("utf-8"))
        h.update(b"\n")
    return PREFIX + h.hexdigest()


def file_hash(path: str | os.PathLike[str]) -> str:
    """Content hash of an artifact on disk, as provenance records it for inputs.

    Datasets (by suffix) hash their arrays (so zarr and HDF5 copies agree); ``.json`` objects
    and ``.jsonl`` streams hash their content without provenance; other directories hash their
    tree; other files their bytes.
    """
    p = Path(path)
    if not os.path.lexists(p):
        raise InputError("no such file or directory", path=str(p))
    from .dataset import is_dataset_path, open_dataset

    if is_dataset_path(p):
        with open_dataset(p) as ds:
            return ds.content_hash()
    if p.is_dir():
        return tree_hash(p)
    name = p.name.lower()
    if name.endswith(".jsonl") or name.endswith(".ndjson"):
        return jsonl_content_hash(p)
    if name.endswith(".json"):
        try:
            obj = json.loads(p.read_text(encoding="utf-8"))
        except (UnicodeDecodeError, json.JSONDecodeError):
            return bytes_hash(p)
        if isinstance(obj, dict):
            return json_content_hash(obj, exclude=("provenance", "content_hash"))
    return bytes_hash(p)
