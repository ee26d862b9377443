"""Planning satisfaction of plan streams, each with its 95% task-bootstrap interval, and the
paired difference of each to the first stream (the reference), on the episodes they share.

For settings whose effect is on the plan itself (a guidance scale, a sampler setting), where a
rollout would only re-sample the same plans: ``doppler plan`` records each episode's verdict,
so no rollout and no report are needed. Streams of several model seeds under one label are
pooled (one ``--stream`` per file, the same label repeated); episodes pair by (seed, task,
start index), and the statistics are :mod:`doppler_cli.evaluation.stats`'s, as in
``doppler report``::

    .venv/bin/python bench/plan_streams.py \\
        --stream "scale 10=runs/gs/seed-0/plans-ltldog-s-scale10-val.jsonl" \\
        --stream "scale 10=runs/gs/seed-1/plans-ltldog-s-scale10-val.jsonl" \\
        --stream "scale 3=runs/gs/seed-0/plans-ltldog-s-scale3-val.jsonl" ...

Prints a markdown table on stdout: label, episodes, seeds, planning satisfaction % [95% CI],
paired difference to the reference % [95% CI]. ``--csv FILE`` (``.gz`` to gzip) also writes the
episodes in ``episodes.csv``'s columns (``mode`` plan, ``label`` the stream's), the per-episode
data a results folder keeps.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from doppler_cli.evaluation.episodes import (  # noqa: E402
    COLUMNS,
    episode_verdict,
    satisfaction_table,
    write_episodes,
)
from doppler_cli.evaluation.stats import bootstrap_rate, paired_difference  # noqa: E402


def read_stream(path: Path) -> list[dict[str, Any]]:
    """The episode records of a plan stream (its first line, the provenance, skipped)."""
    lines = path.read_text(encoding="utf-8").splitlines()
    return [json.loads(x) for x in lines[1:] if x.strip()]


def rows_of(streams: Sequence[tuple[str, Path]]) -> list[dict[str, Any]]:
    """One ``episodes.csv`` row per episode of every stream (``mode`` plan, ``label`` the
    stream's), sorted as the report sorts them; each file read once. A seed given twice for
    one label (by two --stream) stops the run."""
    seen: dict[tuple[str, int], int] = {}  # (label, seed) -> the --stream that gave it
    rows = []
    for k, (label, path) in enumerate(streams):
        for r in read_stream(path):
            seed = int(r["seed"])
            if seen.setdefault((label, seed), k) != k:
                raise SystemExit(f"{path}: seed {seed} already given for {label!r}")
            rows.append({"env": r["env"], "method": r["method"], "label": label,
                         "condition": "nominal", "seed": seed,
                         "split": str(r.get("split") or ""), "task": r["task"],
                         "formula": r["formula"], "start": int(r["start_index"]),
                         "mode": "plan", "verdict": episode_verdict(r["verdict"], r["end"]),
                         "steps": int(r["steps"]),
                         "settings": json.dumps(r.get("settings") or {}, sort_keys=True)})
    rows.sort(key=lambda row: tuple(row[c] for c in COLUMNS))
    return rows


def _cell(est: Any, signed: bool = False) -> str:
    if est is None:
        return "–"
    f = "{:+.1f}" if signed else "{:.1f}"
    return f"{f.format(100 * est.mean)} [{f.format(100 * est.low)}, {f.format(100 * est.high)}]"


def table(rows: Sequence[dict[str, Any]], labels: Sequence[str]) -> str:
    """The markdown table of the episode rows, one line per label in ``labels``' order (the
    first the reference), from the report's own per-episode table
    (:func:`~doppler_cli.evaluation.episodes.satisfaction_table`)."""
    groups: dict[str, dict[int, dict[str, list[float]]]] = {}
    for key, seeds in satisfaction_table(rows).items():
        groups.setdefault(key[1], {}).update(seeds)  # key[1]: the label
    ref = groups[labels[0]]
    lines = ["| stream | episodes | seeds | planning sat. % [95% CI] | paired Δ to "
             f"{labels[0]} [95% CI] |", "|---|---:|---:|---|---|"]
    for label in labels:
        eps = groups[label]
        pair = "reference" if label == labels[0] else _cell(paired_difference(eps, ref), True)
        n = sum(len(v) for tasks in eps.values() for v in tasks.values())
        lines.append(f"| {label} | {n} | {len(eps)} | {_cell(bootstrap_rate(eps))} | {pair} |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--stream", action="append", required=True, metavar="LABEL=PLANS.jsonl",
                    help="a plan stream and its row label, split at the last '=' (repeat; "
                         "the first label is the reference of the paired differences)")
    ap.add_argument("--csv", type=Path, default=None,
                    help="also write the episodes as an episodes.csv (.gz: gzipped)")
    args = ap.parse_args(argv)
    streams = []
    for spec in args.stream:
        label, sep, path = spec.rpartition("=")  # a label may hold '=' (scale=10)
        if not sep or not label or not path:
            ap.error(f"--stream {spec!r}: expected LABEL=PATH")
        streams.append((label, Path(path)))
    rows = rows_of(streams)
    print(table(rows, list(dict.fromkeys(label for label, _ in streams))))
    if args.csv is not None:
        write_episodes(rows, args.csv)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
