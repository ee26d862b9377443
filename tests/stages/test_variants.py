"""Plan variants of the stage scripts: a method spec M+V (``doppler+progress``) plans
``--method M`` with M's plan flags and then the domain's VARIANT_PLAN_FLAGS[V], on M's models
(nothing is trained for it), into streams of its own (plans-M+V.jsonl, rollout-M+V*.zarr), so
the row named ``doppler`` stays Algorithm 1 + 2 as published (argmax Q1, no ``--option-select``)
and the ``--option-select progress`` rule is a labelled extra row. A fake ``doppler`` records
each command and makes its output (the registry's listing is the installed doppler's), so the
real scripts run in seconds without training anything."""

from __future__ import annotations

import os
import shlex
import stat
from pathlib import Path

import pytest
from conftest import DOPPLER, ROOT, run

FAKE = """#!/usr/bin/env bash
printf '%s\\n' "$*" >> "$FAKE_LOG"
[[ $1 == methods ]] && exec {doppler} "$@"  # the registry's answers are the installed doppler's
out="" prev=""
for a in "$@"; do [[ $prev == -o ]] && out=$a; prev=$a; done
if [[ -n $out ]]; then mkdir -p "$(dirname "$out")"; touch "$out"; fi
[[ $1 == label ]] && mkdir -p "$2/data/labels"
exit 0
"""

STAGES = ROOT / "stages"


def fake_env(tmp_path: Path) -> tuple[dict[str, str], Path]:
    tmp_path.mkdir(parents=True, exist_ok=True)
    exe = tmp_path / "doppler"
    exe.write_text(FAKE.replace("{doppler}", shlex.quote(str(DOPPLER))))
    exe.chmod(exe.stat().st_mode | stat.S_IXUSR)
    log = tmp_path / "commands.log"
    return {**os.environ, "DOPPLER": str(exe), "FAKE_LOG": str(log)}, log


def commands(log: Path) -> list[list[str]]:
    return [shlex.split(line) for line in log.read_text().splitlines()] if log.exists() else []


def value(args: list[str], flag: str) -> str | None:
    values = [args[i + 1] for i, a in enumerate(args[:-1]) if a == flag]
    return values[-1] if values else None


def pipeline(tmp_path: Path, script: str, *args: object) -> tuple[Path, list[list[str]]]:
    """A stage script at the tiny preset, seed 0, run with the fake doppler: (its --out, the
    commands it ran)."""
    env, log = fake_env(tmp_path)
    out = tmp_path / "out"
    r = run(["bash", STAGES / script, "--preset", "tiny", "--seeds", "0", "--video", "0",
             "--no-perturb", "--jobs", "1", "--no-report", "--out", out, *args], env=env)
    assert r.code == 0, r.err
    return out, commands(log)


def plans_by_output(cmds: list[list[str]]) -> dict[str, list[str]]:
    return {Path(value(c, "-o")).name: c for c in cmds if c[0] == "plan"}


def dry_run(tmp_path: Path, script: str, *args: object) -> list[list[str]]:
    """The commands a stage script prints with --dry-run (the doppler command's words, as
    :func:`commands` gives them), run with the fake doppler."""
    env, _ = fake_env(tmp_path)
    r = run(["bash", STAGES / script, *args, "--out", tmp_path / "out", "--dry-run"], env=env)
    assert r.code == 0, r.err
    return [c[1:] for c in map(shlex.split, r.out.splitlines()) if c and c[0] == env["DOPPLER"]]


def trainings(cmds: list[list[str]]) -> list[list[str]]:
    return [c for c in cmds if c[0].startswith("train-")]


