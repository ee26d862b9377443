"""The README's results tables, generated from the committed results (``docs/results/``).

Each table of README.md sits between two markers naming its results folder::

    <!-- results:table1-medium -->
    ... generated, never edited by hand ...
    <!-- /results -->

and is rendered from ``docs/results/<name>/summary.json`` (its ``statistics`` rows, written by
``doppler report``): per row the method's label, condition and split, rollout and planning
satisfaction as mean with the 95% task-bootstrap interval, the paper's figure and the verdict
(above / level / below: DESIGN §7), only where the row runs the paper's method; and, where some
row was rolled out on the same episodes as the report's reference row (the paper's method, or
the row ``doppler report --reference`` named: :mod:`.evidence`), its paired rollout difference
to it with that difference's interval, the reference row itself marked as such.

A ``headline:`` block condenses several folders into one table, one row per (env, method,
split) with its nominal and perturbed rollout satisfaction side by side, for a README whose
results fit on one screen (test, train and ``all`` rows; the full tables stay in
BENCHMARKS.md)::

    <!-- results:headline:I=table1-medium-doppler,II=table2-doppler -->

    python -m doppler_cli.evaluation.readme_tables            # exit 1 when README.md drifts
    python -m doppler_cli.evaluation.readme_tables --write    # rewrite the marked blocks
"""

from __future__ import annotations

import argparse
import json
import re
import sys
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from .evidence import reference_labels

__all__ = ["BLOCK", "render_headline", "render_table", "update_readme"]

BLOCK = re.compile(r"(<!-- results:(?P<name>[A-Za-z0-9_.,:=/-]+) -->\n)(?P<body>.*?)"
                   r"(<!-- /results -->)", re.S)
_CONDITION_ORDER = {"nominal": 0, "perturbed": 1}


def _cell(q: Mapping[str, Any] | None, digits: int) -> str:
    if not q or q.get("mean") is None:
        return "–"
    return f"{q['mean']:.{digits}f} [{q['ci_low']:.{digits}f}, {q['ci_high']:.{digits}f}]"


def _paper(q: Mapping[str, Any] | None, digits: int) -> str:
    if not q or q.get("paper") is None:
        return ""
    return f"{q['paper']:.{digits}f} ({q.get('verdict') or '–'})"


def _signed(q: Mapping[str, Any]) -> str:
    return f"{q['mean']:+.1f} [{q['ci_low']:+.1f}, {q['ci_high']:+.1f}]"


def render_table(summary: Mapping[str, Any]) -> str:
    """The markdown table of one results folder's ``summary.json``."""
    rows = summary.get("statistics") or []
    score = any(r.get("roll_score") for r in rows)
    envs = len({r["env"] for r in rows}) > 1  # several envs (the quadruped's rooms): name each
    head = ["method", "condition", "split", "tasks × starts × seeds", "rollout sat. % [95% CI]",
            "paper (verdict)", "planning sat. % [95% CI]", "paper (verdict)"]
    if envs:
        head.insert(0, "env")
    if score:
        head += ["score [95% CI]", "paper (verdict)"]
    paired = any((r.get("roll_sat") or {}).get("paired") for r in rows)
    if paired:
        head += ["paired rollout Δ to the reference [95% CI]"]
        refs = reference_labels(rows, summary.get("paired_reference"))
        compared = {(r["env"], r["condition"], r["split"]) for r in rows
                    if (r.get("roll_sat") or {}).get("paired")}
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    order = sorted(rows, key=lambda r: (r["env"], not r.get("paper_method"), r["label"],
                                        _CONDITION_ORDER.get(r["condition"], 9),
                                        r["condition"], r["split"]))
    for r in order:
        roll = r.get("roll_sat") or {}
        episodes = roll.get("episodes") or 0
        seeds = roll.get("seeds") or 0
        tasks = r.get("tasks") or 0
        starts = round(episodes / (tasks * seeds)) if tasks and seeds else 0
        cells = [f"`{r['label']}`", r["condition"], r["split"], f"{tasks} × {starts} × {seeds}",
                 _cell(r.get("roll_sat"), 1), _paper(r.get("roll_sat"), 1),
                 _cell(r.get("plan_sat"), 1), _paper(r.get("plan_sat"), 1)]
        if envs:
            cells.insert(0, r["env"])
        if score:
            cells += [_cell(r.get("roll_score"), 3), _paper(r.get("roll_score"), 3)]
        if paired:
            pair = (r.get("roll_sat") or {}).get("paired")
            where = (r["env"], r["condition"], r["split"])
            is_ref = where in compared and refs.get(where) == r["label"]
            cells.append(_signed(pair) if pair else "reference" if is_ref else "")
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


