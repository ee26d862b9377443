"""Training budget: does a shorter training reach the same validation satisfaction?

Compares two sets of models of one method on the same validation episodes (same tasks, starts
and model seeds): the *base* (today's training) and the *new* (fewer steps, another schedule
or rate). Each side is a report's ``episodes.csv(.gz)`` (``doppler report`` writes one) and the
row label to read from it; the two may come from different reports, as the two trainings'
rows carry the same label (the label names what is deployed, not how long it trained). Per
mode (planning, rollout) and condition it prints the seed-averaged satisfaction of each side
with its task-bootstrap 95% interval, and the paired difference new − base with its interval
(the statistics of ``doppler report``, ``evaluation.stats``). The new training holds the
base's satisfaction when that interval reaches 0 or above.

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
import sys
from collections import defaultdict
from pathlib import Path
from typing import Any

from doppler_cli.evaluation.stats import Estimate, bootstrap_rate, paired_difference

ROLES = ("diffusion", "critic")


def read_episodes(path: str, label: str) -> dict[tuple[str, str], dict[int, dict[str, list]]]:
    """``(mode, condition) -> seed -> task -> [1.0 | 0.0 per start, in start order]`` of the
    rows labelled ``label``."""
    opener = gzip.open if path.endswith(".gz") else open
    rows: dict[tuple[str, str], dict[int, dict[str, list]]] = defaultdict(
        lambda: defaultdict(lambda: defaultdict(list)))
    found = False
    with opener(path, "rt", newline="") as fh:
        ordered = sorted((r for r in csv.DictReader(fh) if r["label"] == label),
                         key=lambda r: (r["mode"], r["condition"], int(r["seed"]), r["task"],
                                        int(r["start"])))
    for r in ordered:
        found = True
        key = (r["mode"], r["condition"])
        rows[key][int(r["seed"])][r["task"]].append(1.0 if r["verdict"] == "satisfied" else 0.0)
    if not found:
        sys.exit(f"error: {path}: no episode labelled '{label}'")
    return rows


def _pct(e: Estimate | None) -> dict[str, float] | None:
    if e is None:
        return None
    e = e.scaled(100.0)
    return {"mean": round(e.mean, 1), "low": round(e.low, 1), "high": round(e.high, 1),
            "seeds": e.seeds, "episodes": e.episodes}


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
        sys.exit(f"error: no seed folder matches '{pattern}'")
    out: dict[str, Any] = {"folders": folders}
    for role in ROLES:
        steps = seconds = 0.0
        for f in folders:
            # the metrics lie beside the model file, also when the folder links to it
            model = (Path(f) / f"{role}.pt").resolve()
            rec = last_metrics(model.with_name(f"{role}.metrics.jsonl"))
            if rec is None:
                sys.exit(f"error: {f}: no {role}.metrics.jsonl with a step record")
            steps += rec["step"]
            seconds += rec.get("elapsed_s", float("nan"))
        out[role] = {"steps": int(steps), "seconds": round(seconds, 1)}
    return out


def compare(base: dict, new: dict) -> list[dict[str, Any]]:
    rows = []
    for key in sorted(set(base) & set(new)):
        d = paired_difference(new[key], base[key])
        rows.append({"mode": key[0], "condition": key[1], "base": _pct(bootstrap_rate(base[key])),
                     "new": _pct(bootstrap_rate(new[key])), "paired_new_minus_base": _pct(d),
                     "holds": None if d is None else d.high >= 0.0})
    return rows


def _ci(e: dict[str, float] | None, sign: bool = False) -> str:
    if e is None:
        return "–"
    f = "{:+.1f}" if sign else "{:.1f}"
    return f"{f.format(e['mean'])} [{f.format(e['low'])}, {f.format(e['high'])}]"


def markdown(result: dict[str, Any]) -> str:
    lines = ["| mode | condition | base % [95% CI] | new % [95% CI] | paired new − base | holds |",
             "|---|---|---|---|---|---|"]
    for r in result["satisfaction"]:
        lines.append(f"| {r['mode']} | {r['condition']} | {_ci(r['base'])} | {_ci(r['new'])} | "
                     f"{_ci(r['paired_new_minus_base'], True)} | {'yes' if r['holds'] else 'no'} |")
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
