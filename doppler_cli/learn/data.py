"""Datasets ready for training: what the trainers read, checked once.

- :class:`TrainingData` (:func:`load_training_data`): the arrays and attrs of one dataset, or
  of a directory of ``part-IIII-of-NNNN`` shard datasets read as one (train-diffusion);
- :class:`LabelledData` (:func:`load_labelled_data`): the same with ``data/labels`` and their
  propositions (train-critic, train-regressor);
- :func:`load_closure`, :func:`check_inputs`: the training closure, and that its propositions
  are the dataset's label columns;
- :func:`split_episodes`: the training and held-out episodes of a seed.
"""

from __future__ import annotations

import json
import os
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from doppler_cli.artifacts import concat_datasets, find_parts, open_dataset, validate
from doppler_cli.errors import InputError
from doppler_cli.ltl import Closure

from .windows import continuous_boundaries, merge_episodes

__all__ = [
    "CriticData",
    "LabelledData",
    "TrainingData",
    "check_inputs",
    "load_closure",
    "load_critic_data",
    "load_labelled_data",
    "load_training_data",
    "split_episodes",
]

_TAG_SPLIT = 3  # the key of the episode split's generator (seed, _TAG_SPLIT)


# -- unlabelled ---------------------------------------------------------------------------------
@dataclass
class TrainingData:
    """The arrays and attrs training needs, from one dataset or a directory of shard parts."""

    obs: np.ndarray
    action: np.ndarray
    episode_ends: np.ndarray
    env_id: str
    env_spec: dict[str, Any]
    content_hash: str
    paths: list[str]
    # Whether the collector declares its episodes one continuous stream (each starts where the
    # last ended: the Maze2d collector's chain=True, D4RL's never-reset maze2d stream), and
    # the row ends of the shard parts read as one (each part starts afresh).
    chained: bool = False
    part_ends: np.ndarray | None = None

    def window_ends(self, cross_episodes: bool = False) -> np.ndarray:
        """The row ends windows are cut at: the episode ends, or with ``cross_episodes`` the
        ends of the stretches of continuous episodes (cuts declared continuous by the
        collector AND physically continuous, never a shard part's start)."""
        if not cross_episodes:
            return self.episode_ends
        if not self.chained:
            raise InputError("--cross-episodes: this dataset's episodes are not one "
                             "continuous stream (its collector does not chain them: attrs "
                             "collector.chain is not true)", path=self.paths[0])
        ends = self.episode_ends
        cont = continuous_boundaries(self.obs[:, list(self.position_dims)], ends)
        if self.part_ends is not None and len(cont):
            cont &= ~np.isin(ends[:-1], np.asarray(self.part_ends))
        return merge_episodes(ends, cont)

    @property
    def obs_dim(self) -> int:
        return int(self.obs.shape[1])

    @property
    def act_dim(self) -> int:
        return int(self.action.shape[1])

    @property
    def position_dims(self) -> tuple[int, ...]:
        """Obs dims of the robot position, from the env spec's region spec (default x, y)."""
        regions = self.env_spec.get("regions") if isinstance(self.env_spec, dict) else None
        dims = regions.get("position_dims") if isinstance(regions, dict) else None
        if isinstance(dims, list) and len(dims) == 2 and all(isinstance(d, int) for d in dims):
            return (dims[0], dims[1])
        return (0, 1)

    @classmethod
    def from_arrays(cls, arrays: Mapping[str, np.ndarray], attrs: Mapping[str, Any],
                    *, where: str = "<arrays>", content_hash: str = "") -> TrainingData:
        """From in-memory dataset arrays and attrs (tests, benchmarks)."""
        env_id = attrs.get("env_id")
        if not isinstance(env_id, str) or not env_id:
            raise InputError("dataset has no env_id attr (not made by `doppler collect`?)",
                             path=where)
        env_spec = attrs.get("env_spec")
        obs = np.asarray(arrays["data/obs"], dtype=np.float32)
        action = np.asarray(arrays["data/action"], dtype=np.float32)
        if not (np.isfinite(obs).all() and np.isfinite(action).all()):
            raise InputError("data/obs or data/action holds NaN or inf", path=where)
        return cls(
            obs=obs, action=action,
            episode_ends=np.asarray(arrays["meta/episode_ends"], dtype=np.int64),
            env_id=env_id, env_spec=dict(env_spec) if isinstance(env_spec, dict) else {},
            content_hash=content_hash, paths=[where], chained=_chained(attrs),
        )


