"""`doppler report`: the paper's tables from rollout results, as rich tables, report.md,
summary.json, figures and report.html (one page with the tables, figures and rollout videos).

Tables (rows: env x method x condition; columns per task split, train and test first):

1. **Satisfaction** (Table I layout): planning and rollout satisfaction rate (%), mean ± std
   over seeds; ``paper=True`` adds the paper's figures in a last column.
2. **Failure and steps** (Table IV layout): failure rate (%) and steps of the satisfied
   episodes, planning and rollout.
3. **Episode limit and replanning**: satisfaction at the env's D4RL episode limit (600 / 800
   steps on Maze2d, the second figure next to the paper's 50-option limit), replans and
   perturbations per episode, episodes and seeds.
4. **PushT** (Table II layout, only when PushT results are given): rows method x LTL set
   (training / test), columns rollout satisfaction rate (%) and score (mean over episodes of
   the episode's max clip(coverage / 0.95, 0, 1); ``evaluation.metrics``), mean ± std over
   seeds, nominal rollouts; ``paper=True`` adds the paper's pair.
5. **Quadruped** (Table III layout, only when quadruped-lab / -office results are given):
   rows env x method (x task set), columns "LTL" = nominal rollout satisfaction (%) and
   "Perturbation" = the ``--perturb`` rollout's; ``paper=True`` adds the paper's pair.

Right after table 1, only when some episode has an anchored DTL verdict (``episodes.csv``'s
``dtl_verdict``), the **DTL judge** table: per split the rollout satisfaction rate (%) by
LTLDoG's evaluator (:func:`doppler_cli.ltl.anchored_verdict`, nested temporal operators read
from step 0) beside table 1's exact LTLf rate (and planning by it where plan rows were
judged). It is the judge LTLDoG's published figures were made with, so the baselines' rows can
be read against them; ``summary.json`` has its numbers under ``dtl_judge``. Without DTL
verdicts (an older episodes file) the report is what it was.

The paper's numbers (:data:`PAPER`) are transcribed from its Tables I-IV: PushT's
satisfaction (a closed-loop figure) is ``roll_sat`` and its score ``roll_score``; the
quadruped's "LTL" and "Perturbation" columns are ``roll_sat`` of the nominal and perturbed
conditions on the task set ``all`` (the room's task file has no train/test split). The
paper's Table III names its baseline "LTLDoG" without saying S or R; it is listed under
``ltldog-s``.
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from .metrics import Group, ResultSet, group_metrics, paper_comparable

__all__ = ["PAPER", "Report", "build_report", "paper_numbers", "write_report"]

REPORT_SCHEMA = "doppler.report/1"
Stat = tuple[float, float]

# (env, method, condition) -> split -> metric -> (mean, std). Table I (Maze2d), II (PushT),
# III (quadruped, LTL = nominal), IV (ablation, Maze2d-large).
PAPER: dict[tuple[str, str, str], dict[str, dict[str, Stat]]] = {
    ("maze2d-medium", "diffuser", "nominal"): {
        "train": {"plan_sat": (15.0, 0.7), "roll_sat": (13.4, 0.6)},
        "test": {"plan_sat": (11.6, 1.4), "roll_sat": (10.1, 1.2)}},
    ("maze2d-medium", "ltldog-s", "nominal"): {
        "train": {"plan_sat": (77.9, 5.7), "roll_sat": (31.8, 2.6)},
        "test": {"plan_sat": (68.4, 6.7), "roll_sat": (28.7, 3.5)}},
    ("maze2d-medium", "ltldog-r", "nominal"): {
        "train": {"plan_sat": (51.8, 1.8), "roll_sat": (39.5, 1.6)},
        "test": {"plan_sat": (43.3, 4.4), "roll_sat": (30.6, 1.9)}},
    ("maze2d-medium", "doppler", "nominal"): {
        "train": {"plan_sat": (95.3, 0.8), "roll_sat": (90.2, 3.3)},
        "test": {"plan_sat": (95.7, 0.6), "roll_sat": (89.6, 2.1)}},
    ("maze2d-large", "diffuser", "nominal"): {
        "train": {"plan_sat": (13.5, 0.4), "roll_sat": (12.8, 0.1)},
        "test": {"plan_sat": (11.6, 2.3), "roll_sat": (11.5, 1.7)}},
    ("maze2d-large", "ltldog-s", "nominal"): {
        "train": {"plan_sat": (73.8, 2.4), "roll_sat": (32.6, 1.4)},
        "test": {"plan_sat": (66.6, 2.7), "roll_sat": (24.9, 1.7)}},
    ("maze2d-large", "ltldog-r", "nominal"): {
        "train": {"plan_sat": (66.9, 0.6), "roll_sat": (47.4, 0.8)},
        "test": {"plan_sat": (57.5, 2.3), "roll_sat": (39.0, 2.9)}},
    ("maze2d-large", "doppler", "nominal"): {
        "train": {"plan_sat": (95.4, 0.3), "roll_sat": (92.0, 0.5), "plan_fail": (2.2, 0.4),
                  "roll_fail": (2.8, 0.6), "plan_steps": (386.9, 5.2),
                  "roll_steps": (445.7, 12.4)},
        "test": {"plan_sat": (94.1, 1.6), "roll_sat": (89.8, 2.0), "plan_fail": (1.8, 0.7),
                 "roll_fail": (2.4, 0.6), "plan_steps": (429.1, 10.0),
                 "roll_steps": (516.7, 14.5)}},
    ("maze2d-large", "doppler-iid", "nominal"): {
        "train": {"plan_sat": (91.0, 0.8), "roll_sat": (91.0, 0.7), "plan_fail": (4.6, 2.3),
                  "roll_fail": (5.6, 2.1), "plan_steps": (515.1, 13.8),
                  "roll_steps": (572.5, 14.2)},
        "test": {"plan_sat": (89.5, 0.7), "roll_sat": (88.4, 2.2), "plan_fail": (4.0, 2.7),
                 "roll_fail": (5.4, 3.2), "plan_steps": (587.9, 8.0),
                 "roll_steps": (647.3, 13.1)}},
    ("maze2d-large", "q-guidance", "nominal"): {
        "train": {"plan_sat": (82.4, 1.0), "roll_sat": (80.1, 0.7), "plan_fail": (2.6, 0.5),
                  "roll_fail": (2.6, 0.3), "plan_steps": (759.4, 13.7),
                  "roll_steps": (819.4, 4.0)},
        "test": {"plan_sat": (79.1, 1.2), "roll_sat": (76.1, 0.9), "plan_fail": (2.8, 0.5),
                 "roll_fail": (2.6, 0.9), "plan_steps": (814.9, 10.8),
                 "roll_steps": (905.5, 15.5)}},
    ("pusht", "diffusion-policy", "nominal"): {
        "train": {"roll_sat": (21.8, 1.02), "roll_score": (0.388, 0.006)},
        "test": {"roll_sat": (32.8, 1.48), "roll_score": (0.385, 0.028)}},
    ("pusht", "ltldog-s", "nominal"): {
        "train": {"roll_sat": (28.7, 1.30), "roll_score": (0.294, 0.006)},
        "test": {"roll_sat": (38.9, 2.91), "roll_score": (0.300, 0.023)}},
    ("pusht", "ltldog-r", "nominal"): {
        "train": {"roll_sat": (71.9, 1.77), "roll_score": (0.289, 0.001)},
        "test": {"roll_sat": (62.9, 1.72), "roll_score": (0.353, 0.004)}},
    ("pusht", "doppler", "nominal"): {
        "train": {"roll_sat": (87.4, 0.84), "roll_score": (0.386, 0.022)},
        "test": {"roll_sat": (94.1, 1.85), "roll_score": (0.432, 0.042)}},
    ("quadruped-lab", "ltldog-s", "nominal"): {"all": {"roll_sat": (70.0, 0.0)}},
    ("quadruped-lab", "ltldog-s", "perturbed"): {"all": {"roll_sat": (45.0, 0.0)}},
    ("quadruped-lab", "doppler", "nominal"): {"all": {"roll_sat": (95.0, 0.0)}},
    ("quadruped-lab", "doppler", "perturbed"): {"all": {"roll_sat": (95.0, 0.0)}},
    ("quadruped-office", "ltldog-s", "nominal"): {"all": {"roll_sat": (30.0, 0.0)}},
    ("quadruped-office", "ltldog-s", "perturbed"): {"all": {"roll_sat": (15.0, 0.0)}},
    ("quadruped-office", "doppler", "nominal"): {"all": {"roll_sat": (95.0, 0.0)}},
    ("quadruped-office", "doppler", "perturbed"): {"all": {"roll_sat": (85.0, 0.0)}},
}


def paper_numbers(env_id: str, method: str, condition: str) -> dict[str, dict[str, Stat]]:
    """The paper's figures for a row (empty when the paper has none)."""
    return PAPER.get((env_id, method, condition), {})


