"""Results as data: one row per episode and mode, the table every reported number is made from.

``episodes.csv`` (written by ``doppler report`` beside ``summary.json``; DESIGN §3.6) has the
columns :data:`COLUMNS`:

* ``env, method, label, condition`` -- the group (``label`` names non-default settings);
* ``seed, split, task, formula, start`` -- the episode (``start`` is the start index, identical
  across methods, so rows of two methods with the same ``(seed, task, start)`` are paired);
* ``mode`` -- ``plan`` (the imagined plan, judged by the planner) or ``rollout`` (the
  simulator);
* ``verdict`` -- ``satisfied``; ``violated`` when the formula progressed to false; ``open``
  when the episode ended with the formula still undecided (it does not count as satisfied);
* ``steps`` -- env steps of the episode.

and after them :data:`EXTRA_COLUMNS`, so the file alone regenerates ``summary.json``
(``doppler report --episodes``): ``score`` (PushT's episode score, empty where undefined),
``limit_verdict`` (the verdict at the env's D4RL episode limit), ``replans`` and
``perturbations`` (rollout rows; empty on plan rows), ``settings`` (the group's planner
settings as JSON: ζ, M, the option rule, ...) and ``dtl_verdict`` (``satisfied`` / ``violated``
by LTLDoG's anchored DTL judge, :func:`doppler_cli.ltl.anchored_verdict`, on the episode's
executed label trace; empty where the trace is not at hand: plan rows, whose imagined labels
the rollout results do not keep, and files written before the column, which read back with it
empty).

Rows are sorted by every column before ``mode``, so two reports over the same episodes give
the same bytes whatever order their inputs came in.
"""

from __future__ import annotations

import csv
import gzip
import io
import os
from collections.abc import Iterable, Mapping, Sequence
from typing import Any

from .metrics import Group

__all__ = ["COLUMNS", "EXTRA_COLUMNS", "dtl_rates", "episode_rows", "episode_verdict",
           "join_episodes", "read_episodes", "satisfaction_table", "write_episodes"]

COLUMNS = ("env", "method", "label", "condition", "seed", "split", "task", "formula", "start",
           "mode", "verdict", "steps")
EXTRA_COLUMNS = ("score", "limit_verdict", "replans", "perturbations", "settings",
                 "dtl_verdict")


def _num(meta: Mapping[str, Any], name: str, i: int) -> str:
    """A per-episode number as text, empty where the results lack it or it is undefined."""
    if name not in meta:
        return ""
    v = float(meta[name][i])
    return "" if v != v else repr(v) if name.endswith("score") else str(int(v))


def episode_verdict(verdict: str, end: str) -> str:
    """The three-way verdict of an episode from its LTLf verdict and the formula's end value:
    ``satisfied``, ``violated`` (the formula progressed to false) or ``open`` (neither, when
    the step limit came first)."""
    if verdict == "satisfied":
        return "satisfied"
    return "violated" if end == "false" else "open"


def _dtl(rs: Any, i: int) -> str:
    """Episode ``i``'s anchored DTL verdict, empty for results that cannot give one."""
    verdicts = getattr(rs, "dtl_verdicts", None)
    return verdicts()[i] if verdicts is not None else ""


def episode_rows(groups: Iterable[Group]) -> list[dict[str, Any]]:
    """The rows of every counted episode of ``groups`` (plan rows only where the results
    carry the plan's outcome)."""
    import json

    rows: list[dict[str, Any]] = []
    for g in groups:
        settings = json.dumps(getattr(g, "settings", {}) or {}, sort_keys=True)
        for rs, i in g.sources:
            m = rs.meta
            base = {"env": g.env_id, "method": g.method, "label": g.label,
                    "condition": g.condition, "seed": int(m["seed"][i]),
                    "split": str(m["split"][i]), "task": str(m["task"][i]),
                    "formula": str(m["formula"][i]), "start": int(m["start_index"][i])}
            if str(m["plan_verdict"][i]):
                rows.append({**base, "mode": "plan",
                             "verdict": episode_verdict(str(m["plan_verdict"][i]),
                                                        str(m["plan_end"][i])),
                             "steps": int(m["plan_steps"][i]),
                             "score": _num(m, "plan_score", i),
                             "limit_verdict": str(m.get("plan_verdict_limit",
                                                        m["plan_verdict"])[i]),
                             "replans": "", "perturbations": "", "settings": settings,
                             "dtl_verdict": ""})
            rows.append({**base, "mode": "rollout",
                         "verdict": episode_verdict(str(m["verdict"][i]), str(m["end"][i])),
                         "steps": int(m["steps"][i]), "score": _num(m, "score", i),
                         "limit_verdict": str(m.get("verdict_limit", m["verdict"])[i]),
                         "replans": _num(m, "replans", i),
                         "perturbations": _num(m, "perturbations", i), "settings": settings,
                         "dtl_verdict": _dtl(rs, i)})
    rows.sort(key=lambda r: tuple(r[c] for c in COLUMNS))
    return rows


def write_episodes(rows: Sequence[Mapping[str, Any]], path: str | os.PathLike[str]) -> None:
    """Write ``rows`` as CSV (gzip when the name ends in ``.gz``, with a fixed mtime so the
    bytes depend on the rows only). Not atomic by itself: callers write into a temp folder."""
    buf = io.StringIO()
    fields = [*COLUMNS, *EXTRA_COLUMNS]
    writer = csv.DictWriter(buf, fieldnames=fields, lineterminator="\n")
    writer.writeheader()
    for row in rows:
        writer.writerow({c: row.get(c, "") for c in fields})
    data = buf.getvalue().encode()
    if str(path).endswith(".gz"):
        with open(path, "wb") as raw, gzip.GzipFile(fileobj=raw, mode="wb", mtime=0,
                                                     filename="") as f:
            f.write(data)
    else:
        with open(path, "wb") as f:
            f.write(data)


