"""Rollout results (DESIGN §3.5): episodes in the dataset layout, plus the resume store.

Arrays (one row per state; an episode of n steps has n + 1 rows, s_0..s_n)::

    data/obs (T, obs_dim) f32   data/action (T, act_dim) f32 (row t -> t+1; 0 on the last row
    data/sim_state (T, S) f64   and on a teleport)      data/labels (T, P) u8 (judged by)
    data/perturbed (T,) u8      1 where the transition from this row was a teleport
    meta/episode_ends (E,)      cumulative row counts
    meta/task, meta/formula, meta/split, meta/final_formula      (E,) text
    meta/verdict, meta/end, meta/verdict_limit, meta/end_limit   (E,) text
    meta/steps, meta/steps_limit, meta/replans, meta/perturbations, meta/start_index,
    meta/seed                                                    (E,) int64
    meta/plan_verdict, meta/plan_end, meta/plan_verdict_limit    (E,) text ("" without a plan)
    meta/plan_steps                                              (E,) int64 (-1 without)
    meta/score, meta/plan_score                                  (E,) f64 (NaN without)
    meta/score_step                                              (E,) int64 (-1 without)
    data/task_reward (T,) f64    only for envs with a task reward (PushT)

**Score** (DESIGN §5.4, PushT): an episode's score is the max over its rows s_0..s_n of the
env's task reward R(s) = clip(coverage / 0.95, 0, 1), coverage = area(goal T ∩ block T) /
area(goal T) of the block pose in ``data/obs`` (block x, y, angle = columns 2..4; the goal
pose and threshold are in the ``env_spec`` attr). ``data/task_reward`` holds R of every row
and ``meta/score_step`` the first row reaching the max, so the score can be rechecked from the
block poses alone. ``meta/plan_score`` is the same max over the plan record's ``states`` (the
planning mode's imagined episode). Envs without a task reward (Maze2d, quadruped) store NaN
and -1 and no ``data/task_reward``.

Root attrs: env_id, env_spec, propositions, regions, method, settings, planner, models,
rollout (seed, perturb, control noise), perturbation_events, provenance. ``doppler report``
reads the planning column from ``meta/plan_*`` (copied from the plan records) and the rollout
column from the rest, so one results artifact holds a method's whole Table I row.

The resume store (:class:`ChunkStore`) keeps each finished chunk of episodes beside the output
(``.<name>.partial/chunk-NNNNN.npz`` + ``.json``) so ``rollout --resume`` skips them; a chunk
is accepted only if its episode keys are the ones the stream puts in that chunk now.
"""

from __future__ import annotations

import json
import shutil
import zipfile
import zlib
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from doppler_cli.artifacts.atomic import atomic_output
from doppler_cli.errors import InputError

from .perturb import PerturbEvent
from .planner import EpisodeResult, EpisodeSpec
from .records import PlanRecord

__all__ = ["ChunkStore", "results_arrays", "summary_line"]

_TEXT = ("task", "formula", "split", "final_formula", "verdict", "end", "verdict_limit",
         "end_limit", "plan_verdict", "plan_end", "plan_verdict_limit")
_INTS = ("steps", "steps_limit", "replans", "perturbations", "start_index", "seed",
         "plan_steps", "score_step")
_FLOATS = ("score", "plan_score")


def task_reward_fn(env_id: str) -> Any:
    """The env's vectorized task reward R(obs), or None (Maze2d, quadruped)."""
    # The env registry's table, which the critic's combined reward reads too, so the score
    # and the training reward cannot disagree about which envs have one.
    from doppler_cli.envs.registry import task_reward

    return task_reward(env_id)


def episode_score(rewards: np.ndarray | None) -> tuple[float, int]:
    """(max R over the rows, first row reaching it), (NaN, -1) without a task reward."""
    if rewards is None or len(rewards) == 0:
        return float("nan"), -1
    r = np.asarray(rewards, dtype=np.float64)
    return float(r.max()), int(np.argmax(r))


def _task_rewards(result: EpisodeResult, record: PlanRecord) -> np.ndarray | None:
    fn = task_reward_fn(record.env)
    return None if fn is None else np.asarray(fn(np.asarray(result.obs, np.float64)),
                                              np.float64)


def _plan_score(record: PlanRecord) -> float:
    fn = task_reward_fn(record.env)
    states = record.raw.get("states")
    if fn is None or not states:
        return float("nan")
    try:
        obs = np.asarray(states, dtype=np.float64)
        return float(np.max(fn(obs)))
    except ValueError as exc:  # a record whose states are not this env's observations
        raise InputError(f"plan record {record.key}: states: {exc}") from None


