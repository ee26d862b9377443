"""Evaluation metrics (DESIGN §7.4) from rollout results: per seed, then mean ± std over seeds.

Rollout results (``doppler rollout``) hold per episode the rollout outcome and, copied from the
plan record, the planning outcome; so one results artifact gives both columns of Table I.
Episodes are pooled per (env, method, settings, condition, split, seed) before any rate is
computed, so shards of one run, or one merged file, give exactly the same numbers; an episode
given twice (a part directory and a merged copy of it: the same group, models, task, start and
seed) is counted once.

Per split and seed, for planning (``plan``) and rollout (``roll``):

* ``sat``   -- satisfaction rate (%): the final verdict is satisfied;
* ``fail``  -- failure rate (%): the formula progressed to false (an open formula judged at the
  step limit is not a failure, though it is not a success either);
* ``steps`` -- mean steps of the satisfied episodes (the paper's "successful steps");
* ``sat_limit`` -- satisfaction at the env's D4RL episode limit (600 / 800 steps for Maze2d);
* ``replans``, ``perturbations`` -- means per episode (rollout only);
* ``score`` (PushT, DESIGN §5.4) -- mean over the episodes of each episode's score, the max over
  its states of clip(coverage / 0.95, 0, 1) (``meta/score``, ``meta/plan_score`` of the
  results; ``planning.results``): ``plan_score`` on the imagined plan, ``roll_score`` in the
  simulator; undefined for envs without a task reward (NaN in the results).

Across seeds each metric is reported as mean and sample std (ddof = 1; None for one seed), with
the number of seeds; a metric undefined for a seed (no satisfied episode: no steps) is left out.

A second judge (:data:`DTL_METRICS`, kept apart from :data:`METRICS` so the default figures and
their keys stay as they are): ``plan_sat`` / ``roll_sat`` as judged by LTLDoG's evaluator
(:func:`doppler_cli.ltl.anchored_verdict`) on each episode's executed label trace
(:meth:`ResultSet.dtl_verdicts`), over the episodes that have one; ``Group.dtl`` holds them per
split and seed, the report fills it from the episode rows (``episodes.dtl_rates``).
"""

from __future__ import annotations

import json
import os
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from doppler_cli.console import log
from doppler_cli.errors import InputError

__all__ = ["DTL_METRICS", "METRICS", "Group", "ResultSet", "aggregate", "condition_of",
           "group_metrics", "load_results", "method_label", "paper_comparable"]

METRICS = ("plan_sat", "plan_fail", "plan_steps", "plan_sat_limit", "roll_sat", "roll_fail",
           "roll_steps", "roll_sat_limit", "replans", "perturbations", "plan_score",
           "roll_score")
# Satisfaction by LTLDoG's anchored DTL judge (module docstring).
DTL_METRICS = ("plan_sat", "roll_sat")
DEFAULT_SETTINGS = {"m": 4, "zeta": 1.0}
# Settings a record carries only when not at their default (plan --critic-value,
# --option-select).
OPTIONAL_SETTINGS = {"value": "q1", "select": "critic", "open_loop_steps": "plan",
                     "precision": "float32", "critic_inputs": "rows", "critic_target": "plain",
                     "critic_reward": "learned",  # "known": Q = r_Ψ + (1 - end) H
                     "sampling_steps": 0,  # 0: all T reverse steps (plan --sampling-steps)
                     "inpaint": "obs",  # the option model's start conditioning
                     "regressor": "classifier",  # LTLDoG-R's regressor target ("value")
                     "max_steps": 0}  # 0: the env's own step limit (a longer one is recorded)
_META = ("task", "split", "formula", "seed", "start_index", "verdict", "end", "steps",
         "verdict_limit", "plan_verdict", "plan_end", "plan_steps", "plan_verdict_limit",
         "replans", "perturbations")
# Per-episode scores (PushT); results written before they existed read as NaN (undefined).
_OPTIONAL_FLOATS = ("score", "plan_score")