def _chained(attrs: Mapping[str, Any]) -> bool:
    """Whether the dataset's collector declares its episodes one continuous stream."""
    from doppler_cli.artifacts.importers import D4RL_FORMAT

    col = attrs.get("collector")
    if not isinstance(col, dict):
        return False
    # D4RL's maze2d generator never resets the point mass: a new goal is only a new target.
    return col.get("chain") is True or col.get("source_format") == D4RL_FORMAT


def load_training_data(path: str | os.PathLike[str]) -> TrainingData:
    """Open and validate a dataset (zarr / zarr.zip / HDF5) or a directory of
    ``part-IIII-of-NNNN`` datasets (read as one, in part order)."""
    p = Path(path)
    if not p.exists():
        raise InputError("no such file or directory", path=str(p))
    names = ("data/obs", "data/action", "meta/episode_ends")
    if p.is_dir() and not p.name.lower().endswith(".zarr"):
        parts = find_parts(p)
        arrays = concat_datasets(parts)
        with open_dataset(parts[0]) as ds:
            attrs = ds.attrs
        hashes = []
        part_episodes = []
        for part in parts:
            with open_dataset(part) as ds:
                hashes.append(ds.stored_content_hash or "")
                part_episodes.append(ds.n_episodes)
        digest = "parts:" + ",".join(hashes)
        data = TrainingData.from_arrays({n: arrays[n] for n in names}, attrs, where=str(p),
                                        content_hash=digest)
        data.paths = [str(q) for q in parts]
        # each part is collected on its own (a fresh start): a window never spans two
        data.part_ends = np.asarray(arrays["meta/episode_ends"])[np.cumsum(part_episodes) - 1]
        return data
    with open_dataset(p) as ds:
        validate(ds)
        attrs = ds.attrs
        arrays = {n: np.array(ds[n]) for n in names}
        digest = ds.stored_content_hash or ""
    return TrainingData.from_arrays(arrays, attrs, where=str(p), content_hash=digest)


# -- labelled -----------------------------------------------------------------------------------
@dataclass
class LabelledData:
    """A labelled dataset: :class:`TrainingData` plus ``labels`` (T, P) and their
    ``propositions`` (the label columns' names)."""

    base: TrainingData
    labels: np.ndarray
    propositions: list[str]

    @property
    def obs(self) -> np.ndarray:
        return self.base.obs

    @property
    def action(self) -> np.ndarray:
        return self.base.action

    @property
    def episode_ends(self) -> np.ndarray:
        return self.base.episode_ends

    @classmethod
    def from_arrays(cls, arrays: Mapping[str, np.ndarray], attrs: Mapping[str, Any], *,
                    where: str = "<arrays>", content_hash: str = "") -> LabelledData:
        """From in-memory arrays (``data/obs``, ``data/action``, ``meta/episode_ends``,
        ``data/labels``) and attrs (``env_id``, ``propositions``)."""
        if "data/labels" not in arrays:
            raise InputError("dataset has no data/labels: label it first with "
                             f"`doppler label {where}`", path=where)
        props = attrs.get("propositions")
        if not isinstance(props, list) or not all(isinstance(p, str) for p in props):
            raise InputError("dataset has data/labels but no 'propositions' attr (relabel "
                             f"with `doppler label --force {where}`)", path=where)
        labels = np.asarray(arrays["data/labels"])
        if labels.ndim != 2 or labels.shape[1] != len(props):
            raise InputError(f"data/labels has shape {labels.shape}, expected (T, "
                             f"{len(props)}) for propositions {props}", path=where)
        base = TrainingData.from_arrays(arrays, attrs, where=where, content_hash=content_hash)
        if labels.shape[0] != base.obs.shape[0]:
            raise InputError(f"data/labels has {labels.shape[0]} rows, data/obs "
                             f"{base.obs.shape[0]}", path=where)
        return cls(base=base, labels=labels, propositions=list(props))


_NAMES = ("data/obs", "data/action", "meta/episode_ends")


