"""How far the PushT push gets, per episode, in a dataset or a rollout: the Table II score.

For each file (a collected PushT dataset or rollout results), each episode's R at its first
row and its max R over the episode, with R = clip(coverage / 0.95, 0, 1)
(:func:`doppler_cli.envs.pusht.task_reward`, the report's score). A collection's figure is
what the offline data demonstrates, the bar a learned push is measured against.

    .venv/bin/python bench/push_score.py runs/pusht-small-600/data.zarr \\
        runs/pusht-phw2-dist/seed-0/rollout-doppler.zarr
"""

from __future__ import annotations

import argparse
import json

import numpy as np

from doppler_cli.artifacts import open_dataset
from doppler_cli.envs.pusht import task_reward


def push_score(path: str) -> dict[str, float | int | str]:
    """Episodes, mean steps, mean R at the start, mean max R, share of episodes past 0.5."""
    with open_dataset(path) as ds:
        if ds.attrs.get("env_id") != "pusht":
            raise SystemExit(f"{path}: not a PushT file (env {ds.attrs.get('env_id')!r})")
        r = task_reward(np.asarray(ds["data/obs"], dtype=np.float64))
        ends = np.asarray(ds["meta/episode_ends"], dtype=np.int64)
    starts = np.r_[0, ends[:-1]]
    best = np.array([r[a:b].max() for a, b in zip(starts, ends, strict=True)])
    return {"path": path, "episodes": len(ends),
            "mean_steps": round(float(np.mean(ends - starts)), 1),
            "start_R": round(float(r[starts].mean()), 3), "max_R": round(float(best.mean()), 3),
            "share_max_R_over_0.5": round(float((best > 0.5).mean()), 3)}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("files", nargs="+", help="PushT datasets or rollout results")
    for path in ap.parse_args(argv).files:
        print(json.dumps(push_score(path)))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