def read_episodes(path: str | os.PathLike[str]) -> list[dict[str, Any]]:
    """The rows of an ``episodes.csv`` (or ``.csv.gz``), with ``seed``, ``start`` and
    ``steps`` as ints (the extra columns as text, empty where a file lacks them); InputError
    naming the file and line for a file that is not one."""
    from doppler_cli.errors import InputError

    opener = gzip.open if str(path).endswith(".gz") else open
    try:
        with opener(path, "rt", newline="") as f:  # type: ignore[operator]
            reader = csv.DictReader(f)
            missing = [c for c in COLUMNS if c not in (reader.fieldnames or [])]
            if missing:
                raise InputError(f"not an episodes file (no column {missing[0]!r})",
                                 path=str(path))
            rows = list(reader)
    except (OSError, UnicodeDecodeError, csv.Error) as e:
        raise InputError(f"cannot read episodes file ({e})", path=str(path)) from e
    for k, r in enumerate(rows):
        for c in EXTRA_COLUMNS:
            r[c] = r.get(c) or ""
        try:
            for c in ("seed", "start", "steps"):
                r[c] = int(r[c])
        except (TypeError, ValueError):
            raise InputError(f"field {c!r} is not an integer", path=str(path),
                             line=k + 2) from None
    return rows


def join_episodes(paths: Sequence[str | os.PathLike[str]]
                  ) -> tuple[list[dict[str, Any]], list[tuple[str, int]]]:
    """The rows of several episodes files as one table, sorted as :func:`episode_rows` sorts
    (so the order of the files does not matter), and each file's path and row count.
    InputError naming the file where an episode (env, label, condition, seed, split, task,
    start, mode) is also in an earlier file: two reports' rows are joined, never counted
    twice."""
    from doppler_cli.errors import InputError

    key_cols = ("env", "label", "condition", "seed", "split", "task", "start", "mode")
    seen: dict[tuple[Any, ...], str] = {}
    rows: list[dict[str, Any]] = []
    counts: list[tuple[str, int]] = []
    for path in paths:
        mine = read_episodes(path)
        for k, r in enumerate(mine):
            key = tuple(r[c] for c in key_cols)
            if key in seen and seen[key] != str(path):
                where = dict(zip(key_cols, key, strict=True))
                raise InputError(f"episode {where} is also in {seen[key]}", path=str(path),
                                 line=k + 2)
            seen[key] = str(path)
        rows += mine
        counts.append((str(path), len(mine)))
    if len(paths) > 1:
        rows.sort(key=lambda r: tuple(r[c] for c in COLUMNS))
    return rows, counts


RowKey = tuple[str, str, str, str, str, str]


def satisfaction_table(rows: Iterable[Mapping[str, Any]]
                       ) -> dict[RowKey, dict[int, dict[str, list[float]]]]:
    """``(env, label, condition, split, mode, method) -> seed -> task -> per-start 0/1``, the
    input of :func:`doppler_cli.evaluation.stats.bootstrap_rate` (starts in index order, so
    two methods' lists pair by position)."""
    table: dict[RowKey, dict[int, dict[str, list[tuple[int, float]]]]] = {}
    for r in rows:
        key = (r["env"], r["label"], r["condition"], r["split"], r["mode"], r["method"])
        table.setdefault(key, {}).setdefault(int(r["seed"]), {}).setdefault(
            r["task"], []).append((int(r["start"]), float(r["verdict"] == "satisfied")))
    return {k: {s: {t: [v for _, v in sorted(vals)] for t, vals in tasks.items()}
                for s, tasks in seeds.items()} for k, seeds in table.items()}


GroupKey = tuple[str, str, str, str]


def dtl_rates(rows: Iterable[Mapping[str, Any]]
              ) -> dict[GroupKey, dict[str, dict[int, dict[str, float | None]]]]:
    """``(env, method, settings JSON, condition) -> split -> seed -> {plan_sat, roll_sat}``:
    the satisfaction rate (%) by the anchored DTL judge over the rows of that mode that have
    a ``dtl_verdict`` (None where none has); groups and pools with no such row are left out.
    The settings are JSON with sorted keys, as :func:`.metrics.group_metrics` keys groups."""
    import json

    counts: dict[GroupKey, dict[str, dict[int, dict[str, list[int]]]]] = {}
    for r in rows:
        v = r.get("dtl_verdict") or ""
        if not v:
            continue
        key = (r["env"], r["method"], json.dumps(json.loads(r.get("settings") or "{}"),
                                                 sort_keys=True), r["condition"])
        name = "plan_sat" if r["mode"] == "plan" else "roll_sat"
        c = counts.setdefault(key, {}).setdefault(r["split"], {}).setdefault(
            int(r["seed"]), {"plan_sat": [0, 0], "roll_sat": [0, 0]})[name]
        c[0] += v == "satisfied"
        c[1] += 1
    return {key: {split: {seed: {name: (100.0 * (ok / n) if n else None)
                                 for name, (ok, n) in per.items()}
                          for seed, per in sorted(seeds.items())}
                  for split, seeds in splits.items()}
            for key, splits in counts.items()}