def episode_meta(result: EpisodeResult, record: PlanRecord,
                 rewards: np.ndarray | None = None) -> dict[str, Any]:
    """The per-episode values of one result (the ``meta/*`` rows); ``rewards`` are the rows'
    task rewards when already computed."""
    raw = record.raw
    plan_steps = raw.get("steps")
    if rewards is None:
        rewards = _task_rewards(result, record)
    score, score_step = episode_score(rewards)
    return {
        "task": record.task, "formula": str(record.formula), "split": record.split,
        "final_formula": result.final_formula, "verdict": result.verdict, "end": result.end,
        "verdict_limit": result.verdict_limit, "end_limit": result.end_limit,
        "plan_verdict": str(raw.get("verdict") or ""), "plan_end": str(raw.get("end") or ""),
        "plan_verdict_limit": str(raw.get("verdict_limit") or ""),
        "steps": result.steps, "steps_limit": result.steps_limit, "replans": result.replans,
        "perturbations": len(result.perturbations), "start_index": record.start_index,
        "seed": result.spec.seed,
        "plan_steps": int(plan_steps) if isinstance(plan_steps, int) else -1,
        "score": score, "score_step": score_step, "plan_score": _plan_score(record),
    }


def summary_line(result: EpisodeResult, record: PlanRecord) -> dict[str, Any]:
    """The JSON line ``rollout`` prints per episode."""
    meta = episode_meta(result, record)
    return {
        "task": meta["task"], "start_index": meta["start_index"], "split": meta["split"],
        "formula": meta["formula"], "verdict": meta["verdict"], "end": meta["end"],
        "steps": meta["steps"], "verdict_limit": meta["verdict_limit"],
        "replans": meta["replans"], "perturbations": meta["perturbations"],
        "plan_verdict": meta["plan_verdict"] or None, "seed": meta["seed"],
        **({"score": round(meta["score"], 6)} if np.isfinite(meta["score"]) else {}),
    }


def results_arrays(results: Sequence[EpisodeResult], records: Sequence[PlanRecord]
                   ) -> dict[str, np.ndarray]:
    """Stack episodes into the rollout results layout (module docstring)."""
    if not results:
        raise ValueError("no episodes")
    lengths = [len(r.obs) for r in results]
    arrays: dict[str, np.ndarray] = {
        "data/obs": np.concatenate([r.obs for r in results]).astype(np.float32),
        "data/action": np.concatenate([r.action for r in results]).astype(np.float32),
        "data/sim_state": np.concatenate([
            r.sim_state if r.sim_state is not None else np.zeros((len(r.obs), 0))
            for r in results]).astype(np.float64),
        "data/labels": np.concatenate([r.labels for r in results]).astype(np.uint8),
        "data/perturbed": np.concatenate([r.perturbed for r in results]).astype(np.uint8),
        "meta/episode_ends": np.cumsum(lengths).astype(np.int64),
    }
    rewards = [_task_rewards(r, rec) for r, rec in zip(results, records, strict=True)]
    metas = [episode_meta(r, rec, rw) for r, rec, rw in zip(results, records, rewards,
                                                             strict=True)]
    for name in _TEXT:
        arrays[f"meta/{name}"] = np.array([m[name] for m in metas], dtype=str)
    for name in _INTS:
        arrays[f"meta/{name}"] = np.array([m[name] for m in metas], dtype=np.int64)
    for name in _FLOATS:
        arrays[f"meta/{name}"] = np.array([m[name] for m in metas], dtype=np.float64)
    if all(rw is not None for rw in rewards):
        arrays["data/task_reward"] = np.concatenate(rewards).astype(np.float64)  # type: ignore[arg-type]
    return arrays


def perturbation_events(results: Sequence[EpisodeResult], offset: int = 0
                        ) -> list[dict[str, Any]]:
    """Every perturbation, with its episode number."""
    return [{"episode": offset + i, **e.to_dict()} for i, r in enumerate(results)
            for e in r.perturbations]


