"""Merge the shard parts of a `doppler rollout --shard I/N` job array into one results dataset.

`rollout --shard I/N` runs the chunks I, I+N, I+2N, ... (BATCH consecutive plan records each)
into PARTS_DIR/part-IIII-of-NNNN.zarr, and every chunk gives the same episodes as in an
unsharded run. :func:`merge_rollout_parts` puts the chunks back in stream order (chunk c from
shard c mod N) and writes the dataset the unsharded `doppler rollout` would have written: the
same arrays and the same attrs (the shard is dropped from ``attrs.rollout``, its ``seeds`` are
those of all parts, and the perturbation events are numbered by merged episode), so
`doppler diff MERGED UNSHARDED` reports them equal. Provenance names the parts.

`doppler report` reads a parts directory directly too; the merge is for one file per rollout,
as the local pipeline writes it.
"""

from __future__ import annotations

import os
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from doppler_cli.artifacts import (
    find_parts,
    make_provenance,
    open_dataset,
    part_name,
    write_dataset,
)
from doppler_cli.artifacts.atomic import check_not_input, refuse_existing
from doppler_cli.artifacts.dataset import backend_of, is_dataset_path, validate
from doppler_cli.errors import InputError

__all__ = ["merge_rollout_parts", "merged_rollout", "resolve_parts"]

# Attrs that differ between the shards of one rollout; everything else must be equal.
_PER_PART = ("rollout", "perturbation_events", "provenance", "content_hash")
# Keys of attrs.rollout that differ between the shards of one rollout.
_PER_PART_ROLLOUT = ("shard", "seeds")


@dataclass
class _Part:
    path: Path
    attrs: dict[str, Any]
    names: list[str]
    episodes: list[dict[str, np.ndarray]]  # per episode: data/* rows, meta/* values
    index: int  # attrs.rollout.shard = [index, count]
    count: int


def resolve_parts(parts: Iterable[str | os.PathLike[str]]) -> list[Path]:
    """The part datasets behind ``parts``: each a part dataset itself, or a directory of
    ``part-IIII-of-NNNN.*`` parts (all of them; InputError naming it if some are missing)."""
    out: list[Path] = []
    for item in parts:
        p = Path(item)
        if is_dataset_path(p):
            if not p.exists():
                raise InputError("no such file or directory", path=str(p))
            out.append(p)
        elif p.is_dir():
            out.extend(find_parts(p))
        elif not p.exists():
            raise InputError("no such file or directory", path=str(p))
        else:
            raise InputError("not a dataset (.zarr, .zarr.zip, .h5, .hdf5) or a directory of "
                             "parts", path=str(p))
    if not out:
        raise InputError("no rollout parts given")
    return out


def _load(path: Path) -> _Part:
    with open_dataset(path) as ds:
        validate(ds)
        attrs = ds.attrs
        names = ds.arrays
        arrays = {n: np.array(ds[n]) for n in names}
    batch = (attrs.get("planner") or {}).get("batch")
    if not isinstance(batch, int) or batch < 1:
        raise InputError("attrs.planner.batch is missing: not `doppler rollout` results",
                         path=str(path))
    shard = (attrs.get("rollout") or {}).get("shard")
    if (not isinstance(shard, list) or len(shard) != 2
            or not all(isinstance(v, int) for v in shard) or not 0 <= shard[0] < shard[1]):
        raise InputError(f"attrs.rollout.shard is {shard}: not a part of `doppler rollout "
                         "--shard I/N`", path=str(path))
    ends = arrays["meta/episode_ends"]
    starts = np.concatenate([[0], ends[:-1]])
    episodes = []
    for k, (s, e) in enumerate(zip(starts, ends, strict=True)):
        episodes.append({n: arrays[n][s:e] if n.startswith("data/") else arrays[n][k:k + 1]
                         for n in names if n != "meta/episode_ends"})
    return _Part(path, attrs, names, episodes, int(shard[0]), int(shard[1]))


