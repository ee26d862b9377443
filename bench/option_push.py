"""How much the option model's options push, executed, against the data's own windows.

PushT's score is the push done under φ = ``true``, where the planner executes one of M sampled
options. ``bench/decisions.py --push-rule oracle`` showed the critic's choice among them loses
push; this asks the question one level down: from the same states, how much do the model's
options push at all? For every ``every``-th row of the collection that has a full option
window ahead inside its episode, it compares, over the option's k = H - 1 steps:

- ``data``: R(s_{i+k}) − R(s_i) of the collected window itself (what the data's pusher did),
  and ``data_tracked``: the data's own rows tracked from the same sim state (the check that
  the measurement is fair: tracking is exact, so the two agree);
- ``sample``: the real R gain of the model's options, each tracked in the simulator from the
  row's exact sim state (``env.track`` on its rows, as ``rollout`` executes an option); the
  mean over all M is what a random choice among them gets;
- ``best_of_m``: the mean over starts of the best real gain among the M (the oracle's bound);
- ``by_imagined``: the real gain of the option whose own imagined rows end with the highest R;
- ``imagined``: the mean gain the options' imagined rows promise, and its correlation with
  the real gain over all options;
- with ``--critic``, ``by_critic``: the real gain of the option the critic ranks first under
  φ = ``true`` (Q1, what the planner's argmax takes there), and ``critic_real_corr``, Q's
  correlation with the real gain within each start's M options (the ranking that matters);
- ``speed`` and ``jerk``: the mean step length of the options' imagined agent path and the
  mean length of its second difference, beside the data windows' (``data_speed``,
  ``data_jerk``): how fast and how smoothly the options move, which tracking follows exactly;
- ``moved``: the share of windows in which the block moved at all (real), beside the data's.

Options are drawn i.i.d. (``--zeta 0``) or diversity-guided (Algorithm 2, ``--zeta Z``),
M per start, with one seeded generator. It prints one JSON object.

    .venv/bin/python bench/option_push.py runs/pusht-small-600/data.zarr \\
        runs/pusht-small-600/seed-0/diffusion.pt --starts 400 --m 4
"""

from __future__ import annotations

import argparse
import json
import sys

import numpy as np
import torch

from doppler_cli.artifacts import open_dataset
from doppler_cli.envs.registry import make
from doppler_cli.envs.registry import task_reward as env_task_reward
from doppler_cli.errors import InputError
from doppler_cli.learn.windows import window_starts
from doppler_cli.models.checkpoint import load_diffusion
from doppler_cli.models.critic import load_critic, score
from doppler_cli.models.sampling import sample_diverse, sample_iid

BLOCK = slice(2, 5)  # PushT obs: agent xy, block xy, block angle


def path_speed(rows: np.ndarray) -> float:
    """Mean agent step length of obs rows (..., H, obs_dim)."""
    return float(np.linalg.norm(np.diff(rows[..., :2], axis=-2), axis=-1).mean())


def path_jerk(rows: np.ndarray) -> float:
    """Mean length of the agent path's second difference (how much each step turns or
    changes speed)."""
    return float(np.linalg.norm(np.diff(rows[..., :2], 2, axis=-2), axis=-1).mean())


def within_start_corr(a: np.ndarray, b: np.ndarray) -> float:
    """Correlation of a and b (B, M) after removing each start's mean: how well a ranks
    the M options of one start by b, pooled over starts."""
    a = a - a.mean(axis=1, keepdims=True)
    b = b - b.mean(axis=1, keepdims=True)
    return float((a * b).sum() / np.sqrt((a * a).sum() * (b * b).sum()))