def _splits(groups: Sequence[Group]) -> list[str]:
    found = {s for g in groups for s in g.per_seed}
    ordered = [s for s in ("train", "test") if s in found]
    return ordered + sorted(found - {"train", "test"})


def fmt(stat: Mapping[str, Any] | None, digits: int = 1) -> str:
    """``95.3 ± 0.8`` (sample std over seeds), ``95.3 ± —`` for one seed, or ``-`` when
    undefined."""
    if not stat or stat.get("mean") is None:
        return "-"
    std = "—" if stat.get("std") is None else f"{stat['std']:.{digits}f}"
    return f"{stat['mean']:.{digits}f} ± {std}"


def _fmt_paper(stat: Stat | None, digits: int = 1) -> str:
    return "-" if stat is None else f"{stat[0]:.{digits}f} ± {stat[1]:.{digits}f}"


@dataclass
class Table:
    """A table ready for rich and markdown: a title, column names and rows of strings."""

    title: str
    columns: list[str]
    rows: list[list[str]]
    lead: int = 3  # leading text columns (left-aligned); the rest are numbers


@dataclass
class Report:
    groups: list[Group]
    splits: list[str]
    tables: list[Table]
    paper: bool


_SPLIT_NAME = {"train": "Train", "test": "Test", "all": "All"}
_LTL_SET = {"train": "Training", "test": "Test", "all": "All"}
PUSHT_ENVS = ("pusht",)
QUADRUPED_ENVS = ("quadruped-lab", "quadruped-office")


