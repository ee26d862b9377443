"""``plan --sampling-steps K``: the planner runs the method's sampler with the recorded K, a
record carries it only when K < T (absent = all T, the default path), K outside 1..T is refused
before anything is written, and the report names the row."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from untrained_models import ENV, T, loaded_models, nets, plan_episode
from untrained_models import trajectory_bytes as _bytes

from doppler_cli.errors import InputError
from doppler_cli.evaluation.metrics import method_label, paper_comparable
from doppler_cli.models import sampling
from doppler_cli.planning import plan_stage
from doppler_cli.planning.methods import Models, get_method
from doppler_cli.planning.records import parse_record


@pytest.fixture(scope="module")
def models() -> Models:
    return loaded_models()


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory) -> Path:
    """A run folder of the untrained nets (diffusion.pt, critic.pt) and a one-task file."""
    from doppler_cli.models.checkpoint import diffusion_payload, save_diffusion
    from doppler_cli.models.critic import critic_payload, save_critic

    d = tmp_path_factory.mktemp("ss")
    diffusion, critic = nets()
    save_diffusion(d / "diffusion.pt", diffusion_payload(
        diffusion, env_id=ENV, env_spec={}, training={}, provenance=None))
    save_critic(d / "critic.pt", critic_payload(
        critic, env_id=ENV, env_spec={}, training={}, provenance=None))
    (d / "tasks-train.txt").write_text("F p0\n", encoding="utf-8")
    return d


@pytest.fixture
def steps_seen(monkeypatch) -> list[int | None]:
    """The sampling steps in force at each of doppler's proposals (the planner's block)."""
    seen: list[int | None] = []
    real = get_method("doppler").propose_fn

    def spy(*args):
        seen.append(sampling.current_sampling_steps())
        return real(*args)

    monkeypatch.setattr(get_method("doppler"), "propose_fn", spy)
    return seen


def test_the_planner_samples_with_the_recorded_steps(models, steps_seen):
    base = {"m": 2, "zeta": 1.0}
    plan_episode(models, base)
    plan_episode(models, {**base, "sampling_steps": 2})
    n = len(steps_seen) // 2
    assert steps_seen == [None] * n + [2] * n and n >= 1
    assert sampling.current_sampling_steps() is None  # nothing leaks out of the planner


def test_fewer_steps_are_deterministic_and_all_steps_are_the_default(models):
    base = {"m": 2, "zeta": 1.0}
    full, _ = plan_episode(models, base)
    all_t, _ = plan_episode(models, {**base, "sampling_steps": T})
    two, rec = plan_episode(models, {**base, "sampling_steps": 2})
    two_b, _ = plan_episode(models, {**base, "sampling_steps": 2})
    assert _bytes(full) == _bytes(all_t)
    assert _bytes(two) == _bytes(two_b) and _bytes(two) != _bytes(full)
    assert parse_record(rec, where="p.jsonl", line=1).settings["sampling_steps"] == 2


@pytest.mark.parametrize("bad", [0, -1, 2.5, "8", True])
def test_a_plan_record_of_bad_sampling_steps_is_refused_at_its_line(models, bad):
    _, rec = plan_episode(models, {"m": 2, "zeta": 1.0})
    rec["settings"]["sampling_steps"] = bad
    with pytest.raises(InputError, match="settings.sampling_steps") as err:
        parse_record(rec, where="p.jsonl", line=3)
    assert "p.jsonl" in str(err.value) and "3" in str(err.value)


def test_plan_settings_default_to_all_steps_and_check_the_flag(models):
    assert plan_stage.PlanSettings().sampling_steps is None
    plan_stage.PlanSettings(sampling_steps=3).check()
    with pytest.raises(InputError, match="--sampling-steps"):
        plan_stage.PlanSettings(sampling_steps=0).check()
    assert plan_stage.sampling_steps_setting(None, models) is None
    assert plan_stage.sampling_steps_setting(T, models) is None  # all T: recorded as absent
    assert plan_stage.sampling_steps_setting(2, models) == 2
    with pytest.raises(InputError, match=f"--sampling-steps {T + 1}: the diffusion model has "
                                         f"{T} diffusion steps"):
        plan_stage.sampling_steps_setting(T + 1, models)


def _plan(run_cli, run_dir: Path, out: Path, *flags):
    return run_cli("plan", "--ltl-file", run_dir / "tasks-train.txt", "--env", ENV,
                   "--models", run_dir, "--starts", 1, "--max-options", 1, "--seed", 0,
                   "--threads", 1, "-o", out, *flags)


def _settings(path: Path) -> dict:
    lines = path.read_text(encoding="utf-8").splitlines()
    (rec,) = [json.loads(x) for x in lines if json.loads(x).get("schema") == "doppler.plan/1"]
    return rec["settings"]


def test_plan_records_sampling_steps_only_when_fewer_than_t(run_cli, run_dir, tmp_path):
    for flags, want in (((), None), (("--sampling-steps", T), None),
                        (("--sampling-steps", 2), 2)):
        out = tmp_path / f"p{len(flags)}{want}.jsonl"
        r = _plan(run_cli, run_dir, out, *flags)
        assert r.code == 0, r.err
        settings = _settings(out)
        assert settings.get("sampling_steps") == want
        if want is None:
            assert "sampling_steps" not in settings
            assert method_label("doppler", settings) == "doppler"
        else:
            assert method_label("doppler", settings) == "doppler (sampling_steps=2)"
            assert not paper_comparable("doppler", settings)


@pytest.mark.parametrize("k", [0, T + 1])
def test_plan_refuses_sampling_steps_outside_1_to_t(run_cli, run_dir, tmp_path, k):
    out = tmp_path / "p.jsonl"
    r = _plan(run_cli, run_dir, out, "--sampling-steps", k)
    assert r.code == 2 and "--sampling-steps" in r.err, r.err
    assert r.err.strip().count("\n") == 0 and "Traceback" not in r.err
    assert not out.exists() and r.out == ""


def test_the_report_names_a_fewer_steps_row_apart_from_the_paper():
    settings = {"m": 4, "zeta": 1.0, "sampling_steps": 8}
    assert method_label("doppler", settings) == "doppler (sampling_steps=8)"
    assert not paper_comparable("doppler", settings)
    assert method_label("doppler", {"m": 4, "zeta": 1.0}) == "doppler"


def test_rollout_replans_with_the_records_steps_and_refuses_too_many(run_cli, run_dir,
                                                                     tmp_path, steps_seen):
    plans = tmp_path / "p.jsonl"
    assert _plan(run_cli, run_dir, plans, "--sampling-steps", 2).code == 0
    steps_seen.clear()  # plan's own proposals
    r = run_cli("rollout", plans, "-o", tmp_path / "r.zarr", "--threads", 1)
    assert r.code == 0, r.err
    assert steps_seen and set(steps_seen) == {2}
    # a record asking for more steps than its model has: refused, nothing written
    lines = plans.read_text(encoding="utf-8").splitlines()
    recs = [json.loads(x) for x in lines]
    for rec in recs:
        if rec.get("schema") == "doppler.plan/1":
            rec["settings"]["sampling_steps"] = T + 1
    bad = tmp_path / "bad.jsonl"
    bad.write_text("".join(json.dumps(x) + "\n" for x in recs), encoding="utf-8")
    r = run_cli("rollout", bad, "-o", tmp_path / "bad.zarr", "--threads", 1)
    assert r.code == 2 and "sampling_steps" in r.err, r.err
    assert r.err.strip().count("\n") == 0 and "Traceback" not in r.err
    assert not (tmp_path / "bad.zarr").exists()