def option_push(data: str, diffusion: str, starts: int, m: int, zeta: float, every: int,
                seed: int, critic: str | None = None) -> dict[str, object]:
    """The comparison above, on the first ``starts`` window starts of ``data``."""
    with open_dataset(data) as ds:
        env_id = str(ds.attrs["env_id"])
        reward = env_task_reward(env_id)
        if reward is None:
            raise SystemExit(f"{data}: env {env_id} has no task reward to measure a push by")
        if "data/sim_state" not in ds:
            raise SystemExit(f"{data}: no data/sim_state to start the options from (a "
                             "collected dataset has one)")
        # the checkpoint must be this env's (exit 2 with its path otherwise)
        model = load_diffusion(diffusion, env_id=env_id).model.eval()
        cfg = model.config
        k = cfg.horizon - 1
        ends = np.asarray(ds["meta/episode_ends"], dtype=np.int64)
        rows = window_starts(ends, cfg.horizon)  # every option-long window of one episode
        rows = rows[rows % every == 0][:starts]
        if len(rows) == 0:
            raise SystemExit(f"{data}: no episode is longer than an option ({k} steps)")
        need = int(rows[-1]) + k + 1
        obs = np.asarray(ds["data/obs"][:need], dtype=np.float64)
        sim = np.asarray(ds["data/sim_state"][:need], dtype=np.float64)
    gen = torch.Generator().manual_seed(seed)
    start = torch.as_tensor(obs[rows], dtype=torch.float32)
    if zeta > 0:
        trajs = sample_diverse(model, start, m, zeta=zeta, generator=gen)
    else:
        with torch.no_grad():
            trajs = sample_iid(model, start, m, generator=gen)
    imagined_rows = trajs.detach().numpy()[..., cfg.act_dim:].astype(np.float64)  # (B, M, H, obs)
    data_rows = np.stack([obs[i:i + k + 1] for i in rows])  # (B, H, obs)
    env = make(env_id)
    env.reset(seed=0)

    def executed(i: int, path: np.ndarray) -> np.ndarray:
        """The obs (2, obs_dim) at row i's sim state and after tracking ``path``'s rows 1..k
        from it."""
        first = o = env.set_sim_state(sim[i])
        for t in range(1, cfg.horizon):
            o = env.step(env.track(o, path[t]))[0]
        return np.stack([first, o])

    ran = np.array([[executed(i, imagined_rows[b, j]) for j in range(m)]
                    for b, i in enumerate(rows)])  # (B, M, 2, obs)
    data_ran = np.array([executed(i, data_rows[b]) for b, i in enumerate(rows)])  # (B, 2, obs)
    env.close()

    def push(first: np.ndarray, last: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """R gain and whether the block moved at all, from first to last obs rows."""
        moved = np.abs(last[..., BLOCK] - first[..., BLOCK]).max(axis=-1) > 1e-3
        return reward(last) - reward(first), moved

    real, moved = push(ran[..., 0, :], ran[..., 1, :])
    data_tracked = push(data_ran[:, 0], data_ran[:, 1])[0]
    data_gain, data_moved = push(data_rows[:, 0], data_rows[:, -1])
    imagined = push(imagined_rows[:, :, 0], imagined_rows[:, :, -1])[0]
    pick = imagined.argmax(axis=1)
    out: dict[str, object] = {}
    if critic is not None:
        q = score(load_critic(critic, env_id=env_id).critic, start, "true",
                  trajs.detach()).detach().numpy()
        out = {"critic": critic,
               "by_critic": round(float(real[np.arange(len(rows)), q.argmax(axis=1)].mean()), 5),
               "critic_real_corr": round(within_start_corr(q, real), 3)}
    return {
        "data": data, "diffusion": diffusion, "starts": len(rows), "m": m, "zeta": zeta,
        "k": k, "seed": seed,
        "data_gain": round(float(data_gain.mean()), 5),
        "data_tracked": round(float(data_tracked.mean()), 5),
        "sample_gain": round(float(real.mean()), 5),
        "best_of_m": round(float(real.max(axis=1).mean()), 5),
        "by_imagined": round(float(real[np.arange(len(rows)), pick].mean()), 5),
        "imagined_gain": round(float(imagined.mean()), 5),
        "imagined_real_corr": round(float(np.corrcoef(imagined.ravel(), real.ravel())[0, 1]), 3),
        "speed": round(path_speed(imagined_rows), 3), "data_speed": round(path_speed(data_rows), 3),
        "jerk": round(path_jerk(imagined_rows), 3), "data_jerk": round(path_jerk(data_rows), 3),
        "imagined_real_corr_within": round(within_start_corr(imagined, real), 3),
        "moved": round(float(moved.mean()), 3), "data_moved": round(float(data_moved.mean()), 3),
        **out,
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("data", help="a collected PushT dataset (with data/sim_state)")
    ap.add_argument("diffusion", help="the option diffusion checkpoint (train-diffusion)")
    ap.add_argument("--starts", type=int, default=400, help="window starts measured")
    ap.add_argument("--m", type=int, default=4, help="options sampled per start")
    ap.add_argument("--zeta", type=float, default=0.0,
                    help="diversity guidance scale (0: i.i.d. options)")
    ap.add_argument("--every", type=int, default=97, help="use every N-th row as a start")
    ap.add_argument("--seed", type=int, default=0, help="the sampler's generator seed")
    ap.add_argument("--critic", help="a critic checkpoint (train-critic) whose choice under "
                    "φ = true to measure beside the others")
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    try:
        result = option_push(args.data, args.diffusion, args.starts, args.m, args.zeta,
                             args.every, args.seed, args.critic)
    except InputError as exc:  # a checkpoint of another env or shape: one line, exit 2
        print(f"option_push.py: {exc}", file=sys.stderr)
        return 2
    print(json.dumps(result))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
