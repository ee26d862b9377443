"""Training step time of the option diffusion model and the critic, old code against new.

At the small preset's shapes (Maze2d-medium: obs 4, act 2; train-diffusion ``--preset small``:
windows of 32, T = 16, a 16-wide U-Net, batch 256; train-critic ``--preset small``: batch 256,
M = 16, a 2,048-state bank, 256-256 MLPs, the R-GCN over the closure of the 160 Maze2d train
formulas) on a labelled Maze2d-medium dataset collected here (``--collect`` steps).

The critic's proposals come from a cheap stand-in proposer (uniform noise drawn from the
fill's generator), not the diffusion sampler: what is timed is the critic's own step (targets,
losses, backward, Adam, Polyak, the held-out evaluation at each metrics record), not the
sampler (``bench/diffusion.py`` times that).

Every measurement is one ``train()`` call of the trainer (``--steps`` steps, its summary's
seconds: the frame, metrics records and all) in a fresh subprocess that imports either the
current tree or the base tree (``PYTHONPATH=BASE``, a ``git worktree`` of ``--base``), old and
new alternating ``--repeats`` times. Reported: steps per second (median) and the ratio new/old;
one thread against two; two seeds as two processes at once (one thread each) against one
after the other (two threads each), wall time of the pair. The checkpoints the old and the new
code write for the same seed are compared with ``doppler diff`` (exactness of the speedup).

    git worktree add --detach /tmp/train-base BASE_COMMIT
    .venv/bin/python bench/train.py --base-tree /tmp/train-base
    .venv/bin/python bench/train.py --base-tree /tmp/train-base --what critic \
        --thread-counts 1 --repeats 4 --skip-seeds
    .venv/bin/python bench/train.py --profile diffusion --threads 1   # cProfile + torch table
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parent.parent
TASKS = REPO / "data" / "tasks" / "maze2d-until-train.txt"
PY = sys.executable


# -- inputs -------------------------------------------------------------------------------------
def setup(work: Path, collect_steps: int) -> None:
    """A labelled Maze2d-medium dataset and the closure of the train formulas in ``work``."""
    if (work / "maze.zarr").exists() and (work / "closure.json").exists():
        return
    from doppler_cli.artifacts import write_dataset
    from doppler_cli.envs.collect import collect
    from doppler_cli.envs.registry import make
    from doppler_cli.ltl import build_closure

    work.mkdir(parents=True, exist_ok=True)
    col = collect("maze2d-medium", steps=collect_steps, seed=0)
    env = make("maze2d-medium")
    spec = env.region_spec
    env.close()
    arrays = dict(col.arrays)
    arrays["data/labels"] = spec.label(arrays["data/obs"])
    write_dataset(work / "maze.zarr", arrays, {**col.attrs, "propositions": spec.propositions,
                                               "regions": spec.to_dict()})
    tasks = [ln.strip() for ln in TASKS.read_text().splitlines()
             if ln.strip() and not ln.startswith("#")]
    closure = build_closure(tasks, spec.propositions)
    (work / "closure.json").write_text(json.dumps(closure.to_json_dict()))


# -- one measurement (in the subprocess) ---------------------------------------------------------
def noise_proposer(horizon: int, dim: int):
    """Uniform [-1, 1] options from the caller's generator: a stand-in for the sampler."""
    import torch

    def propose(start_obs, m, generator):
        return torch.rand((start_obs.shape[0], m, horizon, dim), generator=generator) * 2 - 1

    return propose


