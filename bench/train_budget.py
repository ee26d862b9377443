"""Training budget: does a shorter training reach the same validation satisfaction?

Compares two sets of models of one method on the same validation episodes (same tasks, starts
and model seeds): the *base* (today's training) and the *new* (fewer steps, another schedule
or rate). Each side is a report's ``episodes.csv(.gz)`` (``doppler report`` writes one) and the
row label to read from it; the two may come from different reports, as the two trainings'
rows carry the same label (the label names what is deployed, not how long it trained). Per
mode (plan, rollout) and condition it prints the seed-averaged satisfaction of each side
with its task-bootstrap 95% interval, and the paired difference new − base with its interval
(the statistics of ``doppler report``, ``evaluation.stats``), all on the (seed, task, start)
episodes both sides hold; (mode, condition) pairs only one side has are left out. The new
training holds the base's satisfaction when that interval reaches 0 or above.

With ``--base-models`` / ``--new-models`` (the seed folders, ``seed-*``) it adds each side's
training: the optimizer steps and the wall seconds of the option model (``diffusion``) and the
critic, read from the last record of their ``*.metrics.jsonl``, and the new/base ratio of
steps and of seconds. The steps ratio is exact; the seconds depend on the machine's load while
each trained, so read them together with the steps.

    .venv/bin/python bench/train_budget.py \\
        --base docs/results/val/table1-medium-critic-labels/episodes.csv.gz \\
        --base-label "doppler (critic_inputs=labels)" \\
        --new runs/reports/fast/episodes.csv.gz --new-label "doppler (critic_inputs=labels)" \\
        --base-models "runs/labels/seed-*" --new-models "runs/fast/seed-*"
"""

from __future__ import annotations

import argparse
import csv
import glob
import gzip
import json
from collections import defaultdict
from pathlib import Path
from typing import Any

from episode_tables import fail, interval_cell, percent

from doppler_cli.evaluation.stats import bootstrap_rate, paired_difference

ROLES = ("diffusion", "critic")



Keyed = dict[tuple[str, str], dict[int, dict[str, dict[int, float]]]]


def read_episodes(path: str, label: str) -> Keyed:
    """``(mode, condition) -> seed -> task -> start -> 1.0 | 0.0`` (satisfied or not) of the
    rows labelled ``label``; a repeated (mode, condition, seed, task, start) is an error (two
    runs with one label in one report cannot be told apart)."""
    opener = gzip.open if path.endswith(".gz") else open
    rows: Keyed = defaultdict(lambda: defaultdict(lambda: defaultdict(dict)))
    try:
        with opener(path, "rt", newline="") as fh:
            for n, r in enumerate(csv.DictReader(fh), start=2):
                if r["label"] != label:
                    continue
                by_start = rows[(r["mode"], r["condition"])][int(r["seed"])][r["task"]]
                start = int(r["start"])
                if start in by_start:
                    fail(f"{path}:{n}: a second episode of seed {r['seed']}, {r['task']}, start "
                         f"{start} ({r['mode']}, {r['condition']}) under '{label}'")
                by_start[start] = 1.0 if r["verdict"] == "satisfied" else 0.0
    except (OSError, KeyError, ValueError) as e:
        fail(f"{path}: not a readable episodes.csv ({e})")
    if not rows:
        fail(f"{path}: no episode labelled '{label}'")
    return rows


def as_lists(keyed: dict[int, dict[str, dict[int, float]]],
             only: dict[int, dict[str, dict[int, float]]] | None = None
             ) -> dict[int, dict[str, list[float]]]:
    """Per seed and task the values in start order, restricted to the (seed, task, start)
    episodes ``only`` also holds when given (so a paired difference pairs like starts)."""
    out: dict[int, dict[str, list[float]]] = {}
    for seed, tasks in keyed.items():
        for task, starts in tasks.items():
            shared = sorted(starts if only is None else
                            set(starts) & set(only.get(seed, {}).get(task, {})))
            if shared:
                out.setdefault(seed, {})[task] = [starts[s] for s in shared]
    return out