def condition_of(rollout: Mapping[str, Any] | None) -> str:
    """``nominal``, ``perturbed`` and/or ``noise σ``: how the rollout was disturbed."""
    r = rollout or {}
    parts = []
    if r.get("perturb"):
        parts.append("perturbed")
    if r.get("control_noise"):
        parts.append(f"noise {r['control_noise']:g}")
    return " + ".join(parts) or "nominal"


def method_label(method: str, settings: Mapping[str, Any]) -> str:
    """``doppler``, or ``doppler (m=8)`` when settings differ from the method's own deployment
    defaults (what ``plan`` records without flags: a baseline's fixed settings, such as
    diffuser's m = 1, are not a variant)."""
    from doppler_cli.errors import InputError
    from doppler_cli.planning.methods import get_method

    try:
        defaults = get_method(method).settings(DEFAULT_SETTINGS["m"], DEFAULT_SETTINGS["zeta"])
    except InputError:  # results of a method this install does not know
        defaults = dict(DEFAULT_SETTINGS)
    defaults = {**OPTIONAL_SETTINGS, **defaults}
    diff = {k: v for k, v in settings.items() if k in defaults and v != defaults[k]}
    if not diff:
        return method
    return f"{method} ({', '.join(f'{k}={v:g}' if isinstance(v, float) else f'{k}={v}' for k, v in sorted(diff.items()))})"  # noqa: E501


# Settings a stage may deploy while its rows still stand beside the paper's figures of the
# method (the label still names them): ζ, the diversity guidance scale of Algorithm 2, which
# the paper gives only as a schedule {ζ_i} without values (plan --zeta). Another decision rule
# (plan --option-select progress) is not Algorithm 1 (argmax Q1) and M is the paper's 4: rows
# with either are extra rows with their own label, never beside the paper's figures. The
# long-horizon baselines' execution for the env's episode limit, holding the last waypoint
# (plan --open-loop-steps limit), is the reference code's protocol behind their published
# figures, so those rows stand beside them too; so does their LTL guidance scale (plan
# --guide-scale: LTLDoG-S's `scale`, LTLDoG-R's `guide_scale`), which the reference set for its
# own score's units and which is re-derived for ours on validation episodes, as ζ is for
# DOPPLER.
# What the critic sees of an option, how its targets are bounded and whether its option reward
# is computed rather than learned (train-critic --option-labels, --clip-target,
# --known-reward: the function class of Q, the loss unchanged) are choices inside Algorithm 1,
# which the paper leaves open:
# such a row is still the paper's method, named by its label. So is what of the start state
# the option model is conditioned on (train-diffusion --inpaint: the full obs, or the position
# only as in the official code): the paper says "conditioned on s_0" and leaves it open. And
# what LTLDoG-R's regressor learns (train-regressor --target: our classifier of the verdict,
# or the continuous satisfaction value, as the LTLDoG reference trains it): either is LTLDoG-R.
DEPLOYABLE_SETTINGS = ("zeta", "open_loop_steps", "scale", "guide_scale", "critic_inputs",
                       "critic_target", "critic_reward", "inpaint", "regressor")


def paper_comparable(method: str, settings: Mapping[str, Any]) -> bool:
    """Whether results of ``method`` with ``settings`` get the paper's figures beside them: the
    method at its deployment settings, up to :data:`DEPLOYABLE_SETTINGS`."""
    kept = {k: v for k, v in settings.items() if k not in DEPLOYABLE_SETTINGS}
    return method_label(method, kept) == method


