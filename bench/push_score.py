"""How far the PushT push gets, per episode, in a dataset or a rollout: the Table II score.

For each file (a collected PushT dataset or rollout results), each episode's R at its first
row and its max R over the episode, with R = clip(coverage / 0.95, 0, 1)
(:func:`doppler_cli.envs.pusht.task_reward`, the report's score). A collection's figure is
what the offline data demonstrates, the bar a learned push is measured against. For rollout
results, also the push phase of the satisfied episodes: the step at which the labelled rows
progressed φ to ``true``, the max R before it, and the gain max R after it − R at it (what
the planner's push under φ = ``true`` added in the steps left). ``block_dist`` is the mean
distance from the agent to the block's position (obs columns 0-1 and 2-3, units of the
512-wide table) over a collection's rows; for rollouts, ``block_dist_at`` is that distance at
the step φ became ``true`` and ``block_dist_after`` its mean over the steps after it (how
much of the push phase the agent spends near the block).

    .venv/bin/python bench/push_score.py runs/pusht-small-600/data.zarr \\
        runs/pusht-phw2-dist/seed-0/rollout-doppler.zarr
"""

from __future__ import annotations

import argparse
import json

import numpy as np

from doppler_cli.artifacts import open_dataset
from doppler_cli.envs.pusht import task_reward
from doppler_cli.evaluation.videos import formula_trace
from doppler_cli.ltl import TRUE, Formula, parse


def push_score(path: str) -> dict[str, float | int | str]:
    """Episodes, mean steps, mean R at the start, mean max R, share of episodes past 0.5."""
    with open_dataset(path) as ds:
        if ds.attrs.get("env_id") != "pusht":
            raise SystemExit(f"{path}: not a PushT file (env {ds.attrs.get('env_id')!r})")
        obs = np.asarray(ds["data/obs"], dtype=np.float64)
        r = task_reward(obs)
        dist = np.linalg.norm(obs[:, 0:2] - obs[:, 2:4], axis=1)
        ends = np.asarray(ds["meta/episode_ends"], dtype=np.int64)
        rollout = "meta/formula" in ds
        if rollout:
            props = list(ds.attrs["propositions"])
            labels = np.asarray(ds["data/labels"], dtype=bool)
            formulas = [str(f) for f in ds["meta/formula"]]
            verdicts = [str(v) for v in ds["meta/verdict"]]
    starts = np.r_[0, ends[:-1]]
    best = np.array([r[a:b].max() for a, b in zip(starts, ends, strict=True)])
    out: dict[str, float | int | str] = {
        "path": path, "episodes": len(ends),
        "mean_steps": round(float(np.mean(ends - starts)), 1),
        "start_R": round(float(r[starts].mean()), 3), "max_R": round(float(best.mean()), 3),
        "share_max_R_over_0.5": round(float((best > 0.5).mean()), 3)}
    if not rollout:
        out["block_dist"] = round(float(dist.mean()), 1)
    else:
        phase = [push_phase(r[a:b], dist[a:b], labels[a:b], parse(f, props), props)
                 for a, b, f, v in zip(starts, ends, formulas, verdicts, strict=True)
                 if v == "satisfied"]
        phase = [x for x in phase if x is not None]
        if phase:
            t, before, gain, left, d_at, d_after = np.array(phase, dtype=np.float64).T
            out.update({"satisfied": len(phase), "satisfied_at_step": round(float(t.mean()), 1),
                        "steps_left": round(float(left.mean()), 1),
                        "max_R_before": round(float(before.mean()), 3),
                        "R_gain_after": round(float(gain.mean()), 3),
                        "block_dist_at": round(float(d_at.mean()), 1),
                        "block_dist_after": round(float(np.nanmean(d_after)), 1)})
    return out


def push_phase(r: np.ndarray, dist: np.ndarray, labels: np.ndarray, phi: Formula,
               props: list[str]) -> tuple[int, float, float, int, float, float] | None:
    """(step φ became true, max R up to it, max R after it − R at it, steps after it, the
    agent's distance to the block at it, and its mean after it; NaN when no step is left)."""
    t = next((i for i, f in enumerate(formula_trace(phi, labels, props)) if f == TRUE), None)
    if t is None:
        return None
    after = float(dist[t + 1:].mean()) if len(dist) > t + 1 else float("nan")
    return (t, float(r[:t + 1].max()), float(r[t:].max() - r[t]), len(r) - t, float(dist[t]),
            after)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("files", nargs="+", help="PushT datasets or rollout results")
    for path in ap.parse_args(argv).files:
        print(json.dumps(push_score(path)))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
