"""Artifacts: datasets (zarr / HDF5), JSON-lines streams, provenance, atomic writes, hashes.

Backends (zarr, h5py) are imported only when a dataset of that kind is opened or written.
"""

from .atomic import atomic_output, atomic_write_json, atomic_write_text, check_not_input
from .dataset import (
    SCHEMA_VERSION,
    Dataset,
    add_arrays,
    concat_datasets,
    find_parts,
    open_dataset,
    part_name,
    validate,
    write_dataset,
)
from .diff import DiffResult, diff_artifacts
from .hashing import content_hash_arrays, file_hash, json_content_hash
from .jsonl import provenance_record, read_jsonl, write_jsonl
from .provenance import finalize, make_provenance

__all__ = [
    "SCHEMA_VERSION",
    "Dataset",
    "DiffResult",
    "add_arrays",
    "atomic_output",
    "atomic_write_json",
    "atomic_write_text",
    "check_not_input",
    "concat_datasets",
    "content_hash_arrays",
    "diff_artifacts",
    "file_hash",
    "finalize",
    "find_parts",
    "json_content_hash",
    "make_provenance",
    "open_dataset",
    "part_name",
    "provenance_record",
    "read_jsonl",
    "validate",
    "write_dataset",
    "write_jsonl",
]
