"""``plan --precision``: the planner runs the method's sampler in the recorded precision, the
default (absent from the records) is float32, and a record of another is refused."""

from __future__ import annotations

import numpy as np
import pytest
from untrained_models import loaded_models, plan_episode
from untrained_models import trajectory_bytes as _bytes

from doppler_cli.errors import InputError
from doppler_cli.models import sampling
from doppler_cli.planning import plan_stage
from doppler_cli.planning.methods import Models, get_method
from doppler_cli.planning.records import parse_record


@pytest.fixture(scope="module")
def models() -> Models:
    return loaded_models()


def test_the_planner_runs_the_sampler_in_the_recorded_precision(models, monkeypatch):
    seen = []
    real = get_method("doppler").propose_fn

    def spy(*args):
        seen.append(sampling.current_precision())
        return real(*args)

    monkeypatch.setattr(get_method("doppler"), "propose_fn", spy)
    base = {"m": 2, "zeta": 1.0}
    plan_episode(models, base)
    plan_episode(models, {**base, "precision": "bfloat16"})
    n = len(seen) // 2
    assert seen == ["float32"] * n + ["bfloat16"] * n and n >= 1
    assert sampling.current_precision() == "float32"  # nothing leaks out of the planner


def test_bfloat16_episodes_are_recorded_deterministic_and_float32_is_the_default(models):
    base = {"m": 2, "zeta": 1.0}
    r32, rec32 = plan_episode(models, base)
    r32b, _ = plan_episode(models, {**base, "precision": "float32"})
    r16, rec16 = plan_episode(models, {**base, "precision": "bfloat16"})
    r16b, _ = plan_episode(models, {**base, "precision": "bfloat16"})
    assert "precision" not in rec32["settings"]
    assert rec16["settings"]["precision"] == "bfloat16"
    assert _bytes(r32) == _bytes(r32b)  # float32 spelled out is the default path
    assert _bytes(r16) == _bytes(r16b)  # same seed, same bytes
    assert _bytes(r16) != _bytes(r32)
    assert np.all(np.isfinite(r16.obs))


def test_plan_settings_default_to_float32_and_refuse_other_precisions():
    assert plan_stage.PlanSettings().precision == "float32" == plan_stage.DEFAULT_PRECISION
    assert plan_stage.PRECISIONS == sampling.PRECISIONS  # the CLI's choices are the sampler's
    plan_stage.PlanSettings(precision="bfloat16").check()
    with pytest.raises(InputError, match="--precision"):
        plan_stage.PlanSettings(precision="float16").check()


def test_a_plan_record_of_an_unknown_precision_is_refused_at_its_line(models):
    _, rec = plan_episode(models, {"m": 2, "zeta": 1.0, "precision": "bfloat16"})
    assert parse_record(rec, where="p.jsonl", line=3).settings["precision"] == "bfloat16"
    rec["settings"]["precision"] = "float16"
    with pytest.raises(InputError, match="settings.precision") as err:
        parse_record(rec, where="p.jsonl", line=3)
    assert "p.jsonl" in str(err.value) and "3" in str(err.value)