_HEADLINE_SPLITS = {"test": 0, "train": 1, "all": 2}  # the splits a headline shows, in order


def render_headline(tables: list[tuple[str, Mapping[str, Any]]]) -> str:
    """One markdown table over several folders' summaries, ``tables`` (caption, summary):
    per (env, method, split) of the test and training splits (and ``all``, the quadruped's
    paper formula; validation rows are left out),
    the nominal and perturbed rollout satisfaction with their 95% intervals, each beside the
    paper's figure and verdict where the row runs the paper's method (and the nominal task
    score beside the paper's, where some row has one)."""
    score = any(r.get("roll_score") for _, summary in tables
                for r in summary.get("statistics") or [])
    head = ["table", "env", "method", "split", "tasks × starts × seeds",
            "nominal % [95% CI]", "paper (verdict)", "perturbed % [95% CI]", "paper (verdict)"]
    if score:  # PushT's task score, nominal, beside the paper's
        head += ["nominal score [95% CI]", "paper (verdict)"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for caption, summary in tables:
        groups: dict[tuple[str, str, str], dict[str, Mapping[str, Any]]] = {}
        for r in summary.get("statistics") or []:
            if r["split"] in _HEADLINE_SPLITS and r["condition"] in _CONDITION_ORDER:
                groups.setdefault((r["env"], r["label"], r["split"]), {})[r["condition"]] = r
        order = sorted(groups, key=lambda g: (
            g[0], not any(r.get("paper_method") for r in groups[g].values()), g[1],
            _HEADLINE_SPLITS[g[2]]))
        for env, label, split in order:
            by = groups[(env, label, split)]
            first = by.get("nominal") or by["perturbed"]
            roll = first.get("roll_sat") or {}
            tasks, seeds = first.get("tasks") or 0, roll.get("seeds") or 0
            starts = round((roll.get("episodes") or 0) / (tasks * seeds)) if tasks and seeds \
                else 0
            cells = [caption, env, f"`{label}`", split, f"{tasks} × {starts} × {seeds}"]
            for cond in ("nominal", "perturbed"):
                q = (by.get(cond) or {}).get("roll_sat")
                cells += [_cell(q, 1), _paper(q, 1)]
            if score:
                q = (by.get("nominal") or {}).get("roll_score")
                cells += [_cell(q, 3), _paper(q, 3)]
            lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def _summary(results: Path, name: str, block: str) -> Mapping[str, Any]:
    path = results / name / "summary.json"
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no results for the README block 'results:{block}'")
    return json.loads(path.read_text())


def update_readme(text: str, results: Path) -> str:
    """``text`` with every marked block rendered from ``results/<name>/summary.json``
    (FileNotFoundError naming the folder when a block's results are missing)."""

    def repl(m: re.Match[str]) -> str:
        name = m["name"]
        if name.startswith("headline:"):
            parts = [item.partition("=") for item in name[len("headline:"):].split(",")]
            body = render_headline([(cap, _summary(results, folder, name))
                                    for cap, _, folder in parts])
        else:
            body = render_table(_summary(results, name, name))
        return m.group(1) + body + m.group(4)

    return BLOCK.sub(repl, text)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--readme", type=Path, default=Path("README.md"), help="the README to check")
    p.add_argument("--results", type=Path, default=Path("docs/results"),
                   help="the committed results folders")
    p.add_argument("--write", action="store_true", help="rewrite the marked blocks in place")
    args = p.parse_args(argv)
    try:
        old = args.readme.read_text()
        new = update_readme(old, args.results)
    except (OSError, json.JSONDecodeError) as exc:
        print(f"readme_tables: error: {exc}", file=sys.stderr)
        return 2
    if args.write:
        if new != old:
            tmp = args.readme.with_name(f".{args.readme.name}.tmp")
            tmp.write_text(new)
            tmp.replace(args.readme)
        return 0
    if new != old:
        print(f"readme_tables: {args.readme} drifted from {args.results} (run with --write)",
              file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