def load_labelled_data(path: str | os.PathLike[str]) -> LabelledData:
    """Open and validate a labelled dataset (zarr / zarr.zip / HDF5) or a directory of
    ``part-IIII-of-NNNN`` datasets (read as one)."""
    p = Path(path)
    if not p.exists():
        raise InputError("no such file or directory", path=str(p))
    if p.is_dir() and not p.name.lower().endswith(".zarr"):
        parts = find_parts(p)
        with open_dataset(parts[0]) as ds:
            attrs = ds.attrs
            if "data/labels" not in ds:
                raise InputError("dataset has no data/labels: label it first with "
                                 f"`doppler label {p}`", path=str(p))
        arrays = concat_datasets(parts)
        hashes = []
        for part in parts:
            with open_dataset(part) as ds:
                hashes.append(ds.stored_content_hash or "")
        data = LabelledData.from_arrays(arrays, attrs, where=str(p),
                                      content_hash="parts:" + ",".join(hashes))
        data.base.paths = [str(q) for q in parts]
        return data
    with open_dataset(p) as ds:
        if "data/labels" not in ds:
            raise InputError(f"dataset has no data/labels: label it first with `doppler label "
                             f"{p}`", path=str(p))
        validate(ds)
        attrs = ds.attrs
        arrays = {n: np.array(ds[n]) for n in (*_NAMES, "data/labels")}
        digest = ds.stored_content_hash or ""
    return LabelledData.from_arrays(arrays, attrs, where=str(p), content_hash=digest)

# The critic's name for it (train-critic was its first reader).
CriticData = LabelledData
load_critic_data = load_labelled_data


# -- the closure and the split --------------------------------------------------------------
def load_closure(path: str | os.PathLike[str]) -> tuple[Closure, str]:
    """Read a closure JSON (``doppler closure``), verified entry by entry; returns the closure
    and its content hash."""
    from doppler_cli.artifacts.hashing import json_content_hash

    p = Path(path)
    if not p.exists():
        raise InputError("no such file or directory", path=str(p))
    try:
        body = json.loads(p.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(f"cannot read closure ({exc})", path=str(p)) from None
    except json.JSONDecodeError as exc:
        raise InputError(f"not a closure JSON ({exc.msg})", path=str(p), line=exc.lineno,
                         col=exc.colno) from None
    try:
        closure = Closure.from_json_dict(body)
    except ValueError as exc:
        raise InputError(str(exc), path=str(p)) from None
    digest = body.get("content_hash") if isinstance(body.get("content_hash"), str) else None
    return closure, digest or json_content_hash(
        {k: v for k, v in body.items() if k != "content_hash"})


def check_inputs(data: LabelledData, closure: Closure, *, closure_path: str = "<closure>",
                 dataset_path: str = "<dataset>") -> np.ndarray:
    """Refuse a closure whose propositions are not the dataset's label columns (in order) or
    labels the closure's assignments cannot express; returns per-row assignment indices."""
    if list(closure.propositions) != list(data.propositions):
        raise InputError(f"closure propositions {list(closure.propositions)} are not the "
                         f"dataset's label propositions {data.propositions} (build the closure "
                         f"with `doppler closure --env {data.base.env_id}`)", path=closure_path)
    try:
        assign = closure.assignment_indices(data.labels)
    except ValueError as exc:
        raise InputError(f"labels do not fit the closure: {exc}", path=dataset_path) from None
    if not (~closure.terminal).any():
        raise InputError("closure has no formula besides true and false", path=closure_path)
    return assign.astype(np.int8 if len(closure.assignments) < 128 else np.int32)


def split_episodes(episode_ends: np.ndarray, holdout: float, seed: int
                   ) -> tuple[np.ndarray, np.ndarray]:
    """(train, held-out) episode masks: ``round(holdout * E)`` episodes drawn by the seed."""
    n = len(episode_ends)
    held = np.zeros(n, dtype=bool)
    n_held = int(round(holdout * n))
    if n_held:
        rng = np.random.default_rng(np.random.SeedSequence([seed, _TAG_SPLIT]))
        held[rng.choice(n, size=min(n_held, n - 1), replace=False)] = True
    return ~held, held
