"""LTL benchmarks: closure construction, progression throughput, vectorized table lookup.

    python bench/ltl.py            # markdown table on stdout
    python bench/ltl.py --json     # one JSON object on stdout

Goals (one core): closure of the 160 Maze2d training formulas < 1 s; table lookup > 10M
steps/s.  The task set is ``maze2d_task_set(seed=0)``, the one the project's task files use.
"""

from __future__ import annotations

import argparse
import json
import platform
import random
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from doppler_cli.ltl import (  # noqa: E402
    MAZE2D_PROPOSITIONS,
    build_closure,
    clear_progress_cache,
    maze2d_task_set,
    progress,
    progress_naive,
)


def best_of(fn, repeats: int) -> float:
    """Best wall time of ``repeats`` calls (the least disturbed run)."""
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def random_traces(n_steps: int, seed: int) -> list[frozenset[str]]:
    """Exclusive assignments (at most one region at a time), as the Maze2d labeler gives."""
    rng = random.Random(seed)
    choices = [frozenset()] + [frozenset((p,)) for p in MAZE2D_PROPOSITIONS]
    # empty most of the time, as in a real trajectory
    return [rng.choice(choices) if rng.random() < 0.3 else choices[0] for _ in range(n_steps)]


def run_progression(step, tasks, trace, seed: int) -> int:
    """Progress from random tasks along ``trace``, restarting at true/false."""
    rng = random.Random(seed)
    f = rng.choice(tasks)
    for sigma in trace:
        f = step(f, sigma)
        if f.is_const:
            f = rng.choice(tasks)
    return len(trace)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    ap.add_argument("--lookups", type=int, default=10_000_000, help="table lookups to time")
    ap.add_argument("--steps", type=int, default=200_000, help="progression steps to time")
    args = ap.parse_args(argv)

    rows: list[tuple[str, str, str]] = []
    out: dict[str, object] = {"python": platform.python_version(), "numpy": np.__version__}

    # --- task set and closure (cold: memo and normal-form caches cleared each time)
    t_tasks = best_of(lambda: maze2d_task_set(0), 3)
    train, test = maze2d_task_set(0)

    def cold_closure():
        clear_progress_cache()
        return build_closure(train, MAZE2D_PROPOSITIONS)

    t_closure = best_of(cold_closure, 5)
    cl = cold_closure()
    summary = cl.summary()
    t_closure_all = best_of(
        lambda: (clear_progress_cache(), build_closure(train, MAZE2D_PROPOSITIONS, "all")), 3
    )
    cl_all = build_closure(train, MAZE2D_PROPOSITIONS, "all")
    out.update(
        task_set_s=t_tasks,
        closure_s=t_closure,
        closure_all_s=t_closure_all,
        closure=summary,
        closure_all_formulas=len(cl_all),
    )
    rows.append(("task set (200 sampled, split 160/40)", f"{t_tasks * 1e3:.1f} ms", ""))
    rows.append((
        f"closure, 160 train tasks, exclusive ({summary['assignments']} assignments)",
        f"{t_closure * 1e3:.1f} ms",
        f"{summary['formulas']} formulas; goal < 1 s",
    ))
    rows.append((
        f"closure, 160 train tasks, all ({len(cl_all.assignments)} assignments)",
        f"{t_closure_all * 1e3:.1f} ms",
        f"{len(cl_all)} formulas",
    ))

    # --- progression throughput on random traces
    trace = random_traces(args.steps, seed=1)
    run_progression(progress, train, trace, seed=2)  # warm the memo
    t_memo = best_of(lambda: run_progression(progress, train, trace, seed=2), 3)
    n_naive = max(args.steps // 10, 1000)
    t_naive = best_of(lambda: run_progression(progress_naive, train, trace[:n_naive], seed=2), 3)
    memo_rate, naive_rate = args.steps / t_memo, n_naive / t_naive
    out.update(progress_memo_steps_per_s=memo_rate, progress_naive_steps_per_s=naive_rate)
    rows.append(("progress (memoized, warm)", f"{memo_rate / 1e6:.2f} M steps/s",
                 f"{memo_rate / naive_rate:.0f}x naive"))
    rows.append(("progress_naive (no memo, no caches)", f"{naive_rate / 1e3:.1f} k steps/s", ""))

    # --- vectorized table lookup
    rng = np.random.default_rng(0)
    f_idx = rng.integers(0, len(cl), size=args.lookups, dtype=np.int64)
    a_idx = rng.integers(0, len(cl.assignments), size=args.lookups, dtype=np.int64)
    t_lookup = best_of(lambda: cl.lookup(f_idx, a_idx), 5)
    lookup_rate = args.lookups / t_lookup
    out.update(lookup_steps_per_s=lookup_rate, lookups=args.lookups)
    rows.append((f"table lookup, {args.lookups:.0e} random (formula, assignment)",
                 f"{lookup_rate / 1e6:.0f} M steps/s", "goal > 10 M steps/s"))

    # --- what the critic does per batch: labels -> option reward, next formula, done
    B, T, P = 512, 31, len(MAZE2D_PROPOSITIONS)
    region = rng.integers(0, P + 1, size=(B, T))
    labels = np.zeros((B, T, P), dtype=np.uint8)
    bb, tt = np.nonzero(region)
    labels[bb, tt, region[bb, tt] - 1] = 1
    start = rng.integers(0, len(cl), size=B)
    t_opt = best_of(lambda: cl.option_reward(start, labels, 0.997), 20)
    out.update(option_reward_batch_s=t_opt, option_reward_batch=[B, T])
    rows.append((f"option_reward from labels, batch {B} x {T} steps", f"{t_opt * 1e3:.2f} ms",
                 f"{B * T / t_opt / 1e6:.1f} M steps/s"))

    if args.json:
        print(json.dumps(out, sort_keys=True))
    else:
        print(f"LTL benchmarks (Python {out['python']}, numpy {out['numpy']}, one core)\n")
        print("| benchmark | result | note |")
        print("|---|---|---|")
        for name, value, note in rows:
            print(f"| {name} | {value} | {note} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