@dataclass
class ResultSet:
    """One rollout results artifact (a dataset, or a directory of shard parts)."""

    path: str
    parts: list[Path]
    attrs: dict[str, Any]
    meta: dict[str, np.ndarray]
    content_hashes: list[str]
    _arrays: dict[str, np.ndarray] | None = field(default=None, repr=False)
    _dtl: list[str] | None = field(default=None, repr=False)

    @property
    def env_id(self) -> str:
        return str(self.attrs.get("env_id"))

    @property
    def method(self) -> str:
        return str(self.attrs.get("method"))

    @property
    def condition(self) -> str:
        return condition_of(self.attrs.get("rollout"))

    @property
    def group_key(self) -> tuple[str, str, str, str]:
        settings = self.attrs.get("settings") or {}
        return (self.env_id, self.method, json.dumps(settings, sort_keys=True), self.condition)

    @property
    def models_key(self) -> str:
        """The content hashes of the models the episodes were planned with: part of the
        de-duplication key, so two model variants planned with the same seed are never
        merged (the same episode given twice has the same models)."""
        models = self.attrs.get("models") or {}
        return json.dumps({role: (m or {}).get("content_hash") for role, m in models.items()},
                          sort_keys=True)

    def arrays(self) -> dict[str, np.ndarray]:
        """The step arrays (obs, labels, perturbed, episode_ends), loaded once on demand."""
        if self._arrays is None:
            from doppler_cli.artifacts import concat_datasets, open_dataset

            if len(self.parts) == 1:
                with open_dataset(self.parts[0]) as ds:
                    names = ["data/obs", "data/labels", "data/perturbed", "meta/episode_ends"]
                    if "data/sim_state" in ds:  # figures draw moving parts from it
                        names.append("data/sim_state")
                    self._arrays = {n: np.array(ds[n]) for n in names}
            else:
                self._arrays = concat_datasets(self.parts)
        return self._arrays

    def episode(self, i: int) -> dict[str, np.ndarray]:
        a = self.arrays()
        ends = a["meta/episode_ends"]
        lo = int(ends[i - 1]) if i else 0
        hi = int(ends[i])
        ep = {"obs": a["data/obs"][lo:hi], "labels": a["data/labels"][lo:hi],
              "perturbed": a["data/perturbed"][lo:hi]}
        if "data/sim_state" in a:
            ep["sim_state"] = a["data/sim_state"][lo:hi]
        return ep

    def dtl_verdicts(self) -> list[str]:
        """Per episode, LTLDoG's anchored verdict (``satisfied`` / ``violated``) of its formula
        on the label trace it executed (rows s_0..s_n of ``data/labels``, the trace the exact
        verdict was judged on); ``""`` for every episode of results without proposition
        names. Computed once, reading only the labels."""
        if self._dtl is None:
            self._dtl = _dtl_verdicts(self)
        return self._dtl


def _dtl_verdicts(rs: ResultSet) -> list[str]:
    from doppler_cli.artifacts import open_dataset
    from doppler_cli.ltl import anchored_verdict, parse

    names = rs.attrs.get("propositions")
    formulas = [str(f) for f in rs.meta["formula"]]
    if not names:
        return [""] * len(formulas)
    traces: list[list[frozenset[str]]] = []
    for part in rs.parts:
        with open_dataset(part) as ds:
            labels = np.asarray(ds["data/labels"])
            ends = np.asarray(ds["meta/episode_ends"], np.int64)
        if labels.ndim != 2 or labels.shape[1] != len(names):
            raise InputError(f"data/labels has {labels.shape[-1]} columns for {len(names)} "
                             "propositions", path=str(part))
        # One set per distinct label row (regions are few; rows are many).
        rows, codes = np.unique(labels != 0, axis=0, return_inverse=True)
        sets = [frozenset(n for n, v in zip(names, row, strict=True) if v) for row in rows]
        codes = codes.reshape(-1)
        lo = 0
        for hi in ends.tolist():
            traces.append([sets[c] for c in codes[lo:hi].tolist()])
            lo = hi
    if len(traces) != len(formulas):
        raise InputError(f"{len(traces)} episodes of labels for {len(formulas)} episodes",
                         path=rs.path)
    parsed: dict[str, Any] = {}
    out = []
    for text, trace in zip(formulas, traces, strict=True):
        f = parsed.get(text)
        if f is None:
            f = parsed[text] = parse(text)
        out.append("satisfied" if anchored_verdict(f, trace) else "violated")
    return out