def worker(what: str, work: Path, steps: int, threads: int, seed: int, out: Path,
           extra: dict[str, Any]) -> dict[str, Any]:
    """Train ``what`` for ``steps`` steps with the importable doppler_cli; its summary."""
    import torch

    import doppler_cli

    torch.set_num_threads(threads)
    if what == "diffusion":
        from doppler_cli.learn.train_diffusion import DiffusionTrainer as trainer_cls
    else:
        from doppler_cli.learn.train_critic import CriticTrainer as trainer_cls
    # The steps' own wall and CPU seconds (process CPU: all of torch's threads), without the
    # setup and the frame around them: on a loaded machine the CPU time is the robust one.
    clock = {"wall": 0.0, "cpu": 0.0, "n": 0}
    real_step = trainer_cls.step

    def timed_step(self, step):
        w, c = time.perf_counter(), time.process_time()
        loss = real_step(self, step)
        clock["wall"] += time.perf_counter() - w
        clock["cpu"] += time.process_time() - c
        clock["n"] += 1
        return loss

    trainer_cls.step = timed_step
    if what == "diffusion":
        from doppler_cli.learn.train_diffusion import load_training_data, resolve_config, train

        data = load_training_data(work / "maze.zarr")
        cfg = resolve_config("small", {"steps": steps, **extra})
        summary = train(data, cfg, out, seed=seed, force=True, show_progress=False,
                        threads=threads)
    else:
        from doppler_cli.learn.train_critic import (
            load_closure,
            load_critic_data,
            resolve_config,
            train,
        )

        data = load_critic_data(work / "maze.zarr")
        closure, _ = load_closure(work / "closure.json")
        cfg = resolve_config("small", {"steps": steps, **extra})
        horizon = 32
        summary = train(data, closure, cfg, out, proposer=noise_proposer(horizon, 6),
                        horizon=horizon, seed=seed, force=True, show_progress=False,
                        threads=threads)
    assert summary is not None
    return {"code": str(Path(doppler_cli.__file__).parent.parent), "what": what,
            "steps": steps, "threads": threads, "elapsed_s": summary["elapsed_s"],
            "steps_per_s": steps / summary["elapsed_s"],
            "step_wall_ms": 1e3 * clock["wall"] / clock["n"],
            "step_cpu_ms": 1e3 * clock["cpu"] / clock["n"], "output": str(out)}


def spawn(tree: Path | None, what: str, work: Path, steps: int, threads: int, seed: int,
          out: Path, extra: dict[str, Any] | None = None) -> subprocess.Popen:
    env = dict(os.environ)
    env.pop("PYTHONPATH", None)
    if tree is not None:
        env["PYTHONPATH"] = str(tree)
    env["OMP_NUM_THREADS"] = str(threads)
    cmd = [PY, __file__, "--worker", what, "--work", str(work), "--steps", str(steps),
           "--threads", str(threads), "--seed", str(seed), "--out", str(out),
           "--extra", json.dumps(extra or {})]
    return subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, text=True, cwd="/")


def result(proc: subprocess.Popen) -> dict[str, Any]:
    stdout, _ = proc.communicate()
    if proc.returncode != 0:
        raise SystemExit(f"worker failed ({proc.returncode})")
    return json.loads(stdout.strip().splitlines()[-1])


def measure(tree: Path | None, *args: Any, **kw: Any) -> dict[str, Any]:
    return result(spawn(tree, *args, **kw))


def doppler_diff(a: str, b: str) -> bool:
    proc = subprocess.run([str(Path(PY).parent / "doppler"), "diff", "-q", a, b])
    return proc.returncode == 0


