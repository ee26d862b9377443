"""Option diffusion benchmarks: training throughput, decision latency, option quality.

1. **Training throughput** (windows/s) of ``learn.train_diffusion.train_step`` (gather, loss,
   backward, Adam, EMA) at the small and paper presets, a few steps each, on 2 threads (both
   cores) and on 1.
2. **Latency of one decision** on ONE thread (``torch.set_num_threads(1)``): M = 4 and M = 16
   options from one start state, i.i.d. vs diversity-guided (Algorithm 2, zeta = 1), at the
   small preset (the goal: under 50 ms for M = 4) and the paper preset; the small preset's
   M = 4 also with torch's default oneDNN convolutions (the sampler turns them off for small
   batches) as the counterpart of that choice. Median and 90th percentile of repeated calls.
3. **Batched sampling** (options/s), 256 starts x M = 4 per call, 2 threads: the evaluation
   and critic-training path.
4. **Option quality** on Maze2d-medium (with ``--checkpoint`` and ``--dataset``): from
   ``--starts`` random dataset window starts, M options each, i.i.d. vs diversity-guided:
   the share of options whose path crosses no wall (no point of the path, densified 4x
   between steps, inside a wall box) and the share that keeps the ball's 0.1 clearance;
   the tracking error when ``env.track`` executes each option in the simulator from the start's
   sim state (mean over steps and at the end); diversity: the mean pairwise distance of the
   M position paths (mean over steps) and the number of distinct maze cells the M paths visit.

Weights do not change timings, so 1-3 use freshly initialized models; 4 needs a trained one.
Timings report wall time and process CPU time: on a machine shared with other jobs the wall
time also counts waiting for a core (and 2 threads then fight the other jobs for both cores),
while the CPU time of a one-thread call is its own cost.

    .venv/bin/python bench/diffusion.py --quick
    .venv/bin/python bench/diffusion.py --checkpoint RUN/diffusion.pt --dataset DATA.zarr
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from typing import Any

import numpy as np
import torch

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

from doppler_cli.learn.train_diffusion import (  # noqa: E402
    _step_generator,
    make_optimizer,
    resolve_config,
    train_step,
)
from doppler_cli.learn.windows import WindowSampler, window_starts  # noqa: E402
from doppler_cli.models import sampling as S  # noqa: E402
from doppler_cli.models.diffusion import OptionDiffusion  # noqa: E402
from doppler_cli.models.ema import EMA  # noqa: E402
from doppler_cli.models.normalizer import LimitsNormalizer  # noqa: E402

OBS_DIM, ACT_DIM = 4, 2  # maze2d
LATENCY_GOAL_MS = 50.0


def _model(preset: str) -> OptionDiffusion:
    cfg = resolve_config(preset).model_config(OBS_DIM, ACT_DIM, (0, 1))
    torch.manual_seed(0)
    lo = np.array([-1, -1, 0.4, 0.4, -5, -5], float)
    hi = np.array([1, 1, 6.6, 6.6, 5, 5], float)
    return OptionDiffusion(cfg, LimitsNormalizer(lo, hi))


def train_throughput(preset: str, threads: int, steps: int, warmup: int = 2) -> dict[str, Any]:
    torch.set_num_threads(threads)
    tc = resolve_config(preset)
    model = _model(preset).train()
    data = torch.rand(100_000, OBS_DIM + ACT_DIM) * 2 - 1
    sampler = WindowSampler(data, window_starts(np.array([100_000]), tc.horizon), tc.horizon)
    opt = make_optimizer(model, tc.lr)
    ema = EMA(model, tc.ema_decay)
    for k in range(warmup):
        train_step(model, model, opt, ema, sampler, tc.batch_size, _step_generator(0, 0, k))
    t0, c0 = time.perf_counter(), time.process_time()
    for k in range(steps):
        train_step(model, model, opt, ema, sampler, tc.batch_size, _step_generator(0, 0, k))
    dt = (time.perf_counter() - t0) / steps
    cpu = (time.process_time() - c0) / steps
    return {"preset": preset, "threads": threads, "batch": tc.batch_size,
            "params": model.n_parameters(), "s_per_step": dt, "cpu_s_per_step": cpu,
            "windows_per_s": tc.batch_size / dt, "windows_per_cpu_s": tc.batch_size / cpu}


def _timed(fn: Any, repeat: int, warmup: int = 3) -> dict[str, float]:
    """Wall median / p90 / min and CPU-time median of ``fn``, in ms. On one thread the CPU
    time is the call's own cost even when other jobs share the machine (wall time then also
    counts the time the process waited for a core)."""
    for _ in range(warmup):
        fn()
    wall, cpu = [], []
    for _ in range(repeat):
        t0, c0 = time.perf_counter(), time.process_time()
        fn()
        wall.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
    return {"median_ms": 1000 * float(np.median(wall)),
            "p90_ms": 1000 * float(np.percentile(wall, 90)),
            "min_ms": 1000 * float(np.min(wall)), "cpu_ms": 1000 * float(np.median(cpu))}


def latency(preset: str, m: int, method: str, repeat: int, onednn_default: bool = False
            ) -> dict[str, Any]:
    torch.set_num_threads(1)
    model = _model(preset).eval()
    start = torch.tensor([[3.0, 4.0, 0.0, 0.0]])
    gen = torch.Generator().manual_seed(0)
    if method == "iid":
        def fn() -> Any:
            return S.sample_iid(model, start, m, generator=gen)
    else:
        def fn() -> Any:
            return S.sample_diverse(model, start, m, zeta=1.0, generator=gen)
    saved = S._prefer_native_conv
    if onednn_default:
        S._prefer_native_conv = lambda *a: False  # what torch would do by itself
    try:
        times = _timed(fn, repeat)
    finally:
        S._prefer_native_conv = saved
    return {"preset": preset, "M": m, "method": method,
            "convs": "oneDNN (torch default)" if onednn_default else "sampler's choice",
            **times}


def batched(preset: str, method: str, starts: int = 256, m: int = 4, threads: int = 2,
            repeat: int = 2) -> dict[str, Any]:
    torch.set_num_threads(threads)
    model = _model(preset).eval()
    start = torch.tensor([[3.0, 4.0, 0.0, 0.0]]).repeat(starts, 1)
    if method == "iid":
        def fn() -> Any:
            return S.sample_iid(model, start, m)
    else:
        def fn() -> Any:
            return S.sample_diverse(model, start, m)
    times = _timed(fn, repeat, warmup=1)
    return {"preset": preset, "method": method, "starts": starts, "M": m, "threads": threads,
            "options_per_s": starts * m / (times["median_ms"] / 1000),
            "options_per_cpu_s": starts * m / (times["cpu_ms"] / 1000)}


# -- option quality ---------------------------------------------------------------------------
def option_quality(checkpoint: str, dataset: str, n_starts: int, m: int, seed: int,
                   zetas: list[float], threads: int) -> list[dict[str, Any]]:
    from doppler_cli.artifacts import open_dataset
    from doppler_cli.envs import maze2d_layouts as L
    from doppler_cli.envs.maze2d import RADIUS
    from doppler_cli.envs.registry import make
    from doppler_cli.models import load_diffusion

    torch.set_num_threads(threads)
    loaded = load_diffusion(checkpoint)
    model, cfg = loaded.model, loaded.model.config
    with open_dataset(dataset) as ds:
        obs = np.array(ds["data/obs"])
        sim = np.array(ds["data/sim_state"])
        ends = np.array(ds.episode_ends)
        env_id = ds.attrs.get("env_id")
    if env_id != loaded.env_id:
        raise SystemExit(f"dataset env {env_id} != checkpoint env {loaded.env_id}")
    env = make(env_id)
    rng = np.random.default_rng(seed)
    starts = window_starts(ends, cfg.horizon)
    rows = np.sort(rng.choice(starts, size=n_starts, replace=False))
    start_obs = torch.as_tensor(obs[rows])
    pos_ch = list(cfg.position_channels)
    results = []
    for zeta in [0.0, *zetas]:
        method = "iid" if zeta == 0 else "diverse"
        gen = torch.Generator().manual_seed(seed)
        t0 = time.perf_counter()
        chunks = []
        for lo in range(0, n_starts, 250):
            s = start_obs[lo:lo + 250]
            if method == "iid":
                chunks.append(S.sample_iid(model, s, m, generator=gen))
            else:
                chunks.append(S.sample_diverse(model, s, m, zeta=zeta, generator=gen))
        sample_s = time.perf_counter() - t0
        opts = torch.cat(chunks).numpy().astype(np.float64)  # (N, M, H, D)
        pos = opts[..., pos_ch]  # (N, M, H, 2)
        # Walls: densify each segment 4x so a path cannot jump over a corner between steps.
        a, b = pos[:, :, :-1], pos[:, :, 1:]
        frac = np.linspace(0, 1, 5)[:-1]
        dense = a[..., None, :] + (b - a)[..., None, :] * frac[:, None]
        dense = np.concatenate([dense.reshape(*pos.shape[:2], -1, 2), pos[:, :, -1:]], axis=2)
        dist = env.wall_distance(dense.reshape(-1, 2)).reshape(dense.shape[:3])
        crossing = (dist <= 0).any(axis=2)
        clearance_ok = (dist >= RADIUS - 0.02).all(axis=2)
        # Tracking in the simulator from the start's exact sim state.
        plan_obs = opts[..., cfg.act_dim:]
        err_mean, err_end = [], []
        for i in range(n_starts):
            for k in range(m):
                o = env.set_sim_state(sim[rows[i]])
                e = []
                for t in range(cfg.horizon - 1):
                    o, *_ = env.step(env.track(o, plan_obs[i, k, t + 1]))
                    e.append(np.hypot(*(o[:2] - plan_obs[i, k, t + 1, :2])))
                err_mean.append(np.mean(e))
                err_end.append(e[-1])
        # Diversity.
        diff = pos[:, :, None] - pos[:, None, :]
        pair = np.linalg.norm(diff, axis=-1).mean(-1)  # (N, M, M)
        mpd = pair.sum((1, 2)) / (m * (m - 1))
        cells = [len({tuple(c) for c in L.cell_of(pos[i].reshape(-1, 2)).tolist()})
                 for i in range(n_starts)]
        results.append({
            "method": method, "M": m, "starts": n_starts, "zeta": zeta,
            "wall_free": float(1 - crossing.mean()), "clearance_ok": float(clearance_ok.mean()),
            "track_err_mean": float(np.mean(err_mean)), "track_err_end": float(np.mean(err_end)),
            "mean_pairwise_dist": float(mpd.mean()), "distinct_cells": float(np.mean(cells)),
            "sample_s": sample_s,
        })
    env.close()
    return results


def _table(rows: list[dict[str, Any]], cols: list[tuple[str, str, str]]) -> str:
    out = ["| " + " | ".join(h for h, _, _ in cols) + " |",
           "|" + "---|" * len(cols)]
    for r in rows:
        out.append("| " + " | ".join(format(r[k], f) if f else str(r[k]) for _, k, f in cols)
                   + " |")
    return "\n".join(out)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="fewer repetitions")
    ap.add_argument("--checkpoint", help="trained maze2d-medium diffusion.pt (for quality)")
    ap.add_argument("--dataset", help="the maze2d-medium dataset it was trained on")
    ap.add_argument("--starts", type=int, default=1000, help="start states for quality")
    ap.add_argument("--m", type=int, default=4, help="options per start for quality")
    ap.add_argument("--zeta", default="1.0",
                    help="diversity step size(s) for quality, comma-separated (each vs iid)")
    ap.add_argument("--threads", type=int, default=1,
                    help="torch threads for the quality section (1: robust on a shared machine)")
    ap.add_argument("--skip-timing", action="store_true", help="only the quality section")
    ap.add_argument("--json", action="store_true", help="JSON instead of markdown")
    args = ap.parse_args()
    rep = 10 if args.quick else 30
    report: dict[str, Any] = {
        "machine": f"{platform.machine()}, {os.cpu_count()} cores, torch {torch.__version__}",
        "load_before": os.getloadavg(),
    }
    if not args.skip_timing:
        report["train"] = [
            train_throughput("small", 2, 5 if args.quick else 15),
            train_throughput("small", 1, 5 if args.quick else 15),
            train_throughput("paper", 2, 2 if args.quick else 4, warmup=1),
            train_throughput("paper", 1, 2 if args.quick else 4, warmup=1),
        ]
        lat = []
        for preset in ("small", "paper"):
            for m in (4, 16):
                for method in ("iid", "diverse"):
                    lat.append(latency(preset, m, method, rep if preset == "small" else rep // 2))
        lat.append(latency("small", 4, "iid", rep, onednn_default=True))
        lat.append(latency("small", 4, "diverse", rep, onednn_default=True))
        report["latency"] = lat
        report["batched"] = [batched("small", "iid"), batched("small", "diverse"),
                             batched("paper", "iid")]
    if args.checkpoint and args.dataset:
        zetas = [float(z) for z in args.zeta.split(",") if z]
        report["quality"] = option_quality(args.checkpoint, args.dataset, args.starts, args.m,
                                           0, zetas, threads=args.threads)
    report["load_after"] = os.getloadavg()
    if args.json:
        print(json.dumps(report, indent=2))
        return
    print(f"machine: {report['machine']}; load average before {report['load_before']}, "
          f"after {report['load_after']}\n")
    if "train" in report:
        print(_table(report["train"], [("preset", "preset", ""), ("threads", "threads", ""),
                                       ("batch", "batch", ""), ("params", "params", ",d"),
                                       ("s/step (wall)", "s_per_step", ".3f"),
                                       ("windows/s (wall)", "windows_per_s", ",.0f"),
                                       ("CPU s/step", "cpu_s_per_step", ".3f"),
                                       ("windows per CPU s", "windows_per_cpu_s", ",.0f")]))
        print()
        print(_table(report["latency"], [("preset", "preset", ""), ("M", "M", ""),
                                         ("sampling", "method", ""), ("convs", "convs", ""),
                                         ("CPU ms (median)", "cpu_ms", ".1f"),
                                         ("wall ms median", "median_ms", ".1f"),
                                         ("wall min", "min_ms", ".1f"),
                                         ("wall p90", "p90_ms", ".1f")]))
        print()
        print(_table(report["batched"], [("preset", "preset", ""), ("sampling", "method", ""),
                                         ("starts x M", "starts", ""), ("threads", "threads", ""),
                                         ("options/s (wall)", "options_per_s", ",.0f"),
                                         ("options per CPU s", "options_per_cpu_s", ",.0f")]))
        print()
    if "quality" in report:
        print(_table(report["quality"], [
            ("sampling", "method", ""), ("M", "M", ""), ("starts", "starts", ""),
            ("zeta", "zeta", ""), ("wall-free", "wall_free", ".2%"),
            ("0.1 clearance", "clearance_ok", ".2%"),
            ("track err mean", "track_err_mean", ".3f"),
            ("track err end", "track_err_end", ".3f"),
            ("mean pairwise dist", "mean_pairwise_dist", ".3f"),
            ("distinct cells", "distinct_cells", ".2f"), ("sampling s", "sample_s", ".1f")]))


if __name__ == "__main__":
    main()