def load_results(paths: Iterable[str | os.PathLike[str]]) -> list[ResultSet]:
    """Open rollout results (datasets or part directories); InputError for anything else."""
    from doppler_cli.artifacts import open_dataset, validate
    from doppler_cli.envs.labeling import dataset_parts

    out = []
    for path in paths:
        parts = dataset_parts(path)
        metas: list[dict[str, np.ndarray]] = []
        attrs: dict[str, Any] | None = None
        hashes = []
        for part in parts:
            with open_dataset(part) as ds:
                validate(ds)
                missing = [f"meta/{n}" for n in _META if f"meta/{n}" not in ds]
                if missing or "method" not in ds.attrs:
                    raise InputError("not rollout results (no " + (", ".join(missing[:3])
                                     or "method attr") + "; make them with `doppler rollout`)",
                                     path=str(part))
                a = ds.attrs
                if attrs is None:
                    attrs = a
                elif (a.get("env_id"), a.get("method"), a.get("settings"), a.get("rollout",
                      {}).get("perturb")) != (attrs.get("env_id"), attrs.get("method"),
                                              attrs.get("settings"),
                                              attrs.get("rollout", {}).get("perturb")):
                    raise InputError("part holds another env, method or condition than "
                                     f"{parts[0].name}", path=str(part))
                m = {n: np.array(ds[f"meta/{n}"]) for n in _META}
                for n in _OPTIONAL_FLOATS:
                    m[n] = (np.array(ds[f"meta/{n}"], dtype=np.float64) if f"meta/{n}" in ds
                            else np.full(len(m["task"]), np.nan))
                metas.append(m)
                hashes.append(ds.stored_content_hash or "")
        assert attrs is not None
        meta = {n: np.concatenate([m[n] for m in metas]) for n in (*_META, *_OPTIONAL_FLOATS)}
        out.append(ResultSet(path=str(path), parts=parts, attrs=attrs, meta=meta,
                             content_hashes=hashes))
    return out


@dataclass
class Group:
    """The episodes of one (env, method, settings, condition), split by split and seed."""

    env_id: str
    method: str
    settings: dict[str, Any]
    condition: str
    # split -> seed -> metric -> value (None when undefined)
    per_seed: dict[str, dict[int, dict[str, float | None]]]
    episodes: dict[str, dict[int, int]]
    sources: list[tuple[ResultSet, int]]  # (results, episode index) of every counted episode
    # split -> seed -> DTL_METRICS -> value: the anchored DTL judge's rates (empty: not judged)
    dtl: dict[str, dict[int, dict[str, float | None]]] = field(default_factory=dict)

    @property
    def label(self) -> str:
        return method_label(self.method, self.settings)

    def summary(self, split: str) -> dict[str, dict[str, float | int | None]]:
        """metric -> {mean, std, seeds} over the seeds of ``split``."""
        return aggregate(self.per_seed.get(split, {}))

    def dtl_summary(self, split: str) -> dict[str, dict[str, float | int | None]]:
        """:data:`DTL_METRICS` -> {mean, std, seeds} over the seeds of ``split``."""
        return aggregate(self.dtl.get(split, {}), DTL_METRICS)


def _pct(mask: np.ndarray) -> float | None:
    return float(100.0 * mask.mean()) if mask.size else None


def _mean_defined(values: np.ndarray) -> float | None:
    """Mean of the finite values (the episodes that have a score), None when there are none."""
    v = np.asarray(values, dtype=np.float64)
    v = v[np.isfinite(v)]
    return float(v.mean()) if v.size else None