def test_a_variant_plans_its_method_with_its_flags_on_the_methods_models(tmp_path):
    out, cmds = pipeline(tmp_path, "pusht.sh", "--methods", "doppler doppler+progress")
    run_dir = out / "seed-0"
    plans = plans_by_output(cmds)
    assert sorted(plans) == ["plans-doppler+progress.jsonl", "plans-doppler.jsonl"]
    base, variant = plans["plans-doppler.jsonl"], plans["plans-doppler+progress.jsonl"]
    assert value(variant, "--method") == "doppler"
    assert value(variant, "--models") == value(base, "--models") == str(run_dir)
    # the variant's command is its method's, then the variant's flags
    assert variant[variant.index("-o") - 2:variant.index("-o")] == ["--option-select",
                                                                   "progress"]
    strip = [a for a in variant if a not in ("--option-select", "progress")]
    assert [a.replace("doppler+progress", "doppler") for a in strip] == base
    # the row named doppler is Algorithm 1: argmax Q1, the plan default
    assert "--option-select" not in base
    # one training of each model doppler needs, shared by the variant
    assert [c[0] for c in trainings(cmds)] == ["train-diffusion", "train-critic"]
    rollouts = {Path(value(c, "-o")).name: c[1] for c in cmds if c[0] == "rollout"}
    assert rollouts == {"rollout-doppler.zarr": str(run_dir / "plans-doppler.jsonl"),
                        "rollout-doppler+progress.zarr":
                            str(run_dir / "plans-doppler+progress.jsonl")}


def test_a_variant_alone_trains_what_its_method_needs(tmp_path):
    _, alone = pipeline(tmp_path / "a", "pusht.sh", "--methods", "doppler+progress")
    _, base = pipeline(tmp_path / "b", "pusht.sh", "--methods", "doppler")
    strip = [[a.replace(str(tmp_path / "a"), "") for a in c] for c in trainings(alone)]
    assert strip == [[a.replace(str(tmp_path / "b"), "") for a in c] for c in trainings(base)]
    assert [c[0] for c in strip] == ["train-diffusion", "train-critic"]


def test_the_quadruped_rooms_doppler_is_argmax_q_and_the_variant_adds_the_rule(tmp_path):
    """Both rooms: doppler keeps the room's ζ (a value the paper leaves open) and no
    --option-select; doppler+progress has the same ζ and the rule; doppler-iid chooses by
    argmax Q too."""
    out, cmds = pipeline(tmp_path, "quadruped.sh", "--methods",
                         "doppler doppler-iid doppler+progress")
    plans = [c for c in cmds if c[0] == "plan"]
    assert len(plans) == 2 * 3
    for room in ("quadruped-lab", "quadruped-office"):
        mine = {Path(value(c, "-o")).name: c for c in plans if value(c, "--env") == room}
        doppler, iid = mine["plans-doppler.jsonl"], mine["plans-doppler-iid.jsonl"]
        variant = mine["plans-doppler+progress.jsonl"]
        assert "--option-select" not in doppler and "--option-select" not in iid
        assert value(doppler, "--zeta") == value(variant, "--zeta") == "0.5"
        assert value(variant, "--option-select") == "progress"
        assert value(variant, "--method") == "doppler"
        assert value(variant, "--models") == str(out / room / "seed-0")
    assert sum(c[0] == "train-critic" for c in cmds) == 2  # one per room


def test_maze2d_hold_variant_executes_the_baselines_plan_for_the_episode_limit(tmp_path):
    """Maze2d's +hold: the open-loop baselines planned with --open-loop-steps limit (the
    LTLDoG / Diffuser reference's execution) on their own models, into their own streams; the
    base rows keep plan's default; doppler has no such variant."""
    out, cmds = pipeline(tmp_path, "maze2d.sh", "--methods",
                         "ltldog-s ltldog-r ltldog-s+hold ltldog-r+hold diffuser+hold")
    plans = plans_by_output(cmds)
    for m in ("ltldog-s", "ltldog-r"):
        base, hold = plans[f"plans-{m}.jsonl"], plans[f"plans-{m}+hold.jsonl"]
        assert "--open-loop-steps" not in base
        assert value(hold, "--open-loop-steps") == "limit"
        assert value(hold, "--method") == m
        assert value(hold, "--models") == value(base, "--models") == str(out / "seed-0")
    assert value(plans["plans-diffuser+hold.jsonl"], "--method") == "diffuser"
    # one plan model and one regressor, shared by the base rows and the variants
    assert [c[0] for c in trainings(cmds)] == ["train-diffusion", "train-regressor"]
    env, _ = fake_env(tmp_path / "refused")
    r = run(["bash", STAGES / "maze2d.sh", "--preset", "tiny", "--methods", "doppler+hold",
             "--out", tmp_path / "o", "--dry-run"], env=env)
    assert r.code == 2 and "applies to diffuser ltldog-s ltldog-r only" in r.err, r.err


