"""Benchmarks of the option critic, on a labelled Maze2d-medium dataset.

Three sections, all in one process on the same machine state:

``table``
    Reward precomputation: every k-step window of the dataset against every formula of the
    training closure (rewards, dones, φ_k) with ``learn.transitions.TransitionTable``, timed,
    against the reference's way (a Python progression per window and formula, timed on a
    sample and extrapolated).
``throughput``
    Critic training throughput with ``--targets fresh`` vs ``--targets bank`` at the small
    preset's batch and M, in the same run: fresh for a few steps, the bank for a few hundred
    (its fills timed separately), and the small preset's end-to-end time projected from both.
``quality``
    Held-out agreement: fresh and bank trained with identical settings and seed (so the same
    held-out episodes and pairs) for the same number of steps at a reduced scale (fresh is too
    slow at the preset's scale on a CPU); on held-out (window, formula) pairs whose outcome
    the dataset decides, the share where sign(Q1) equals the sign of the Monte-Carlo return.

    .venv/bin/python bench/critic.py --dataset D.zarr --closure C.json --diffusion P.pt
    .venv/bin/python bench/critic.py ... --only throughput --threads 1 --json
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch

from doppler_cli.learn.train_critic import (
    check_inputs,
    load_closure,
    load_critic_data,
    resolve_config,
    train,
)
from doppler_cli.learn.transitions import TransitionTable
from doppler_cli.learn.windows import window_starts
from doppler_cli.ltl import option_reward
from doppler_cli.models.checkpoint import load_diffusion


def _load(args: argparse.Namespace) -> dict[str, Any]:
    data = load_critic_data(args.dataset)
    closure, closure_hash = load_closure(args.closure)
    loaded = load_diffusion(args.diffusion, env_id=data.base.env_id)
    return {"data": data, "closure": closure, "model": loaded.model,
            "inputs": {"dataset_hash": data.base.content_hash, "closure_hash": closure_hash,
                       "diffusion_hash": loaded.content_hash}}


def bench_table(ctx: dict[str, Any], gamma: float, naive_pairs: int) -> dict[str, Any]:
    data, closure = ctx["data"], ctx["closure"]
    k = ctx["model"].config.horizon - 1
    t0 = time.perf_counter()
    assign = check_inputs(data, closure)
    t1 = time.perf_counter()
    starts = window_starts(data.episode_ends, k + 1)
    table = TransitionTable.build(closure, assign, starts, k, gamma)
    t2 = time.perf_counter()
    n, f = len(starts), len(closure)
    # The reference's way: progress each (window, formula) pair in Python.
    rng = np.random.default_rng(0)
    w = rng.integers(0, n, naive_pairs)
    fi = rng.integers(0, f, naive_pairs)
    props = closure.propositions
    traces = [[frozenset(p for p, v in zip(props, data.labels[s + 1 + t], strict=True) if v)
               for t in range(k)] for s in starts[w]]
    t3 = time.perf_counter()
    for trace, j in zip(traces, fi, strict=True):
        option_reward(closure.formulas[j], trace, gamma)
    per_pair = (time.perf_counter() - t3) / naive_pairs
    # the table agrees with the reference on the sample
    r, d, _ = table.lookup(w, fi)
    ok = all(abs(option_reward(closure.formulas[j], tr, gamma)[0] - r[i]) < 1e-5
             for i, (tr, j) in enumerate(zip(traces[:500], fi[:500], strict=True)))
    return {
        "windows": n, "formulas": f, "k": k, "label_sequences": table.n_sequences,
        "assign_s": round(t1 - t0, 3), "table_s": round(t2 - t1, 3),
        "table_mb": round(table.nbytes / 1e6, 1),
        "per_window_cache_mb": round(n * f * 9 / 1e6, 1),
        "naive_per_pair_us": round(per_pair * 1e6, 2),
        "naive_projected_s": round(per_pair * n * f, 1),
        "done_fraction": round(float(table.done[table.sequence].mean()), 4),
        "matches_reference": ok,
    }


def _run(ctx: dict[str, Any], overrides: dict[str, Any], out: Path, threads: int | None,
         seed: int = 0) -> dict[str, Any]:
    cfg = resolve_config("small", overrides)
    summary = train(ctx["data"], ctx["closure"], cfg, out, diffusion=ctx["model"],
                    inputs=ctx["inputs"], seed=seed, show_progress=False, threads=threads,
                    force=True)
    assert summary is not None
    return summary


def bench_throughput(ctx: dict[str, Any], tmp: Path, threads: int | None, fresh_steps: int,
                     bank_steps: int) -> dict[str, Any]:
    small = resolve_config("small")
    common = {"eval_pairs": 0, "holdout": 0.0, "log_every": 10_000,
              "checkpoint_every": 10_000}
    fresh = _run(ctx, {**common, "targets": "fresh", "steps": fresh_steps}, tmp / "f.pt",
                 threads)
    bank = _run(ctx, {**common, "targets": "bank", "steps": bank_steps}, tmp / "b.pt", threads)
    b = small.batch_size
    fresh_step = fresh["elapsed_s"] / fresh_steps
    fills = small.bank_chunks + bank_steps // small.bank_refresh
    fill_chunk = bank["proposal_s"] / fills
    bank_step = (bank["elapsed_s"] - bank["proposal_s"]) / bank_steps
    steady = bank_step + fill_chunk / small.bank_refresh
    projected = (small.bank_chunks * fill_chunk + small.steps * bank_step
                 + (small.steps // small.bank_refresh) * fill_chunk)
    return {
        "batch_size": b, "n_targets": small.n_targets,
        "fresh_s_per_step": round(fresh_step, 3),
        "fresh_sampling_share": round(fresh["proposal_s"] / fresh["elapsed_s"], 3),
        "fresh_transitions_per_s": round(b / fresh_step, 1),
        "fresh_options_per_s": round(fresh["proposal_samples"] / fresh["proposal_s"], 1),
        "bank_states": small.bank_states, "bank_chunks": small.bank_chunks,
        "bank_refresh": small.bank_refresh,
        "bank_s_per_step": round(bank_step, 4), "bank_fill_chunk_s": round(fill_chunk, 2),
        "bank_initial_fill_s": round(small.bank_chunks * fill_chunk, 1),
        "bank_transitions_per_s": round(b / steady, 1),
        "bank_run_transitions_per_s": bank["transitions_per_s"],
        "speedup": round(fresh_step / steady, 1),
        "small_preset_projected_min": round(projected / 60, 1),
        "fresh_small_preset_projected_h": round(small.steps * fresh_step / 3600, 1),
    }


def bench_quality(ctx: dict[str, Any], tmp: Path, threads: int | None, steps: int,
                  batch: int, m: int, modes: tuple[str, ...] = ("fresh", "bank")
                  ) -> dict[str, Any]:
    common = {"steps": steps, "batch_size": batch, "n_targets": m, "holdout": 0.05,
              "eval_pairs": 2048, "log_every": max(1, steps // 10), "bank_states": 1024,
              "bank_chunks": 16, "bank_refresh": max(1, steps // 30)}
    out: dict[str, Any] = {"steps": steps, "batch_size": batch, "n_targets": m}
    for mode in modes:
        s = _run(ctx, {**common, "targets": mode}, tmp / f"q-{mode}.pt", threads)
        out[mode] = {key: (round(v, 4) if isinstance(v, float) else v) for key, v in s.items()
                     if key.startswith("heldout") or key in ("elapsed_s", "proposal_samples",
                                                              "final_td_loss")}
    return out


def markdown(res: dict[str, Any]) -> str:
    lines = [f"machine: {res['machine']}", ""]
    if "table" in res:
        t = res["table"]
        lines += [
            "| reward precomputation | value |", "|---|---|",
            f"| windows x formulas | {t['windows']:,} x {t['formulas']} (k = {t['k']}) |",
            f"| distinct label sequences | {t['label_sequences']:,} |",
            f"| labels -> assignments | {t['assign_s']} s |",
            f"| table (all windows x formulas) | {t['table_s']} s, {t['table_mb']} MB "
            f"(a per-window cache: {t['per_window_cache_mb']} MB) |",
            f"| reference (Python per pair) | {t['naive_per_pair_us']} us/pair -> "
            f"{t['naive_projected_s']} s projected |",
            f"| matches the reference | {t['matches_reference']} |", ""]
    if "throughput" in res:
        t = res["throughput"]
        lines += [
            f"| targets (batch {t['batch_size']}, M = {t['n_targets']}) | s / step | "
            "transitions / s |", "|---|---|---|",
            f"| fresh | {t['fresh_s_per_step']} ({100 * t['fresh_sampling_share']:.0f}% "
            f"sampling, {t['fresh_options_per_s']} options/s) | "
            f"{t['fresh_transitions_per_s']} |",
            f"| bank ({t['bank_states']} states, chunk refresh every {t['bank_refresh']}) | "
            f"{t['bank_s_per_step']} + {t['bank_fill_chunk_s']} s per chunk fill | "
            f"{t['bank_transitions_per_s']} (steady), {t['bank_run_transitions_per_s']} "
            "(measured run incl. first fill) |",
            f"| speedup | {t['speedup']}x | |",
            f"| small preset, projected | bank {t['small_preset_projected_min']} min | fresh "
            f"{t['fresh_small_preset_projected_h']} h |", ""]
    if "quality" in res:
        q = res["quality"]
        lines += [
            f"| held-out (steps {q['steps']}, batch {q['batch_size']}, M = {q['n_targets']}) "
            "| agree | in window | later + | later - | wall s |", "|---|---|---|---|---|---|"]
        for mode in ("fresh", "bank"):
            if mode not in q:
                continue
            r = q[mode]
            lines.append(
                f"| {mode} | {r.get('heldout_agree')} | {r.get('heldout_agree_in_window')} "
                f"(n {r.get('heldout_n_in_window')}) | {r.get('heldout_agree_later_pos')} "
                f"(n {r.get('heldout_n_later_pos')}) | {r.get('heldout_agree_later_neg')} "
                f"(n {r.get('heldout_n_later_neg')}) | {r.get('elapsed_s')} |")
        lines.append("")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--dataset", required=True)
    ap.add_argument("--closure", required=True)
    ap.add_argument("--diffusion", required=True)
    ap.add_argument("--only", default="table,throughput,quality")
    ap.add_argument("--threads", type=int, default=None)
    ap.add_argument("--fresh-steps", type=int, default=3)
    ap.add_argument("--bank-steps", type=int, default=400)
    ap.add_argument("--quality-steps", type=int, default=1500)
    ap.add_argument("--quality-batch", type=int, default=64)
    ap.add_argument("--quality-m", type=int, default=8)
    ap.add_argument("--quality-modes", default="fresh,bank",
                    help="which target modes the quality section trains (run one per process "
                         "to use both cores)")
    ap.add_argument("--naive-pairs", type=int, default=20_000)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    if args.threads:
        torch.set_num_threads(args.threads)
    sections = set(args.only.split(","))
    ctx = _load(args)
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    res: dict[str, Any] = {
        "machine": f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
                   f"torch {torch.__version__}, {torch.get_num_threads()} threads, load "
                   f"{load:.1f} at start",
    }
    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        if "table" in sections:
            res["table"] = bench_table(ctx, 0.997, args.naive_pairs)
        if "throughput" in sections:
            res["throughput"] = bench_throughput(ctx, tmp, args.threads, args.fresh_steps,
                                                 args.bank_steps)
        if "quality" in sections:
            res["quality"] = bench_quality(ctx, tmp, args.threads, args.quality_steps,
                                           args.quality_batch, args.quality_m,
                                           tuple(args.quality_modes.split(",")))
    res["load_at_end"] = round(os.getloadavg()[0], 1) if hasattr(os, "getloadavg") else None
    print(json.dumps(res, indent=1) if args.json else markdown(res))
    sys.stdout.flush()
    return 0


if __name__ == "__main__":
    sys.exit(main())
