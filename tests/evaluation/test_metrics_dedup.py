"""The report's de-duplication key: the same episode given twice counts once; the same
(task, start, seed) planned with other models is another episode."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from doppler_cli.evaluation.metrics import ResultSet, group_metrics


def _results(critic_hash: str, satisfied: bool) -> ResultSet:
    v = "satisfied" if satisfied else "violated"
    meta = {"task": np.array(["t:1"]), "split": np.array(["test"]), "formula": np.array(["F p0"]),
            "seed": np.array([0]), "start_index": np.array([0]), "verdict": np.array([v]),
            "end": np.array(["true" if satisfied else "open"]), "steps": np.array([9]),
            "verdict_limit": np.array([v]), "plan_verdict": np.array([v]),
            "plan_end": np.array(["open"]), "plan_steps": np.array([9]),
            "plan_verdict_limit": np.array([v]), "replans": np.array([1]),
            "perturbations": np.array([0]), "score": np.array([np.nan]),
            "plan_score": np.array([np.nan])}
    attrs = {"env_id": "maze2d-medium", "method": "doppler", "settings": {"m": 4, "zeta": 1.0},
             "rollout": {}, "models": {"critic": {"content_hash": critic_hash}}}
    return ResultSet(path="x", parts=[Path("x")], attrs=attrs, meta=meta, content_hashes=[])


def test_the_same_episode_twice_counts_once() -> None:
    (g,) = group_metrics([_results("sha256:a", True), _results("sha256:a", True)])
    assert g.episodes["test"][0] == 1


def test_other_models_are_other_episodes() -> None:
    (g,) = group_metrics([_results("sha256:a", True), _results("sha256:b", False)])
    assert g.episodes["test"][0] == 2
    assert g.per_seed["test"][0]["roll_sat"] == 50.0