def test_maze2d_medium_small_plans_ltldog_s_at_its_validation_chosen_scale(tmp_path):
    """The small preset's Maze2d-medium ltldog-s (and its +hold variant) plans with the scale
    chosen on validation; Maze2d-large, where no scale was measured, keeps the reference's."""
    for maze, want in (("maze2d-medium", "1"), ("maze2d-large", None)):
        plans = plans_by_output(dry_run(
            tmp_path / maze, "maze2d.sh", "--preset", "small", "--env", maze, "--methods",
            "ltldog-s ltldog-s+hold diffuser", "--splits", "test"))
        assert value(plans["plans-ltldog-s-test.jsonl"], "--guide-scale") == want
        assert value(plans["plans-ltldog-s+hold-test.jsonl"], "--guide-scale") == want
        assert "--guide-scale" not in plans["plans-diffuser-test.jsonl"]


def test_maze2d_medium_small_trains_ltldog_r_on_the_value_target_chosen_on_validation(tmp_path):
    """The small preset's Maze2d-medium LTLDoG-R regressor regresses the satisfaction value
    (the choice made on validation); Maze2d-large, not measured, keeps the classifier."""
    for maze, want in (("maze2d-medium", "value"), ("maze2d-large", None)):
        [reg] = [c for c in dry_run(tmp_path / maze, "maze2d.sh", "--preset", "small", "--env",
                                    maze, "--methods", "ltldog-r", "--splits", "test")
                 if c[0] == "train-regressor"]
        assert value(reg, "--target") == want


def test_pusht_small_plans_ltldog_s_at_its_validation_chosen_scale(tmp_path):
    """PushT's small-preset ltldog-s plans with the scale chosen on validation; ltldog-r and
    the tiny preset keep plan's default."""
    for preset, want in (("small", "0.3"), ("tiny", None)):
        plans = plans_by_output(dry_run(tmp_path / preset, "pusht.sh", "--preset", preset,
                                        "--methods", "ltldog-s ltldog-r", "--splits", "test"))
        assert value(plans["plans-ltldog-s-test.jsonl"], "--guide-scale") == want
        assert "--guide-scale" not in plans["plans-ltldog-r-test.jsonl"]


def test_methods_all_includes_the_domains_variants(tmp_path):
    env, _ = fake_env(tmp_path)
    for script, want in (("pusht.sh", True), ("quadruped.sh", True), ("maze2d.sh", False)):
        r = run(["bash", STAGES / script, "--preset", "tiny", "--methods", "all", "--out",
                 tmp_path / "o", "--dry-run"], env=env)
        assert r.code == 0, r.err
        outputs = {Path(value(shlex.split(x), "-o")).name for x in r.out.splitlines()
                   if shlex.split(x)[1] == "plan"}
        assert ("plans-doppler+progress.jsonl" in outputs) == want, (script, outputs)


def test_help_documents_the_method_spec(tmp_path):
    env, _ = fake_env(tmp_path)
    r = run(["bash", STAGES / "pusht.sh", "--help"], env=env)
    assert r.code == 0
    assert "M+V" in r.out and "plans-M+V.jsonl" in r.out
    assert "M+progress: M with --option-select progress" in r.out


@pytest.mark.parametrize(("script", "spec", "want"), [
    ("pusht.sh", "doppler+bogus", "'bogus' is not a plan variant of pusht.sh"),
    ("pusht.sh", "doppler+", "'' is not a plan variant of pusht.sh"),
    ("pusht.sh", "doppler+progress+progress", "is not a plan variant of pusht.sh"),
    ("pusht.sh", "ltldog-s+progress", "variant 'progress' applies to doppler doppler-iid only"),
    ("pusht.sh", "bogus+progress", "'bogus' is not a method of this domain"),
    ("maze2d.sh", "doppler+progress", "'progress' is not a plan variant of maze2d.sh"),
])
def test_an_unknown_variant_is_one_line_and_exit_2_before_anything_is_written(tmp_path, script,
                                                                              spec, want):
    env, log = fake_env(tmp_path)
    for extra in ([], ["--dry-run"]):
        r = run(["bash", STAGES / script, "--preset", "tiny", "--methods", f"doppler {spec}",
                 "--out", tmp_path / "o", *extra], env=env)
        assert r.code == 2, r.err
        assert len(r.err.strip().splitlines()) == 1 and want in r.err, r.err
        assert r.out == ""
        assert not (tmp_path / "o").exists()
    assert {c[0] for c in commands(log)} == {"methods"}


