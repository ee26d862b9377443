"""Merge the shard parts of a `doppler rollout --shard I/N` job array into one results dataset.

    python stages/cluster/merge_parts.py PARTS_DIR OUTPUT.zarr [--force]

`rollout --shard I/N` runs the chunks I, I+N, I+2N, ... (BATCH consecutive plan records each)
into PARTS_DIR/part-IIII-of-NNNN.zarr, and every chunk gives the same episodes as in an
unsharded run. This puts the chunks back in stream order (chunk c from part c mod N) and
writes the dataset the unsharded `doppler rollout` would have written: the same arrays and the
same attrs (the shard is dropped from attrs.rollout and the perturbation events are numbered
by merged episode), so `doppler diff OUTPUT unsharded.zarr` reports them equal. Provenance
names the parts. `doppler report` reads PARTS_DIR directly too; the merge is for one file per
rollout, as the local pipeline writes it.

Exit codes as doppler's: 0 merged, 1 the work failed, 2 bad input (one line on stderr).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

import numpy as np

from doppler_cli.artifacts import find_parts, make_provenance, open_dataset, write_dataset
from doppler_cli.artifacts.dataset import validate
from doppler_cli.errors import DopplerError, InputError


def _episodes(path: Path) -> tuple[dict[str, Any], list[dict[str, np.ndarray]], list[str]]:
    """attrs, per-episode arrays (data/* rows, meta/* values) and the array names of a part."""
    with open_dataset(path) as ds:
        validate(ds)
        attrs = ds.attrs
        names = ds.arrays
        arrays = {n: np.array(ds[n]) for n in names}
    ends = arrays["meta/episode_ends"]
    starts = np.concatenate([[0], ends[:-1]])
    episodes = []
    for k, (s, e) in enumerate(zip(starts, ends, strict=True)):
        ep = {}
        for n in names:
            if n == "meta/episode_ends":
                continue
            ep[n] = arrays[n][s:e] if n.startswith("data/") else arrays[n][k:k + 1]
        episodes.append(ep)
    return attrs, episodes, names


def merge(parts_dir: Path) -> tuple[dict[str, np.ndarray], dict[str, Any], list[Path]]:
    """The merged arrays and attrs of the rollout parts in ``parts_dir``."""
    parts = find_parts(parts_dir)
    loaded = [_episodes(p) for p in parts]
    attrs0 = loaded[0][0]
    n = len(parts)
    batch = attrs0.get("planner", {}).get("batch")
    if not isinstance(batch, int) or batch < 1:
        raise InputError("attrs.planner.batch is missing: not `doppler rollout` results",
                         path=str(parts[0]))
    names = loaded[0][2]
    for p, (attrs, _, part_names) in zip(parts, loaded, strict=True):
        shard = (attrs.get("rollout") or {}).get("shard")
        if shard is None or int(shard[1]) != n:
            raise InputError(f"attrs.rollout.shard is {shard}, expected [I, {n}]", path=str(p))
        if part_names != names:
            raise InputError(f"holds arrays {part_names}, {parts[0].name} holds {names}",
                             path=str(p))
        same = {k: v for k, v in attrs.items()
                if k not in ("rollout", "perturbation_events", "provenance", "content_hash")}
        base = {k: v for k, v in attrs0.items()
                if k not in ("rollout", "perturbation_events", "provenance", "content_hash")}
        if same != base:
            raise InputError(f"was run with other settings than {parts[0].name}", path=str(p))
    # Chunk c of the stream is chunk c // n of part c % n.
    chunks = [[eps[i:i + batch] for i in range(0, len(eps), batch)] for _, eps, _ in loaded]
    ordered: list[dict[str, np.ndarray]] = []
    events: list[dict[str, Any]] = []
    c = 0
    while True:
        part, k = c % n, c // n
        if k >= len(chunks[part]):
            break
        for ep in chunks[part][k]:
            ordered.append(ep)
        c += 1
    if len(ordered) != sum(len(eps) for _, eps, _ in loaded):
        raise InputError("the parts' chunks do not interleave (a part is missing chunks)",
                         path=str(parts_dir))
    # Episode numbers of the perturbation events: part-local -> merged.
    local_to_merged: dict[tuple[int, int], int] = {}
    c = e = 0
    counters = [0] * n
    while c < sum(len(ch) for ch in chunks):
        part, k = c % n, c // n
        for _ in chunks[part][k]:
            local_to_merged[(part, counters[part])] = e
            counters[part] += 1
            e += 1
        c += 1
    for part, (attrs, _, _) in enumerate(loaded):
        for ev in attrs.get("perturbation_events") or []:
            events.append({**ev, "episode": local_to_merged[(part, int(ev["episode"]))]})
    events.sort(key=lambda ev: (ev["episode"], ev.get("step", 0)))

    lengths = [len(ep["data/obs"]) for ep in ordered]
    arrays: dict[str, np.ndarray] = {"meta/episode_ends": np.cumsum(lengths).astype(np.int64)}
    for name in names:
        if name != "meta/episode_ends":
            arrays[name] = np.concatenate([ep[name] for ep in ordered])
    attrs = {k: v for k, v in attrs0.items() if k not in ("provenance", "content_hash")}
    attrs["rollout"] = {**attrs0["rollout"], "shard": None}
    attrs["perturbation_events"] = events
    seeds = sorted({int(s) for s in arrays["meta/seed"]}) if "meta/seed" in arrays else None
    if seeds is not None and "seeds" in attrs["rollout"]:
        attrs["rollout"]["seeds"] = seeds
    prov0 = attrs0.get("provenance") or {}
    attrs["provenance"] = make_provenance(
        argv=None, seed=prov0.get("seed"),
        config={**(prov0.get("config") or {}), "merged_parts": n,
                "rollout": attrs["rollout"]},
        inputs=[str(p) for p in parts])
    return arrays, attrs, parts


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="merge_parts.py", description=__doc__.split("\n\n")[0])
    ap.add_argument("parts_dir", type=Path, help="directory of part-IIII-of-NNNN.zarr results")
    ap.add_argument("output", type=Path, help="merged results dataset (.zarr, .zarr.zip, .h5)")
    ap.add_argument("--force", action="store_true", help="overwrite an existing output")
    args = ap.parse_args(argv)
    try:
        arrays, attrs, parts = merge(args.parts_dir)
        digest = write_dataset(args.output, arrays, attrs, force=args.force)
    except DopplerError as exc:
        print(f"merge_parts.py: error: {exc}", file=sys.stderr)
        return getattr(exc, "exit_code", 1)
    print(json.dumps({"path": str(args.output), "parts": len(parts),
                      "episodes": len(arrays["meta/episode_ends"]), "content_hash": digest}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