def _run_settings(attrs: Mapping[str, Any]) -> dict[str, Any]:
    """What every shard of one rollout shares: the attrs without the per-part ones."""
    same = {k: v for k, v in attrs.items() if k not in _PER_PART}
    same["rollout"] = {k: v for k, v in (attrs.get("rollout") or {}).items()
                       if k not in _PER_PART_ROLLOUT}
    return same


def _differing(a: Mapping[str, Any], b: Mapping[str, Any]) -> list[str]:
    """The keys whose values differ (``rollout.seed`` for the keys of attrs.rollout)."""
    out = []
    for k in sorted({*a, *b}):
        if k == "rollout" and isinstance(a.get(k), dict) and isinstance(b.get(k), dict):
            out += [f"rollout.{key}" for key in _differing(a[k], b[k])]
        elif a.get(k) != b.get(k):
            out.append(k)
    return out


def _plan_hashes(attrs: Mapping[str, Any]) -> list[str] | None:
    """Content hashes of the plan streams a part was rolled out from (its provenance inputs
    other than the models); None when one of them is unknown (stdin)."""
    prov = attrs.get("provenance") or {}
    models = {m.get("path") for m in (attrs.get("models") or {}).values() if isinstance(m, dict)}
    hashes = [i.get("content_hash") for i in prov.get("inputs") or []
              if isinstance(i, dict) and i.get("path") not in models]
    return None if not hashes or None in hashes else hashes


def _check_same_rollout(parts: list[_Part]) -> None:
    first = parts[0]
    n = first.count
    by_index: dict[int, _Part] = {}
    for p in parts:
        if p.count != n:
            raise InputError(f"is shard {p.index}/{p.count}, but {first.path.name} is shard "
                             f"{first.index}/{n}: parts of different shard counts",
                             path=str(p.path))
        if p.index in by_index:
            other = by_index[p.index].path
            same = os.path.realpath(other) == os.path.realpath(p.path)
            raise InputError("is given twice" if same else
                             f"is shard {p.index}/{n}, and so is {other}", path=str(p.path))
        by_index[p.index] = p
        if p.names != first.names:
            raise InputError(f"holds arrays {p.names}, {first.path.name} holds {first.names}",
                             path=str(p.path))
        mine, theirs = _run_settings(p.attrs), _run_settings(first.attrs)
        if mine != theirs:
            raise InputError(f"is a part of another rollout than {first.path.name} (attrs "
                             f"{', '.join(_differing(mine, theirs))} differ)", path=str(p.path))
        a, b = _plan_hashes(p.attrs), _plan_hashes(first.attrs)
        if a is not None and b is not None and a != b:
            raise InputError(f"was rolled out from other plans than {first.path.name}",
                             path=str(p.path))
    missing = [i for i in range(n) if i not in by_index]
    if missing:
        suffix = ".zarr.zip" if first.path.name.endswith(".zarr.zip") else first.path.suffix
        names = ", ".join(part_name(i, n, suffix) for i in missing)
        raise InputError(f"shard(s) {missing} of {n} are missing ({names}); merge needs all "
                         f"{n} parts", path=str(first.path.parent))