def _paper_for(g: Group, condition: str | None = None) -> dict[str, dict[str, Stat]]:
    """The paper's figures of a group's row (see :func:`.metrics.paper_comparable`)."""
    if not paper_comparable(g.method, g.settings):
        return {}
    return paper_numbers(g.env_id, g.method, condition or g.condition)


def pusht_table(groups: Sequence[Group], *, paper: bool = False) -> Table | None:
    """Table II: PushT rows method x LTL set, rollout satisfaction (%) and score, nominal
    rollouts (None without PushT results)."""
    rows: list[list[str]] = []
    for g in groups:
        if g.env_id not in PUSHT_ENVS or g.condition != "nominal":
            continue
        pn = _paper_for(g)
        for split in _splits([g]):
            st = g.summary(split)
            row = [g.label, _LTL_SET.get(split, split), fmt(st["roll_sat"]),
                   fmt(st["roll_score"], 3)]
            if paper:
                p = pn.get(split, {})
                row += [_fmt_paper(p.get("roll_sat")), _fmt_paper(p.get("roll_score"), 3)]
            rows.append(row)
    if not rows:
        return None
    cols = ["Method", "LTL set", "Satisf. rate (%)", "Score"]
    if paper:
        cols += ["Paper satisf. (%)", "Paper score"]
    return Table("PushT: satisfaction rate (%) and score - Table II layout", cols, rows,
                 lead=2)