def test_a_variant_without_flags_in_an_env_is_refused(tmp_path):
    """A variant whose flags are the office's only: --env both would plan the lab's doppler
    stream again under another name."""
    wrapper = tmp_path / "wrapper.sh"
    wrapper.write_text(f"source {ROOT}/stages/quadruped.sh\n"
                       "declare -gA VARIANT_PLAN_FLAGS=([progress/quadruped-office]="
                       "'--option-select progress')\n"
                       'pipeline_main "$@"\n')
    env, _ = fake_env(tmp_path)
    r = run(["bash", wrapper, "--preset", "tiny", "--methods", "doppler+progress", "--out",
             tmp_path / "o", "--dry-run"], env=env)
    assert r.code == 2, r.err
    assert "variant 'progress' has no plan flags for quadruped-lab" in r.err
    r = run(["bash", wrapper, "--preset", "tiny", "--methods", "doppler+progress", "--env",
             "quadruped-office", "--out", tmp_path / "o", "--dry-run"], env=env)
    assert r.code == 0, r.err


def test_cluster_plan_job_plans_a_variant_on_its_methods_models(tmp_path):
    """plan.sbatch's array task of a method spec M+V (no SLURM: the index by hand) plans
    --method M with the variant's flags, on M's models, into plans-M+V.jsonl."""
    env, log = fake_env(tmp_path)
    out = tmp_path / "out"
    out.mkdir()
    cfg = out / "cluster.env"
    settings = {"DOPPLER_ROOT": ROOT, "DOPPLER": env["DOPPLER"], "DOMAIN": "pusht",
                "ENV": "pusht", "PRESET": "tiny", "OUT": out, "SEEDS": "0",
                "RUN_METHODS": "doppler doppler+progress", "TASKS": "1", "RUN_STARTS": "1",
                "DEVICE": "cpu"}
    cfg.write_text("".join(f"{k}={shlex.quote(str(v))}\n" for k, v in settings.items()))
    for i in ("0", "1"):
        r = run(["bash", STAGES / "cluster" / "plan.sbatch"],
                env={**env, "CLUSTER_CONFIG": str(cfg), "DOPPLER_ROOT": str(ROOT),
                     "SLURM_ARRAY_TASK_ID": i})
        assert r.code == 0, r.err
    base, variant = [c for c in commands(log) if c[0] == "plan"]
    assert value(base, "-o") == str(out / "seed-0" / "plans-doppler.jsonl")
    assert value(variant, "-o") == str(out / "seed-0" / "plans-doppler+progress.jsonl")
    assert value(variant, "--method") == value(base, "--method") == "doppler"
    assert value(variant, "--models") == value(base, "--models") == str(out / "seed-0")
    assert "--option-select" not in base and value(variant, "--option-select") == "progress"


def test_cluster_dry_run_gives_a_variant_its_own_rollout_arrays(tmp_path):
    env, _ = fake_env(tmp_path)
    r = run(["bash", STAGES / "cluster" / "submit.sh", "--dry-run", "--domain", "pusht",
             "--preset", "tiny", "--out", tmp_path / "c", "--methods", "doppler doppler+progress",
             "--no-perturb"], env=env)
    assert r.code == 0, r.err
    lines = [x for x in r.out.splitlines() if x.startswith("sbatch ")]
    assert "--array=0-1" in lines[2] and lines[2].endswith("plan.sbatch")
    assert [tuple(x.split()[-3:]) for x in lines[3:-1]] == [("0", "doppler", "nominal"),
                                                            ("0", "doppler+progress", "nominal")]
    assert "models: diffusion critic;" in r.err