# -- the comparison -----------------------------------------------------------------------------
def compare(args: argparse.Namespace) -> dict[str, Any]:
    work, base = Path(args.work), Path(args.base_tree) if args.base_tree else None
    new_tree = Path(args.new_tree) if args.new_tree else None
    setup(work, args.collect)
    report: dict[str, Any] = {"base_tree": str(base), "new_tree": str(new_tree or REPO),
                              "steps": args.steps,
                              "repeats": args.repeats, "collect": args.collect,
                              "cpus": os.cpu_count(), "torch_threads": {}}
    if base is not None:
        head = subprocess.run(["git", "-C", str(base), "rev-parse", "HEAD"],
                              capture_output=True, text=True).stdout.strip()
        report["base_commit"] = head
    for what in args.what:
        steps = args.steps
        row: dict[str, Any] = {}
        for threads in args.thread_counts:
            old, new = [], []
            for r in range(args.repeats):
                if base is not None:
                    old.append(measure(base, what, work, steps, threads, 0,
                                       work / f"{what}-old-{threads}-{r}.pt"))
                new.append(measure(new_tree, what, work, steps, threads, 0,
                                   work / f"{what}-new-{threads}-{r}.pt"))
                print(f"{what} threads={threads} repeat {r}: "
                      + (f"old {old[-1]['step_cpu_ms']:.1f} " if old else "")
                      + f"new {new[-1]['step_cpu_ms']:.1f} CPU ms/step", file=sys.stderr)
            cell: dict[str, Any] = {}
            for key in ("steps_per_s", "step_wall_ms", "step_cpu_ms"):
                cell[f"new_{key}"] = statistics.median(x[key] for x in new)
                if old:
                    cell[f"old_{key}"] = statistics.median(x[key] for x in old)
            if old:
                cell["speedup_steps_per_s"] = cell["new_steps_per_s"] / cell["old_steps_per_s"]
                cell["speedup_step_cpu"] = cell["old_step_cpu_ms"] / cell["new_step_cpu_ms"]
                cell["checkpoints_equal"] = doppler_diff(old[-1]["output"], new[-1]["output"])
                if len(old) > 1:  # is the base itself reproducible at this thread count?
                    cell["old_repeats_equal"] = doppler_diff(old[0]["output"], old[1]["output"])
            row[f"threads_{threads}"] = cell
        if "threads_1" in row and "threads_2" in row:
            row["two_threads_over_one"] = (row["threads_1"]["new_step_wall_ms"]
                                           / row["threads_2"]["new_step_wall_ms"])
        if args.skip_seeds:
            report[what] = row
            continue
        # Two seeds: at once as two one-thread processes, or one after the other on 2 threads.
        t0 = time.perf_counter()
        procs = [spawn(None, what, work, steps, 1, s, work / f"{what}-par-{s}.pt")
                 for s in (0, 1)]
        for p in procs:
            result(p)
        par = time.perf_counter() - t0
        t0 = time.perf_counter()
        for s in (0, 1):
            measure(None, what, work, steps, 2, s, work / f"{what}-seq-{s}.pt")
        seq = time.perf_counter() - t0
        row["two_seeds"] = {"parallel_1_thread_each_s": round(par, 2),
                            "sequential_2_threads_s": round(seq, 2),
                            "sequential_over_parallel": seq / par}
        print(f"{what} two seeds: parallel {par:.1f} s, sequential {seq:.1f} s",
              file=sys.stderr)
        report[what] = row
    return report


# -- profile ------------------------------------------------------------------------------------
def profile(args: argparse.Namespace) -> None:
    """cProfile (by own time) and torch.profiler (by op) of ``--steps`` steps in-process."""
    import cProfile
    import pstats

    import torch
    from torch.profiler import ProfilerActivity
    from torch.profiler import profile as tprofile

    work = Path(args.work)
    setup(work, args.collect)
    out = work / f"{args.profile}-prof.pt"
    worker(args.profile, work, 5, args.threads, 0, out, {})  # warm up imports and caches
    pr = cProfile.Profile()
    pr.enable()
    t0 = time.perf_counter()
    worker(args.profile, work, args.steps, args.threads, 0, out, {})
    print(f"cProfile run: {time.perf_counter() - t0:.2f} s for {args.steps} steps")
    pr.disable()
    pstats.Stats(pr).sort_stats("tottime").print_stats(25)
    with tprofile(activities=[ProfilerActivity.CPU]) as prof:
        worker(args.profile, work, args.steps, args.threads, 0, out, {})
    print(prof.key_averages().table(sort_by="self_cpu_time_total", row_limit=30))
    del torch


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--base-tree", help="a git worktree of the base commit (old code)")
    ap.add_argument("--new-tree", help="the new code's tree (default: this one)")
    ap.add_argument("--work", default="/tmp/bench-train", help="inputs and outputs")
    ap.add_argument("--collect", type=int, default=20_000, help="dataset steps")
    ap.add_argument("--steps", type=int, default=40, help="steps per measurement")
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--what", nargs="+", default=["diffusion", "critic"],
                    choices=["diffusion", "critic"])
    ap.add_argument("--threads", type=int, default=1, help="--profile's thread count")
    ap.add_argument("--thread-counts", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--skip-seeds", action="store_true", help="no two-seed measurement")
    ap.add_argument("--json", action="store_true", help="print the report as JSON")
    ap.add_argument("--profile", choices=["diffusion", "critic"])
    ap.add_argument("--worker", choices=["diffusion", "critic"], help=argparse.SUPPRESS)
    ap.add_argument("--seed", type=int, default=0, help=argparse.SUPPRESS)
    ap.add_argument("--out", help=argparse.SUPPRESS)
    ap.add_argument("--extra", default="{}", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.worker:
        print(json.dumps(worker(args.worker, Path(args.work), args.steps, args.threads,
                                args.seed, Path(args.out), json.loads(args.extra))))
        return
    if args.profile:
        profile(args)
        return
    report = compare(args)
    print(json.dumps(report, indent=2))


if __name__ == "__main__":
    main()