def quadruped_table(groups: Sequence[Group], *, paper: bool = False) -> Table | None:
    """Table III: quadruped rows env x method (x task set), "LTL" = nominal and "Perturbation"
    = perturbed rollout satisfaction (%) (None without quadruped results)."""
    by_row: dict[tuple[str, str, str], dict[str, Group]] = {}
    for g in groups:
        if g.env_id not in QUADRUPED_ENVS or g.condition not in ("nominal", "perturbed"):
            continue
        by_row.setdefault((g.env_id, g.label, g.method), {})[g.condition] = g
    rows: list[list[str]] = []
    for (env_id, label, _method), conds in sorted(by_row.items()):
        splits = _splits(list(conds.values()))
        for split in splits:
            cells = []
            for cond in ("nominal", "perturbed"):
                g = conds.get(cond)
                cells.append(fmt(g.summary(split)["roll_sat"]) if g is not None
                             and split in g.per_seed else "-")
            row = [env_id, label, _LTL_SET.get(split, split), *cells]
            if paper:
                any_g = next(iter(conds.values()))
                for cond in ("nominal", "perturbed"):
                    p = _paper_for(any_g, cond).get(split, {})
                    row.append(_fmt_paper(p.get("roll_sat"), 0))
            rows.append(row)
    if not rows:
        return None
    cols = ["Env", "Method", "LTL set", "LTL", "Perturbation"]
    if paper:
        cols += ["Paper LTL", "Paper perturbation"]
    return Table("Quadruped: rollout satisfaction rate (%), nominal (LTL) and perturbed - "
                 "Table III layout", cols, rows, lead=3)


DTL_TITLE = ("Satisfaction rate (%) - DTL judge (LTLDoG's evaluator, nested operators "
             "read from step 0) beside exact LTLf")


def _has_dtl(groups: Sequence[Group]) -> bool:
    return any(g.dtl for g in groups)


def dtl_table(groups: Sequence[Group], splits: Sequence[str]) -> Table | None:
    """Table I's satisfaction by the anchored DTL judge beside the exact (LTLf) rollout rate,
    per split; planning columns only when some plan row was judged (None when no episode
    was)."""
    if not _has_dtl(groups):
        return None
    names = [_SPLIT_NAME.get(s, s) for s in splits]
    plan = any(v.get("plan_sat") is not None for g in groups for seeds in g.dtl.values()
               for v in seeds.values())
    cols = ["Env", "Method", "Condition"]
    for n in names:
        cols += ([f"{n} plan DTL"] if plan else []) + [f"{n} rollout LTLf",
                                                       f"{n} rollout DTL"]
    rows = []
    for g in groups:
        row = [g.env_id, g.label, g.condition]
        for split in splits:
            d = g.dtl_summary(split)
            row += ([fmt(d["plan_sat"])] if plan else []) + [fmt(g.summary(split)["roll_sat"]),
                                                             fmt(d["roll_sat"])]
        rows.append(row)
    return Table(DTL_TITLE, cols, rows)


def attach_dtl(groups: Sequence[Group], rows: Sequence[Mapping[str, Any]]) -> None:
    """Fill each group's ``dtl`` rates from the episode rows' ``dtl_verdict``."""
    import json

    from .episodes import dtl_rates

    rates = dtl_rates(rows)
    for g in groups:
        g.dtl = rates.get((g.env_id, g.method, json.dumps(g.settings, sort_keys=True),
                           g.condition), {})


