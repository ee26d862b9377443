"""The report's groups from an ``episodes.csv`` alone (``doppler report --episodes``).

Each row of the file is one episode in one mode (``evaluation.episodes``); the plan and
rollout rows of an episode are paired by ``(seed, split, task, start)`` into the per-episode
arrays :func:`.metrics.seed_metrics` reads, so a report made from the file gives the metrics a
report over the rollout results gives (the trajectories are not in the file: groups made here
have no ``sources``, and figures that draw trajectories are skipped).
"""

from __future__ import annotations

import json
from collections.abc import Iterable, Mapping
from typing import Any

import numpy as np

from .metrics import Group, seed_metrics

__all__ = ["groups_from_rows"]


def _float(text: str) -> float:
    return float(text) if text != "" else float("nan")


def _episode_meta(eps: list[dict[str, Mapping[str, Any]]]) -> dict[str, np.ndarray]:
    """The arrays of one (split, seed) pool: ``eps`` holds per episode {mode: row}."""
    def col(mode: str, f: Any, default: Any) -> list[Any]:
        return [f(e[mode]) if mode in e else default for e in eps]

    def end(r: Mapping[str, Any]) -> str:
        return {"satisfied": "true", "violated": "false"}.get(r["verdict"], "open")

    def verdict(r: Mapping[str, Any]) -> str:
        return "satisfied" if r["verdict"] == "satisfied" else "violated"

    def limit(r: Mapping[str, Any]) -> str:
        return r["limit_verdict"] or verdict(r)

    return {
        "verdict": np.array(col("rollout", verdict, "")), "end": np.array(col("rollout", end, "")),
        "steps": np.array(col("rollout", lambda r: r["steps"], 0)),
        "verdict_limit": np.array(col("rollout", limit, "")),
        "plan_verdict": np.array(col("plan", verdict, "")),
        "plan_end": np.array(col("plan", end, "")),
        "plan_steps": np.array(col("plan", lambda r: r["steps"], 0)),
        "plan_verdict_limit": np.array(col("plan", limit, "")),
        "replans": np.array(col("rollout", lambda r: _float(r["replans"]), np.nan)),
        "perturbations": np.array(col("rollout", lambda r: _float(r["perturbations"]),
                                      np.nan)),
        "score": np.array(col("rollout", lambda r: _float(r["score"]), np.nan)),
        "plan_score": np.array(col("plan", lambda r: _float(r["score"]), np.nan)),
    }


def groups_from_rows(rows: Iterable[Mapping[str, Any]]) -> list[Group]:
    """Groups (env, method, settings, condition) with their per-seed metrics, in the order
    :func:`.metrics.group_metrics` gives them."""
    pools: dict[tuple[str, str, str, str], dict[tuple[str, int],
                                                 dict[tuple[str, int], dict[str, Any]]]] = {}
    for r in rows:
        settings = json.dumps(json.loads(r.get("settings") or "{}"), sort_keys=True)
        key = (r["env"], r["method"], settings, r["condition"])
        ep = pools.setdefault(key, {}).setdefault((r["split"], int(r["seed"])), {})
        ep.setdefault((r["task"], int(r["start"])), {})[r["mode"]] = r
    groups = []
    for gkey in sorted(pools):
        env_id, method, settings, condition = gkey
        per_seed: dict[str, dict[int, dict[str, float | None]]] = {}
        episodes: dict[str, dict[int, int]] = {}
        for (split, seed), eps in sorted(pools[gkey].items()):
            ordered = [eps[k] for k in sorted(eps)]
            meta = _episode_meta(ordered)
            stats = seed_metrics(meta)
            # Means of replans / perturbations over the episodes that record them.
            for name in ("replans", "perturbations"):
                v = meta[name][np.isfinite(meta[name])]
                stats[name] = float(v.mean()) if v.size else None
            per_seed.setdefault(split, {})[seed] = stats
            episodes.setdefault(split, {})[seed] = len(ordered)
        groups.append(Group(env_id=env_id, method=method, settings=json.loads(settings),
                            condition=condition, per_seed=per_seed, episodes=episodes,
                            sources=[]))
    return groups