def seed_metrics(meta: Mapping[str, np.ndarray]) -> dict[str, float | None]:
    """The metrics of one (split, seed) pool of episodes (arrays of per-episode values)."""
    has_plan = meta["plan_verdict"] != ""
    pv, pe = meta["plan_verdict"][has_plan], meta["plan_end"][has_plan]
    ps = meta["plan_steps"][has_plan]
    rv, re_ = meta["verdict"], meta["end"]
    plan_ok = pv == "satisfied"
    roll_ok = rv == "satisfied"
    return {
        "plan_sat": _pct(plan_ok),
        "plan_fail": _pct(pe == "false"),
        "plan_steps": float(ps[plan_ok].mean()) if plan_ok.any() else None,
        "plan_sat_limit": _pct(meta["plan_verdict_limit"][has_plan] == "satisfied"),
        "roll_sat": _pct(roll_ok),
        "roll_fail": _pct(re_ == "false"),
        "roll_steps": float(meta["steps"][roll_ok].mean()) if roll_ok.any() else None,
        "roll_sat_limit": _pct(meta["verdict_limit"] == "satisfied"),
        "replans": float(meta["replans"].mean()) if len(rv) else None,
        "perturbations": float(meta["perturbations"].mean()) if len(rv) else None,
        "plan_score": _mean_defined(meta["plan_score"][has_plan]) if "plan_score" in meta
        else None,
        "roll_score": _mean_defined(meta["score"]) if "score" in meta else None,
    }


def aggregate(per_seed: Mapping[int, Mapping[str, float | None]],
              names: Sequence[str] = METRICS) -> dict[str, dict[str, float | int | None]]:
    """Mean and sample std (ddof = 1; None for one seed) over seeds of every metric of
    ``names`` (undefined values left out)."""
    out: dict[str, dict[str, float | int | None]] = {}
    for name in names:
        vals = [v[name] for v in per_seed.values() if v.get(name) is not None]
        if vals:
            arr = np.asarray(vals, dtype=np.float64)
            std = float(arr.std(ddof=1)) if arr.size >= 2 else None
            out[name] = {"mean": float(arr.mean()), "std": std, "seeds": len(vals)}
        else:
            out[name] = {"mean": None, "std": None, "seeds": 0}
    return out


def group_metrics(results: Sequence[ResultSet]) -> list[Group]:
    """Pool episodes by group, split and seed (deduplicated), and compute the metrics."""
    pools: dict[tuple[str, str, str, str], dict[tuple[str, int], list[tuple[ResultSet, int]]]] = {}
    seen: set[tuple[Any, ...]] = set()
    dupes = 0
    for rs in results:
        m = rs.meta
        for i in range(len(m["task"])):
            key = (*rs.group_key, rs.models_key, str(m["task"][i]), int(m["start_index"][i]),
                   int(m["seed"][i]))
            if key in seen:
                dupes += 1
                continue
            seen.add(key)
            pools.setdefault(rs.group_key, {}).setdefault(
                (str(m["split"][i]), int(m["seed"][i])), []).append((rs, i))
    if dupes:
        log(f"report: {dupes} episode(s) given more than once were counted once")
    groups = []
    for gkey in sorted(pools):
        env_id, method, settings, condition = gkey
        per_seed: dict[str, dict[int, dict[str, float | None]]] = {}
        episodes: dict[str, dict[int, int]] = {}
        sources: list[tuple[ResultSet, int]] = []
        for (split, seed), members in sorted(pools[gkey].items()):
            # A canonical order: shards and a merged file must give the same floating sums.
            members.sort(key=lambda x: (str(x[0].meta["task"][x[1]]),
                                        int(x[0].meta["start_index"][x[1]])))
            meta = {n: np.asarray([rs.meta[n][i] for rs, i in members])
                    for n in (*_META, *_OPTIONAL_FLOATS) if n in members[0][0].meta}
            per_seed.setdefault(split, {})[seed] = seed_metrics(meta)
            episodes.setdefault(split, {})[seed] = len(members)
            sources.extend(members)
        groups.append(Group(env_id=env_id, method=method, settings=json.loads(settings),
                            condition=condition, per_seed=per_seed, episodes=episodes,
                            sources=sources))
    return groups
