"""How closely each env's tracking controller follows a planned row, measured on collected data.

The planner executes an option by asking ``env.track(obs, next planned obs)`` for the action
of each step. A controller that lags its plan delivers less motion than the option promised,
which the critic never sees (it scores imagined rows). This replays collected transitions:
from a row's exact sim state, one step with ``track(obs, next row's obs)``, and the distance
from where the robot (PushT: the agent) ends to where the data's next row is, beside the
data's own step length and the same error for the data's recorded action (the replay check:
it is ~0 when the sim state restores exactly).

    .venv/bin/python bench/tracking.py runs/pusht-small-600/data.zarr \\
        runs/maze2d-medium-s0/data.zarr runs/quadruped-office/data.zarr
"""

from __future__ import annotations

import argparse
import json

import numpy as np

from doppler_cli.artifacts import open_dataset
from doppler_cli.envs.registry import make


def tracking_error(path: str, rows: int = 3000, every: int = 3) -> dict[str, float | int | str]:
    """Mean data step, mean one-step tracking error and the replay error of the data's action,
    over every ``every``-th transition of the first ``rows`` rows (episode ends skipped)."""
    with open_dataset(path) as ds:
        if "data/sim_state" not in ds:
            raise SystemExit(f"{path}: no data/sim_state to replay from (a collected dataset "
                             "has one)")
        env_id = str(ds.attrs["env_id"])
        obs = np.asarray(ds["data/obs"][:rows], dtype=np.float64)
        sim = np.asarray(ds["data/sim_state"][:rows], dtype=np.float64)
        act = np.asarray(ds["data/action"][:rows], dtype=np.float64)
        ends = set(np.asarray(ds["meta/episode_ends"], dtype=np.int64).tolist())
    env = make(env_id)
    env.reset(seed=0)
    step, track, replay = [], [], []
    for i in range(0, len(obs) - 1, every):
        if i + 1 in ends:
            continue
        o = env.set_sim_state(sim[i])
        reached = env.step(env.track(o, obs[i + 1]))[0]
        env.set_sim_state(sim[i])
        replayed = env.step(act[i])[0]
        step.append(np.linalg.norm(obs[i + 1, :2] - obs[i, :2]))
        track.append(np.linalg.norm(reached[:2] - obs[i + 1, :2]))
        replay.append(np.linalg.norm(replayed[:2] - obs[i + 1, :2]))
    env.close()
    mean_step, mean_track = float(np.mean(step)), float(np.mean(track))
    return {"path": path, "env": env_id, "transitions": len(step),
            "mean_step": round(mean_step, 4), "track_error": round(mean_track, 4),
            "track_error_share": round(mean_track / mean_step, 4),
            "replay_error": float(f"{np.mean(replay):.3g}")}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("files", nargs="+", help="collected datasets (with data/sim_state)")
    ap.add_argument("--rows", type=int, default=3000, help="rows read from each file")
    ap.add_argument("--every", type=int, default=3, help="use every N-th transition")
    args = ap.parse_args(argv)
    for path in args.files:
        print(json.dumps(tracking_error(path, args.rows, args.every)))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
