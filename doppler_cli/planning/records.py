"""Plan records (DESIGN §3.4, the plan stream): one JSON object per (task, start).

Schema ``doppler.plan/1``::

    schema         "doppler.plan/1"
    task           task id "<task file stem>:<line>" (e.g. "maze2d-until-train:3")
    split          "train" / "test" (from the task file's name, or plan --split), else "all"
    formula        the task's formula, canonical text
    start_index    which seeded start of the task (0..N-1)
    env            env id
    start          the start's sim state (full precision: rollout starts exactly there)
    seed           the planner's seed
    method         method name; settings: its settings (m, zeta, ...; precision when not
                   float32: plan --precision; sampling_steps when fewer than the model's
                   T: plan --sampling-steps; rollout replans with both)
    planner        replan_every, max_steps, max_options, episode_limit, batch
    models         {role: {"path", "content_hash"}} (rollout refuses other models)
    mode           "planning"
    propositions   the env's propositions (label columns)
    states         the imagined plan's obs s_0..s_n (n + 1 rows, env units, 6 decimals)
    actions        the plan's actions a_0..a_{n-1} (n rows)
    labels         true propositions of each planned state s_0..s_n (lists of names)
    verdict        satisfied / violated (open formulas judged at the end, finite-trace LTL)
    end            true / false / open: φ when planning stopped (open = step limit)
    steps          n; final_formula: φ after the last step
    verdict_limit, end_limit, steps_limit   the same at the env's D4RL episode limit
    replans        decisions made; decision_steps: the step of each; scores: its Q

Anyone can recheck a verdict: progress the formula on ``labels`` from row 0.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from doppler_cli.errors import InputError
from doppler_cli.ltl import Formula, LTLSyntaxError, parse

from .planner import EpisodeResult

__all__ = ["PLAN_SCHEMA", "PlanRecord", "parse_record", "plan_record", "split_of"]

PLAN_SCHEMA = "doppler.plan/1"
DECIMALS = 6  # 1e-6 env units: far below any region edge; full repr would double the size
REQUIRED = ("task", "formula", "env", "start", "seed", "method", "models", "start_index")


def split_of(stem: str) -> str:
    """``maze2d-until-train`` -> ``train``; ``...-test`` -> ``test``; ``...-val`` -> ``val``;
    else ``all``."""
    name = stem.lower()
    for split in ("train", "test", "val"):
        if name.endswith(f"-{split}") or name.endswith(f"_{split}") or name == split:
            return split
    return "all"


def _rounded(a: np.ndarray) -> list[list[float]]:
    return np.round(np.asarray(a, np.float64), DECIMALS).tolist()


def plan_record(result: EpisodeResult, *, env_id: str, method: str, models: Mapping[str, Any],
                planner: Mapping[str, Any], split: str, start_index: int,
                propositions: list[str], mode: str = "planning") -> dict[str, Any]:
    """The record of one planned episode (see the module docstring)."""
    spec = result.spec
    labels = [[p for p, v in zip(propositions, row, strict=True) if v] for row in result.labels]
    return {
        "schema": PLAN_SCHEMA,
        "task": spec.task,
        "split": split,
        "formula": str(spec.formula),
        "start_index": int(start_index),
        "env": env_id,
        "start": np.asarray(spec.start, np.float64).tolist(),
        "seed": int(spec.seed),
        "method": method,
        "settings": dict(spec.settings),
        "planner": dict(planner),
        "models": {k: dict(v) for k, v in models.items()},
        "mode": mode,
        "propositions": list(propositions),
        "states": _rounded(result.obs),
        "actions": _rounded(result.action[: result.steps]),
        "labels": labels,
        "verdict": result.verdict,
        "end": result.end,
        "steps": result.steps,
        "final_formula": result.final_formula,
        "verdict_limit": result.verdict_limit,
        "end_limit": result.end_limit,
        "steps_limit": result.steps_limit,
        "replans": result.replans,
        "decision_steps": result.decision_steps,
        # null, not NaN, where a method has no score (diffuser): strict JSON readers (jq)
        # refuse NaN.
        "scores": [round(s, 6) if math.isfinite(s) else None for s in result.scores],
    }


@dataclass(frozen=True)
class PlanRecord:
    """A validated plan record, as rollout needs it (the raw dict is kept in ``raw``)."""

    task: str
    split: str
    formula: Formula
    start_index: int
    env: str
    start: np.ndarray
    seed: int
    method: str
    settings: dict[str, Any]
    planner: dict[str, Any]
    models: dict[str, dict[str, Any]]
    verdict: str | None
    end: str | None
    steps: int | None
    verdict_limit: str | None
    raw: dict[str, Any]

    @property
    def key(self) -> str:
        return f"{self.task}#{self.start_index}"


def parse_record(rec: Mapping[str, Any], *, where: str, line: int,
                 propositions: list[str] | None = None) -> PlanRecord:
    """Validate one record; InputError ``file:line: ...`` naming what is wrong."""

    def fail(msg: str) -> InputError:
        return InputError(msg, path=where, line=line)

    schema = rec.get("schema", PLAN_SCHEMA)
    if schema != PLAN_SCHEMA:
        raise fail(f"not a plan record (schema {schema!r}, expected {PLAN_SCHEMA!r})")
    missing = [k for k in REQUIRED if k not in rec]
    if missing:
        raise fail(f"not a plan record: missing {', '.join(missing)}")
    try:
        formula = parse(str(rec["formula"]), propositions)
    except LTLSyntaxError as exc:
        raise fail(f"formula {rec['formula']!r}: {exc.message}") from None
    try:
        start = np.asarray(rec["start"], dtype=np.float64).reshape(-1)
    except (TypeError, ValueError):
        raise fail("start: expected a list of numbers (the sim state)") from None
    if start.size == 0 or not np.all(np.isfinite(start)):
        raise fail("start: expected finite numbers (the sim state)")
    models = rec["models"]
    if not isinstance(models, dict) or not all(
            isinstance(v, dict) and "path" in v for v in models.values()):
        raise fail("models: expected {role: {path, content_hash}}")
    for name in ("seed", "start_index"):
        if not isinstance(rec[name], int) or isinstance(rec[name], bool) or rec[name] < 0:
            raise fail(f"{name}: expected an integer >= 0")
    settings = rec.get("settings") or {}
    if isinstance(settings, dict) and "precision" in settings:
        from .plan_stage import PRECISIONS

        if settings["precision"] not in PRECISIONS:
            raise fail(f"settings.precision: expected one of {', '.join(PRECISIONS)}, got "
                       f"{settings['precision']!r}")
    if isinstance(settings, dict) and "sampling_steps" in settings:
        k = settings["sampling_steps"]
        if not isinstance(k, int) or isinstance(k, bool) or k < 1:
            raise fail(f"settings.sampling_steps: expected an integer >= 1, got {k!r}")
    steps = rec.get("steps")
    return PlanRecord(
        task=str(rec["task"]), split=str(rec.get("split", "all")), formula=formula,
        start_index=int(rec["start_index"]), env=str(rec["env"]), start=start,
        seed=int(rec["seed"]), method=str(rec["method"]),
        settings=dict(rec.get("settings") or {}), planner=dict(rec.get("planner") or {}),
        models={k: dict(v) for k, v in models.items()},
        verdict=rec.get("verdict"), end=rec.get("end"),
        steps=int(steps) if isinstance(steps, int) else None,
        verdict_limit=rec.get("verdict_limit"), raw=dict(rec),
    )
