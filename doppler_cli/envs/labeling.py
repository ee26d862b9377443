"""Labeling datasets: the truth assignment of every stored step (what ``doppler label`` does).

:func:`label_dataset` runs a region spec's labeler over ``data/obs`` and adds ``data/labels``
(T, P) uint8 with the attrs ``propositions`` and ``regions`` (the spec as a dict), in place and
atomically (``artifacts.add_arrays``): labeling is the one stage that modifies its input, and
a failure leaves the dataset as it was. A path may also name a directory of shard parts
(``collect --shard``); each part is labeled the same way, after every part has been checked.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from doppler_cli.artifacts import add_arrays, find_parts, open_dataset, validate
from doppler_cli.artifacts.dataset import is_dataset_path
from doppler_cli.envs.regions import RegionSpec
from doppler_cli.errors import InputError

LABELS = "data/labels"


def dataset_parts(path: str | os.PathLike[str]) -> list[Path]:
    """The dataset files behind ``path``: itself, or the complete parts of a shard directory."""
    p = Path(path)
    if is_dataset_path(p):
        if not p.exists():
            raise InputError("no such file or directory", path=str(p))
        return [p]
    if p.is_dir():
        return find_parts(p)
    if not p.exists():
        raise InputError("no such file or directory", path=str(p))
    raise InputError("not a dataset (.zarr, .zarr.zip, .h5, .hdf5) or a directory of parts",
                     path=str(p))


def dataset_env_id(path: str | os.PathLike[str]) -> str | None:
    """The ``env_id`` attr of a dataset (of its first part, for a shard directory)."""
    with open_dataset(dataset_parts(path)[0]) as ds:
        env_id = ds.attrs.get("env_id")
    return env_id if isinstance(env_id, str) else None


@dataclass
class _Plan:
    path: Path
    labels: np.ndarray
    write: bool
    replace: bool


def _plan(part: Path, spec: RegionSpec, force: bool) -> _Plan:
    """Check one part and compute (or reuse) its labels; nothing is written here."""
    with open_dataset(part) as ds:
        validate(ds)  # a hand-edited or damaged dataset is refused before anything is written
        obs_dim = ds.shape("data/obs")[1]
        if obs_dim != 2 and max(spec.position_dims) >= obs_dim:
            raise InputError(
                f"region spec reads obs dims {list(spec.position_dims)}, but data/obs has only "
                f"{obs_dim} columns", path=str(part))
        attrs = ds.attrs
        existing = LABELS in ds
        same = (existing and attrs.get("propositions") == spec.propositions
                and attrs.get("regions") == spec.to_dict())
        if existing and not same and not force:
            raise InputError(
                f"already labeled with other regions ({attrs.get('propositions')}); use --force "
                "to replace the labels", path=str(part))
        if same and not force:
            return _Plan(part, np.array(ds[LABELS]), write=False, replace=False)
        labels = spec.label(ds["data/obs"])
    return _Plan(part, labels, write=True, replace=existing)


def label_dataset(
    path: str | os.PathLike[str],
    region_spec: RegionSpec,
    *,
    force: bool = False,
    provenance: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """Add ``data/labels`` to the dataset at ``path`` (or to every part of a shard directory).

    Already labeled with the same region spec: nothing is written and the summary says
    ``unchanged``; ``force`` recomputes and replaces the labels. Labels from a different spec are
    refused unless ``force``. Every part is validated (content hash included) before the first
    write, so a damaged part leaves all parts untouched. ``provenance`` is the label stage's;
    the dataset's earlier provenance is kept under ``previous``.

    Returns the summary: ``path``, ``parts``, ``steps``, ``propositions``, ``fraction`` (of
    steps where each proposition holds), ``any`` (fraction where some proposition holds),
    ``unchanged`` and ``content_hash`` (one per part, for a directory ``content_hashes``).
    """
    parts = dataset_parts(path)
    plans = [_plan(part, region_spec, force) for part in parts]
    attrs_update: dict[str, Any] = {
        "propositions": region_spec.propositions,
        "regions": region_spec.to_dict(),
    }
    if provenance is not None:
        attrs_update["provenance"] = provenance
    hashes: list[str] = []
    for plan in plans:
        if plan.write:
            hashes.append(add_arrays(plan.path, {LABELS: plan.labels}, attrs_update,
                                     force=plan.replace))
        else:
            with open_dataset(plan.path) as ds:
                hashes.append(ds.stored_content_hash or ds.content_hash())
    steps = sum(len(p.labels) for p in plans)
    counts = np.sum([p.labels.sum(axis=0, dtype=np.int64) for p in plans], axis=0)
    any_true = sum(int(np.count_nonzero(p.labels.any(axis=1))) for p in plans)
    summary: dict[str, Any] = {
        "path": str(path),
        "parts": len(parts),
        "steps": steps,
        "propositions": region_spec.propositions,
        "fraction": {name: (float(c) / steps if steps else 0.0)
                     for name, c in zip(region_spec.propositions, counts, strict=True)},
        "any": any_true / steps if steps else 0.0,
        "unchanged": not any(p.write for p in plans),
    }
    if len(parts) == 1 and Path(path) == parts[0]:
        summary["content_hash"] = hashes[0]
    else:
        summary["content_hashes"] = hashes
    return summary