# -- resume -------------------------------------------------------------------------------------
class ChunkStore:
    """Finished chunks of a rollout beside its output, for ``--resume``."""

    def __init__(self, output: Path, fingerprint: Mapping[str, Any]) -> None:
        self.dir = output.with_name(f".{output.name}.partial")
        self.fingerprint = json.loads(json.dumps(dict(fingerprint), sort_keys=True))
        self.created = False  # whether open() made the store (a failed run removes only that)

    def open(self, resume: bool) -> int:
        """Prepare the store; with ``resume`` keep what matches and return the chunks found.
        Without it any earlier store is discarded (a fresh run)."""
        meta = self.dir / "run.json"
        if self.dir.exists() and resume and meta.exists():
            try:
                old = json.loads(meta.read_text(encoding="utf-8"))
            except (OSError, json.JSONDecodeError):
                old = None
            if old != self.fingerprint:
                raise InputError("the unfinished rollout there was run with other settings, "
                                 "seed or models; rerun without --resume (or with the same "
                                 "flags)", path=str(self.dir))
            return len(list(self.dir.glob("chunk-*.json")))
        if self.dir.exists():
            shutil.rmtree(self.dir)
        self.dir.mkdir(parents=True)
        self.created = True
        meta.write_text(json.dumps(self.fingerprint, sort_keys=True), encoding="utf-8")
        return 0

    def _paths(self, index: int) -> tuple[Path, Path]:
        return self.dir / f"chunk-{index:05d}.npz", self.dir / f"chunk-{index:05d}.json"

    def save(self, index: int, results: Sequence[EpisodeResult]) -> None:
        """Store a finished chunk (the .json is written last: it marks the chunk complete)."""
        npz, js = self._paths(index)
        arrays: dict[str, np.ndarray] = {}
        info = []
        for j, r in enumerate(results):
            arrays[f"{j}/obs"] = r.obs
            arrays[f"{j}/action"] = r.action
            arrays[f"{j}/labels"] = r.labels
            arrays[f"{j}/perturbed"] = r.perturbed
            if r.sim_state is not None:
                arrays[f"{j}/sim_state"] = r.sim_state
            info.append({
                "key": r.spec.key, "end": r.end, "verdict": r.verdict, "steps": r.steps,
                "final_formula": r.final_formula, "end_limit": r.end_limit,
                "verdict_limit": r.verdict_limit, "steps_limit": r.steps_limit,
                "decision_steps": r.decision_steps, "scores": r.scores,
                "perturbations": [e.to_dict() for e in r.perturbations]})
        with atomic_output(npz, force=True) as tmp, open(tmp, "wb") as f:
            np.savez(f, **arrays)
        with atomic_output(js, force=True) as tmp:
            tmp.write_text(json.dumps(info), encoding="utf-8")

    def load(self, index: int, specs: Sequence[EpisodeSpec]) -> list[EpisodeResult] | None:
        """The stored chunk if it holds exactly these episodes, else None (rerun it). A
        damaged chunk (a truncated .npz or .json, a missing array: a crash while it was
        copied) is logged on stderr and run again."""
        npz, js = self._paths(index)
        if not js.exists() or not npz.exists():
            return None
        try:
            info = json.loads(js.read_text(encoding="utf-8"))
            if [i["key"] for i in info] != [s.key for s in specs]:
                return None
            with np.load(npz, allow_pickle=False) as data:
                return [_stored_result(data, j, i, spec)
                        for j, (i, spec) in enumerate(zip(info, specs, strict=True))]
        except (OSError, EOFError, ValueError, KeyError, TypeError, zipfile.BadZipFile,
                zlib.error) as exc:
            from doppler_cli.console import log

            log(f"rollout: chunk {index} in {self.dir} is damaged "
                f"({type(exc).__name__}: {exc}); running it again")
            return None

    def remove(self) -> None:
        shutil.rmtree(self.dir, ignore_errors=True)


def _stored_result(data: Any, j: int, i: Mapping[str, Any], spec: EpisodeSpec
                   ) -> EpisodeResult:
    """Episode ``j`` of a stored chunk: its arrays read in full (so a damaged member fails
    here, not later) and its ``info`` entry."""
    def array(name: str) -> np.ndarray:
        return np.array(data[f"{j}/{name}"])

    return EpisodeResult(
        spec=spec, obs=array("obs"), action=array("action"), labels=array("labels"),
        perturbed=array("perturbed"),
        sim_state=array("sim_state") if f"{j}/sim_state" in data else None,
        end=i["end"], verdict=i["verdict"], steps=i["steps"],
        final_formula=i["final_formula"], end_limit=i["end_limit"],
        verdict_limit=i["verdict_limit"], steps_limit=i["steps_limit"],
        decision_steps=list(i["decision_steps"]), scores=list(i["scores"]),
        perturbations=[PerturbEvent(step=e["step"], source=tuple(e["from"]),
                                    target=tuple(e["to"]), near=e["near"],
                                    formula=e["formula"])
                       for e in i["perturbations"]])