def build_report(groups: Sequence[Group], *, paper: bool = False) -> Report:
    """The three tables of the module docstring."""
    splits = _splits(groups)
    names = [_SPLIT_NAME.get(s, s) for s in splits]
    head = ["Env", "Method", "Condition"]
    t1 = Table("Satisfaction rate (%) - Table I layout",
               head + [f"{n} {c}" for n in names for c in ("plan", "rollout")]
               + (["Paper plan / rollout"] if paper else []), [])
    t2 = Table("Failure rate (%) and steps of successful episodes - Table IV layout",
               head + [f"{n} {c}" for n in names for c in ("fail P", "fail R", "steps P",
                                                             "steps R")], [])
    t3 = Table("At the env's episode limit, replanning and perturbations",
               head + [f"{n} {c}" for n in names for c in ("sat@limit P", "sat@limit R")]
               + ["replans / ep", "perturbations / ep", "episodes", "seeds"], [])
    for g in groups:
        lead = [g.env_id, g.label, g.condition]
        s = {split: g.summary(split) for split in splits}
        row1 = list(lead)
        row2 = list(lead)
        row3 = list(lead)
        for split in splits:
            row1 += [fmt(s[split]["plan_sat"]), fmt(s[split]["roll_sat"])]
            row2 += [fmt(s[split]["plan_fail"]), fmt(s[split]["roll_fail"]),
                     fmt(s[split]["plan_steps"]), fmt(s[split]["roll_steps"])]
            row3 += [fmt(s[split]["plan_sat_limit"]), fmt(s[split]["roll_sat_limit"])]
        if paper:
            pn = _paper_for(g)
            cells = []
            for split in splits:
                if split in pn:
                    p = pn[split]
                    cells.append(f"{_SPLIT_NAME.get(split, split)} {_fmt_paper(p.get('plan_sat'))}"
                                 f" / {_fmt_paper(p.get('roll_sat'))}")
            row1.append("; ".join(cells) or "-")
        every = [v for split in splits for v in g.per_seed.get(split, {}).values()]
        replans = [v["replans"] for v in every if v["replans"] is not None]
        perts = [v["perturbations"] for v in every if v["perturbations"] is not None]
        n_eps = sum(n for split in splits for n in g.episodes.get(split, {}).values())
        seeds = sorted({seed for split in splits for seed in g.per_seed.get(split, {})})
        row3 += [f"{sum(replans) / len(replans):.1f}" if replans else "-",
                 f"{sum(perts) / len(perts):.2f}" if perts else "-", str(n_eps),
                 " ".join(str(x) for x in seeds)]
        t1.rows.append(row1)
        t2.rows.append(row2)
        t3.rows.append(row3)
    tables = [t1]
    dtl = dtl_table(groups, splits)
    if dtl is not None:
        tables.append(dtl)
    tables += [t2, t3]
    for extra in (pusht_table(groups, paper=paper), quadruped_table(groups, paper=paper)):
        if extra is not None:
            tables.append(extra)
    return Report(groups=list(groups), splits=splits, tables=tables, paper=paper)


def rich_tables(report: Report) -> list[Any]:
    """The tables as rich Tables (printed on stderr by the command)."""
    from rich.table import Table as RichTable

    out = []
    for t in report.tables:
        rt = RichTable(title=t.title, title_justify="left", show_lines=False)
        for k, c in enumerate(t.columns):
            rt.add_column(c, justify="left" if k < t.lead else "right", no_wrap=k >= t.lead)
        for row in t.rows:
            rt.add_row(*row)
        out.append(rt)
    return out


def markdown_table(t: Table) -> str:
    lines = [f"**{t.title}**", "", "| " + " | ".join(t.columns) + " |",
             "|" + "|".join("---" if k < t.lead else "---:" for k in range(len(t.columns)))
             + "|"]
    lines += ["| " + " | ".join(r) + " |" for r in t.rows]
    return "\n".join(lines)