def last_metrics(path: Path) -> dict[str, Any] | None:
    """The last record of a ``*.metrics.jsonl`` that has a step (None when there is none)."""
    if not path.exists():
        return None
    last = None
    for line in path.read_text().splitlines():
        rec = json.loads(line)
        if "step" in rec:
            last = rec
    return last


def training(pattern: str) -> dict[str, Any]:
    """Per role, the steps and wall seconds summed over the seed folders matching ``pattern``."""
    folders = sorted(glob.glob(pattern))
    if not folders:
        fail(f"no seed folder matches '{pattern}'")
    out: dict[str, Any] = {"folders": folders}
    for role in ROLES:
        steps = seconds = 0.0
        for f in folders:
            # the metrics lie beside the model file, also when the folder links to it
            model = (Path(f) / f"{role}.pt").resolve()
            rec = last_metrics(model.with_name(f"{role}.metrics.jsonl"))
            if rec is None:
                fail(f"{f}: no {role}.metrics.jsonl with a step record")
            steps += rec["step"]
            seconds += rec.get("elapsed_s", float("nan"))
        out[role] = {"steps": int(steps), "seconds": round(seconds, 1)}
    return out


def compare(base: Keyed, new: Keyed) -> list[dict[str, Any]]:
    """Per (mode, condition) both hold: each side's rate and the paired difference, all on the
    episodes both sides hold."""
    rows = []
    for key in sorted(set(base) & set(new)):
        b, n = as_lists(base[key], new[key]), as_lists(new[key], base[key])
        d = paired_difference(n, b)
        rows.append({"mode": key[0], "condition": key[1], "base": percent(bootstrap_rate(b)),
                     "new": percent(bootstrap_rate(n)), "paired_new_minus_base": percent(d),
                     "holds": None if d is None else d.high >= 0.0})
    return rows


def markdown(result: dict[str, Any]) -> str:
    lines = ["| mode | condition | base % [95% CI] | new % [95% CI] | paired new − base | holds |",
             "|---|---|---|---|---|---|"]
    for r in result["satisfaction"]:
        lines.append(f"| {r['mode']} | {r['condition']} | {interval_cell(r['base'])} | "
                     f"{interval_cell(r['new'])} | "
                     f"{interval_cell(r['paired_new_minus_base'], True)} | "
                     f"{'–' if r['holds'] is None else 'yes' if r['holds'] else 'no'} |")
    if "training" in result:
        t = result["training"]
        lines += ["", "| role | base steps | new steps | steps ratio | base s | new s | s ratio |",
                  "|---|---:|---:|---:|---:|---:|---:|"]
        for role in (*ROLES, "total"):
            b, n = t["base"][role], t["new"][role]
            lines.append(f"| {role} | {b['steps']} | {n['steps']} | "
                         f"{n['steps'] / b['steps']:.3f} | {b['seconds']:.0f} | "
                         f"{n['seconds']:.0f} | {n['seconds'] / b['seconds']:.3f} |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--base", required=True, help="episodes.csv(.gz) of today's training")
    ap.add_argument("--base-label", required=True, help="the row label to read from --base")
    ap.add_argument("--new", required=True, help="episodes.csv(.gz) of the new training")
    ap.add_argument("--new-label", required=True, help="the row label to read from --new")
    ap.add_argument("--base-models", help="glob of the base's seed folders (training cost)")
    ap.add_argument("--new-models", help="glob of the new side's seed folders")
    ap.add_argument("--json", action="store_true", help="print JSON instead of markdown")
    args = ap.parse_args(argv)
    if bool(args.base_models) != bool(args.new_models):
        fail("--base-models and --new-models go together")
    result: dict[str, Any] = {
        "base": {"episodes": args.base, "label": args.base_label},
        "new": {"episodes": args.new, "label": args.new_label},
        "satisfaction": compare(read_episodes(args.base, args.base_label),
                                read_episodes(args.new, args.new_label))}
    if args.base_models and args.new_models:
        t = {"base": training(args.base_models), "new": training(args.new_models)}
        for side in t.values():
            side["total"] = {k: sum(side[r][k] for r in ROLES) for k in ("steps", "seconds")}
        result["training"] = t
    print(json.dumps(result, indent=2) if args.json else markdown(result))


if __name__ == "__main__":
    main()