def merged_rollout(parts: Iterable[str | os.PathLike[str]]
                   ) -> tuple[dict[str, np.ndarray], dict[str, Any], list[Path]]:
    """The merged arrays and attrs of the rollout shard parts ``parts`` (part datasets or
    directories of parts, in any order), and the parts in shard order.

    InputError (naming the file) when a part is missing or unreadable, is not a rollout shard
    part, the parts disagree on the shard count or come from different rollouts, a shard
    index is given twice or missing, or the parts' chunks do not interleave.
    """
    loaded = [_load(p) for p in resolve_parts(parts)]
    _check_same_rollout(loaded)
    loaded.sort(key=lambda p: p.index)
    first = loaded[0]
    n = first.count
    batch = int(first.attrs["planner"]["batch"])
    # Chunk c of the stream is chunk c // n of shard c % n.
    chunks = [[p.episodes[i:i + batch] for i in range(0, len(p.episodes), batch)]
              for p in loaded]
    total = sum(len(ch) for ch in chunks)
    ordered: list[dict[str, np.ndarray]] = []
    local_to_merged: dict[tuple[int, int], int] = {}
    counters = [0] * n
    for c in range(total):
        part, k = c % n, c // n
        if k >= len(chunks[part]):
            raise InputError(f"has {len(chunks[part])} chunk(s) of {batch} episodes, too few "
                             f"for the {total} chunks of all parts: the parts' chunks do not "
                             "interleave", path=str(loaded[part].path))
        chunk = chunks[part][k]
        if len(chunk) != batch and c != total - 1:
            raise InputError(f"chunk {k} holds {len(chunk)} episodes, not {batch}, and is not "
                             "the stream's last: the parts' chunks do not interleave",
                             path=str(loaded[part].path))
        for ep in chunk:
            local_to_merged[(part, counters[part])] = len(ordered)
            counters[part] += 1
            ordered.append(ep)
    # Episode numbers of the perturbation events: part-local -> merged.
    events: list[dict[str, Any]] = []
    for part, p in enumerate(loaded):
        for ev in p.attrs.get("perturbation_events") or []:
            events.append({**ev, "episode": local_to_merged[(part, int(ev["episode"]))]})
    events.sort(key=lambda ev: (ev["episode"], ev.get("step", 0)))

    lengths = [len(ep["data/obs"]) for ep in ordered]
    arrays: dict[str, np.ndarray] = {"meta/episode_ends": np.cumsum(lengths).astype(np.int64)}
    for name in first.names:
        if name != "meta/episode_ends":
            arrays[name] = np.concatenate([ep[name] for ep in ordered])
    attrs = {k: v for k, v in first.attrs.items() if k not in ("provenance", "content_hash")}
    attrs["rollout"] = {**first.attrs["rollout"], "shard": None}
    attrs["perturbation_events"] = events
    if "meta/seed" in arrays and "seeds" in attrs["rollout"]:
        attrs["rollout"]["seeds"] = sorted({int(s) for s in arrays["meta/seed"]})
    prov0 = first.attrs.get("provenance") or {}
    paths = [p.path for p in loaded]
    attrs["provenance"] = make_provenance(
        argv=None, seed=prov0.get("seed"),
        config={**(prov0.get("config") or {}), "merged_parts": n, "rollout": attrs["rollout"]},
        inputs=[str(p) for p in paths])
    return arrays, attrs, paths


def merge_rollout_parts(parts: Iterable[str | os.PathLike[str]],
                        output: str | os.PathLike[str], force: bool = False) -> dict[str, Any]:
    """Merge the shard parts of one `doppler rollout --shard I/N` run into ``output``.

    ``parts`` are part datasets or directories of ``part-IIII-of-NNNN.*`` parts, in any order;
    together they must be all N shards of one rollout. ``output`` (.zarr, .zarr.zip, .h5) is
    written atomically (a temporary sibling renamed into place), so a failure leaves nothing
    there; an existing output is refused unless ``force``, and an input never is overwritten.

    Returns the summary ``{"path", "parts", "episodes", "content_hash"}``. Raises InputError
    (exit code 2) for bad input, naming the file: see :func:`merged_rollout`.
    """
    given = [str(p) for p in parts]
    out = Path(output)
    check_not_input(out, given)
    backend_of(out)  # an unknown suffix fails before any work
    paths = resolve_parts(given)
    check_not_input(out, paths)
    out_real = Path(os.path.realpath(out))
    for p in paths:
        if Path(os.path.realpath(p)) in out_real.parents:
            raise InputError(f"is inside the input {p}; refusing to write into it",
                             path=str(out))
    refuse_existing(out, force)
    arrays, attrs, paths = merged_rollout(paths)
    digest = write_dataset(out, arrays, attrs, force=force)
    return {"path": str(out), "parts": len(paths),
            "episodes": int(len(arrays["meta/episode_ends"])), "content_hash": digest}