def summary(report: Report, results: Sequence[ResultSet]) -> dict[str, Any]:
    """summary.json: every group's per-seed and aggregated metrics, the paper's numbers."""
    groups = []
    for g in report.groups:
        groups.append({
            "env": g.env_id, "method": g.method, "label": g.label, "settings": g.settings,
            "condition": g.condition,
            "splits": {split: {"episodes": g.episodes.get(split, {}),
                               "per_seed": {str(k): v for k, v in
                                            sorted(g.per_seed.get(split, {}).items())},
                               "mean_std": g.summary(split)}
                       for split in report.splits if split in g.per_seed},
            "paper": {split: {k: list(v) for k, v in d.items()} for split, d in
                      paper_numbers(g.env_id, g.method, g.condition).items()},
        })
    body: dict[str, Any] = {
        "schema": REPORT_SCHEMA,
        "groups": groups,
        # The printed tables cell for cell (Tables I/IV layouts, and II / III when present).
        "tables": [{"title": t.title, "columns": t.columns, "rows": t.rows}
                   for t in report.tables],
        "inputs": [{"path": r.path, "parts": [str(p) for p in r.parts],
                    "content_hashes": r.content_hashes, "env": r.env_id, "method": r.method,
                    "condition": r.condition, "episodes": int(len(r.meta["task"]))}
                   for r in results],
    }
    if _has_dtl(report.groups):
        body["dtl_judge"] = dtl_summary(report)
    return body


def dtl_summary(report: Report) -> dict[str, Any]:
    """summary.json's ``dtl_judge``: per group, the anchored DTL judge's per-seed rates and
    their mean ± std (the same keys as ``groups``' ``plan_sat`` / ``roll_sat``)."""
    return {
        "judge": "LTLDoG's DTL evaluator (doppler_cli.ltl.anchored_verdict): nested temporal "
                 "operators read from step 0, on each episode's executed label trace",
        "groups": [{"env": g.env_id, "method": g.method, "label": g.label,
                    "settings": g.settings, "condition": g.condition,
                    "splits": {split: {"per_seed": {str(k): v for k, v in
                                                    sorted(g.dtl[split].items())},
                                       "mean_std": g.dtl_summary(split)}
                               for split in report.splits if split in g.dtl}}
                   for g in report.groups if g.dtl],
    }


def notes(report: Report) -> str:
    """The paragraph under the tables that says what the numbers are."""
    return ("Mean ± std over seeds (sample std, ddof = 1; — for one seed); rates in %, "
            "steps of satisfied episodes. P = planning (options chained on the model's "
            "predictions), R = "
            "rollout (closed loop in the simulator). Failure = the formula became false; "
            "sat@limit = satisfied within the env's D4RL episode limit."
            + (" PushT score = mean over episodes of the episode's max "
               "clip(coverage / 0.95, 0, 1), rollout." if any(
                   g.env_id in PUSHT_ENVS for g in report.groups) else "")
            + (" DTL = the satisfaction LTLDoG's evaluator judges on the same executed "
               "label traces (nested temporal operators read from step 0, as in LTLDoG's "
               "published figures); every other figure is exact LTLf." if _has_dtl(
                   report.groups) else ""))


def _ci(cell: Mapping[str, Any] | None, digits: int = 1) -> str:
    """``90.2 ± 3.3 [86.0, 94.1]``: mean, sample std over seeds, 95% task-bootstrap CI."""
    if not cell:
        return "-"
    std = "—" if cell["std"] is None else f"{cell['std']:.{digits}f}"
    return (f"{cell['mean']:.{digits}f} ± {std} "
            f"[{cell['ci_low']:.{digits}f}, {cell['ci_high']:.{digits}f}]")


def evidence_table(rows: Sequence[Mapping[str, Any]], reference: str | None = None) -> Table:
    """The statistics of :mod:`.evidence`, one line per (env, label, condition, split); the
    paired column names its reference (``doppler`` unless ``reference`` names another)."""
    out = []
    for r in rows:
        settings = ", ".join(f"{k}={v}" for k, v in sorted(r["settings"].items())) or "-"
        roll = r.get("roll_sat") or {}
        pair = roll.get("paired")
        paper_cell = "-"
        if roll.get("paper") is not None:
            paper_cell = f"{roll['paper']:.1f} ({roll['verdict']})"
        out.append([r["env"], r["label"], r["condition"], r["split"], settings,
                    str(r["tasks"]), str(roll.get("seeds", "-")),
                    str(roll.get("episodes", "-")), _ci(r.get("plan_sat")), _ci(roll),
                    _ci(r.get("roll_score"), 3), _ci(pair), paper_cell])
    return Table("Statistics: mean ± sample std over seeds (ddof = 1) [95% CI, tasks "
                 "resampled within seeds]", ["Env", "Method", "Condition", "Split",
                                             "Settings", "Tasks", "Seeds", "Episodes",
                                             "Plan sat.", "Rollout sat.", "Score",
                                             f"Rollout Δ vs {reference or 'doppler'}",
                                             "Paper rollout (verdict)"],
                 out, lead=5)


def write_report(out_dir: str | os.PathLike[str], results: Sequence[ResultSet], *,
                 paper: bool = False, figures: bool = True, force: bool = False,
                 provenance: Mapping[str, Any] | None = None, videos: bool = True,
                 episodes: Sequence[Mapping[str, Any]] | None = None,
                 episodes_inputs: Sequence[tuple[str, int]] | None = None,
                 reference: str | None = None) -> tuple[Report, Path]:
    """Compute everything and write the report directory atomically: report.md,
    summary.json (with the statistics of :mod:`.evidence`), episodes.csv, the figures and
    report.html (with the inputs' rollout videos unless ``videos`` is False;
    :mod:`.report_html`); returns the report. With ``episodes`` (rows of episodes files,
    ``results`` empty; ``episodes_inputs`` their paths and row counts) the report is made
    from them alone: no trajectory figures, no videos. ``reference`` names the row (by
    label) the paired differences are taken against, instead of the paper's method
    (:mod:`.evidence`)."""
    from doppler_cli.artifacts import atomic_output
    from doppler_cli.artifacts.jsonutil import pretty_json

    from .episodes import episode_rows, write_episodes
    from .evidence import evidence_rows
    from .metrics import method_label

    if episodes is not None:
        from .from_episodes import groups_from_rows

        groups = groups_from_rows(episodes)
        rows = list(episodes)
        videos = False
    else:
        groups = group_metrics(results)
        rows = episode_rows(groups)
    attach_dtl(groups, rows)
    evidence = evidence_rows(rows, paper_numbers, method_label, reference)
    report = build_report(groups, paper=paper)
    report.tables.append(evidence_table(evidence, reference))
    out = Path(out_dir)
    with atomic_output(out, force=force, is_dir=True) as tmp:
        made: list[tuple[str, str]] = []
        if figures:
            from .figures import satisfaction_bars, trajectory_figures

            made.append(("Satisfaction", satisfaction_bars(report, tmp / "satisfaction.png",
                                                           paper=paper)))
            if episodes is None:  # trajectories are not in an episodes file
                for title, name in trajectory_figures(report, tmp):
                    made.append((title, name))
        write_episodes(rows, tmp / "episodes.csv")
        body = summary(report, results)
        body["statistics"] = evidence
        if reference is not None:
            body["paired_reference"] = reference
        if episodes_inputs is not None:
            body["inputs"] = [{"episodes": p, "rows": n} for p, n in episodes_inputs]
        if provenance is not None:
            body["provenance"] = dict(provenance)
        (tmp / "summary.json").write_text(pretty_json(body), encoding="utf-8")
        md = ["# doppler report", ""]
        for t in report.tables:
            md += [markdown_table(t), ""]
        md += [notes(report), ""]
        for title, name in made:
            if name:
                md += [f"## {title}", "", f"![{title}]({name})", ""]
        md += ["## Inputs", ""]
        md += [f"- `{r.path}`: {r.env_id}, {r.method}, {r.condition}, "
               f"{len(r.meta['task'])} episodes" for r in results]
        for p, n in episodes_inputs or ():
            md.append(f"- `{p}`: {n} episode rows")
        (tmp / "report.md").write_text("\n".join(md) + "\n", encoding="utf-8")
        from .report_html import write_html

        write_html(tmp, report, results, notes=notes(report), figures=made, videos=videos)
    return report, out
