"""stages/tables.sh runs a table's pipeline under the paper's protocol (every task of the split
x 10 seeded starts x model seeds 0 1 2, nominal and --perturb rollouts, the table's methods)
and reports every seed's rollouts into the results folder; the stage scripts' --splits plan the
validation task files from other starts than the test ones. A fake ``doppler`` records each
command and makes its output (the registry's listing is the installed doppler's), so the real
scripts run in seconds without training anything."""

from __future__ import annotations

import gzip
import os
import shlex
import stat
from pathlib import Path

from conftest import DOPPLER, ROOT, run

TASKS = ROOT / "data" / "tasks"

FAKE = """#!/usr/bin/env bash
printf '%s\\n' "$*" >> "$FAKE_LOG"
[[ $1 == methods ]] && exec {doppler} "$@"
out="" prev=""
for a in "$@"; do [[ $prev == -o ]] && out=$a; prev=$a; done
case $1 in
  collect) mkdir -p "$out" ;;
  label) mkdir -p "$2/data/labels" ;;
  report) mkdir -p "$out"; echo '{{}}' > "$out/summary.json"; echo '# report' > "$out/report.md"
    printf 'env,method\\nmaze2d-large,doppler\\n' > "$out/episodes.csv"
    echo png > "$out/bars.png"; echo html > "$out/report.html" ;;
  *) if [[ -n $out ]]; then mkdir -p "$(dirname "$out")"; touch "$out"; fi ;;
esac
exit 0
"""


def fake_env(tmp_path: Path) -> tuple[dict[str, str], Path]:
    exe = tmp_path / "doppler"
    exe.write_text(FAKE.format(doppler=shlex.quote(str(DOPPLER))))
    exe.chmod(exe.stat().st_mode | stat.S_IXUSR)
    log = tmp_path / "commands.log"
    return {**os.environ, "DOPPLER": str(exe), "FAKE_LOG": str(log)}, log


def tables(tmp_path: Path, *args: object, script: Path = ROOT / "stages" / "tables.sh"):
    env, log = fake_env(tmp_path)
    r = run(["bash", script, "--out", tmp_path / "runs", *args], env=env)
    return r, log


def dry_commands(out: str, name: str) -> list[list[str]]:
    return [c for c in (shlex.split(line) for line in out.splitlines()) if c[1] == name]


def value(args: list[str], flag: str) -> str | None:
    values = [args[i + 1] for i, a in enumerate(args[:-1]) if a == flag]
    return values[-1] if values else None


def values(args: list[str], flag: str) -> list[str]:
    return [args[i + 1] for i, a in enumerate(args[:-1]) if a == flag]


def test_table4_dry_run_issues_the_protocol(tmp_path):
    """Table IV (the Maze2d-Large ablation): its three methods x seeds 0 1 2, each planning the
    train and test tasks from 10 test starts, rolled out nominal and perturbed, and one report
    over all 18 rollouts; nothing is run or written."""
    r, log = tables(tmp_path, "--table", "4", "--dry-run")
    assert r.code == 0, r.err
    plans = dry_commands(r.out, "plan")
    assert sorted((value(p, "--method"), value(p, "--seed")) for p in plans) == sorted(
        (m, s) for m in ("q-guidance", "doppler-iid", "doppler") for s in "012")
    for p in plans:
        assert value(p, "--env") == "maze2d-large"
        assert values(p, "--ltl-file") == [str(TASKS / "maze2d-until-train.txt"),
                                           str(TASKS / "maze2d-until-test.txt")]
        assert value(p, "--starts") == "10"
        assert value(p, "--starts-seed") in (None, "0")  # plan's default: the test starts
        assert "--tasks" not in p
    rollouts = dry_commands(r.out, "rollout")
    assert len(rollouts) == 18
    assert sum("--perturb" in c for c in rollouts) == 9
    (report,) = dry_commands(r.out, "report")
    outputs = {value(c, "-o") for c in rollouts}
    assert set(report[2:2 + 18]) == outputs and len(outputs) == 18
    assert value(report, "-o") == str(tmp_path / "runs" / "reports" / "table4-small")
    assert "--paper" in report
    assert "docs/results/table4/" in r.err
    assert not (tmp_path / "runs").exists()
    assert [line.split()[0] for line in log.read_text().splitlines()] == ["methods"]


def test_val_split_plans_the_validation_files_from_other_starts(tmp_path):
    test, _ = tables(tmp_path, "--table", "2", "--dry-run")
    val, _ = tables(tmp_path, "--table", "2", "--split", "val", "--dry-run")
    assert test.code == 0 and val.code == 0, test.err + val.err
    test_plans, val_plans = dry_commands(test.out, "plan"), dry_commands(val.out, "plan")
    assert {value(p, "--method") for p in val_plans} == {"diffusion-policy", "ltldog-s",
                                                         "ltldog-r", "doppler"}
    assert len(val_plans) == 15 and len(test_plans) == 15  # 5 rows (doppler+progress) x 3 seeds
    for p in val_plans:
        assert values(p, "--ltl-file") == [str(TASKS / "pusht-until-val.txt")]
        assert value(p, "--starts") == "10"
        spec = value(p, "--method") + ("+progress" if "--option-select" in p else "")
        assert value(p, "-o").endswith(f"plans-{spec}-val.jsonl")
    test_seeds = {value(p, "--starts-seed") or "0" for p in test_plans}
    val_seeds = {value(p, "--starts-seed") for p in val_plans}
    assert len(test_seeds) == 1 and len(val_seeds) == 1 and not test_seeds & val_seeds
    for p in test_plans:
        assert values(p, "--ltl-file") == [str(TASKS / "pusht-until-train.txt"),
                                           str(TASKS / "pusht-until-test.txt")]
    (report,) = dry_commands(val.out, "report")
    assert all(a.endswith(("-val.zarr", "-val-perturb.zarr")) for a in report[2:32])
    assert report[32] == "-o"
    assert value(report, "-o").endswith("reports/val-table2-small")
    assert "docs/results/val/table2/" in val.err


def test_table3_plans_each_rooms_paper_formula_and_held_out_formulas_with_noise(tmp_path):
    r, _ = tables(tmp_path, "--table", "3", "--dry-run")
    assert r.code == 0, r.err
    plans = dry_commands(r.out, "plan")
    assert len(plans) == 2 * 2 * 2 * 3  # rooms x rows (ltldog-s, doppler) x (paper, test) x seeds
    for room in ("quadruped-lab", "quadruped-office"):
        files = {tuple(values(p, "--ltl-file")) for p in plans if value(p, "--env") == room}
        assert files == {(str(tmp_path / "runs" / "quadruped-small" / room / "tasks"
                              / f"{room}-paper.txt"),),
                         (str(TASKS / f"{room}-test.txt"),)}
    assert {value(p, "--method") for p in plans} == {"ltldog-s", "doppler"}
    assert all(value(p, "--starts") == "10" for p in plans)
    rollouts = dry_commands(r.out, "rollout")
    assert len(rollouts) == 3 * len(plans)
    assert sum(value(c, "--control-noise") == "0.1" for c in rollouts) == len(plans)
    assert sum("--perturb" in c for c in rollouts) == len(plans)


def method_specs(out: str) -> set[str]:
    """The method specs a dry run plans: plans-SPEC[-SPLIT].jsonl of each plan command."""
    names = {Path(value(p, "-o")).name for p in dry_commands(out, "plan")}
    return {n.removeprefix("plans-").removesuffix(".jsonl").removesuffix("-test")
            .removesuffix("-val") for n in names}


def test_table2_plans_the_paper_method_and_the_progress_rule_beside_it(tmp_path):
    """Table II: doppler as published (argmax Q1, no --option-select) and doppler+progress,
    the rule as an extra row on the same models; Table I adds its baselines executed as the
    reference scripts execute them (+hold); Tables III and IV run the paper's methods only."""
    for table, want in (("1", {"diffuser", "ltldog-s", "ltldog-r", "diffuser+hold",
                               "ltldog-s+hold", "ltldog-r+hold", "doppler"}),
                        ("2", {"diffusion-policy", "ltldog-s", "ltldog-r", "doppler",
                               "doppler+progress"}),
                        ("3", {"ltldog-s", "doppler"}),
                        ("4", {"q-guidance", "doppler-iid", "doppler"})):
        r, _ = tables(tmp_path, "--table", table, "--dry-run")
        assert r.code == 0, r.err
        assert method_specs(r.out) == want, table
        for p in dry_commands(r.out, "plan"):
            variant = "plans-doppler+progress" in value(p, "-o")
            assert (value(p, "--option-select") == "progress") == variant, p
            if variant:
                assert value(p, "--method") == "doppler"
        if table == "2":
            assert not [c for c in dry_commands(r.out, "plan") if "+" in value(c, "--models")]
            (report,) = dry_commands(r.out, "report")
            assert any("rollout-doppler+progress" in a for a in report)


def test_table1_without_env_runs_both_mazes(tmp_path):
    r, _ = tables(tmp_path, "--table", "1", "--dry-run")
    assert r.code == 0, r.err
    plans = dry_commands(r.out, "plan")
    assert {value(p, "--env") for p in plans} == {"maze2d-medium", "maze2d-large"}
    assert {value(p, "--method") for p in plans} == {"diffuser", "ltldog-s", "ltldog-r",
                                                     "doppler"}
    reports = dry_commands(r.out, "report")
    assert [value(c, "-o").rsplit("/", 1)[1] for c in reports] == ["table1-medium-small",
                                                                   "table1-large-small"]


def test_a_run_reports_every_seed_into_the_results_folder_and_resumes(tmp_path):
    """A run (two lanes) issues the data once, every seed's models, plans and rollouts, and
    keeps the report's small files (episodes.csv gzipped, no report.html) in RESULTS/NAME/;
    the same command again runs no stage but the report."""
    results = tmp_path / "results"
    args = ("--table", "4", "--preset", "tiny", "--results", results, "--video", "0",
            "--lanes", "2")
    r, log = tables(tmp_path, *args)
    assert r.code == 0, r.err
    lines = [shlex.split(line) for line in log.read_text().splitlines()]
    names = [c[0] for c in lines]
    assert names.count("collect") == 1 and names.count("closure") == 1
    assert names.index("collect") < names.index("train-diffusion")
    assert sorted(value(c, "--seed") for c in lines if c[0] == "train-critic") == ["0", "1", "2"]
    assert names.count("plan") == 9 and names.count("rollout") == 18
    dest = results / "table4"
    assert sorted(p.name for p in dest.iterdir()) == ["bars.png", "episodes.csv.gz",
                                                      "report.md", "summary.json"]
    with gzip.open(dest / "episodes.csv.gz", "rt") as f:
        assert f.read() == "env,method\nmaze2d-large,doppler\n"
    log.write_text("")
    again, log = tables(tmp_path, *args)
    assert again.code == 0, again.err
    assert {line.split()[0] for line in log.read_text().splitlines()} == {"methods", "report"}


def test_bad_flags_exit_2_with_one_line(tmp_path):
    for args, want in [(["--table", "5"], "--table must be 1, 2, 3 or 4"),
                       ([], "--table is required"),
                       (["--table", "2", "--split", "train"], "--split must be test or val"),
                       (["--table", "2", "--env", "pusht"], "--env applies to --table 1 only"),
                       (["--table", "1", "--env", "pusht"], "--env must be maze2d-medium"),
                       (["--table", "4", "--bogus"], "unknown argument '--bogus'"),
                       (["--table", "4", "--starts", "0"], "--starts must be a positive"),
                       (["--table", "4", "--preset", "tiny"], "give --results DIR"),
                       (["--table", "4", "--seeds", "0"], "give --results DIR"),
                       (["--table", "4", "--name", "a/b"], "--name must be a folder name"),
                       (["--table", "1", "--name", "t1"], "--name needs --env")]:
        r, _ = tables(tmp_path, *args, "--dry-run")
        assert r.code == 2, (args, r.err)
        assert len(r.err.strip().splitlines()) == 1 and want in r.err, (args, r.err)
        assert r.out == ""


# A maze2d.sh whose validation file is missing: the real one's declarations, another val file.
MISSING_VAL = """source {root}/stages/maze2d.sh
domain_tasks() {{
  TRAIN_TASKS="$TASKS_DIR/maze2d-until-train.txt"
  declare -gA SPLIT_TASKS=([train]="$TRAIN_TASKS" [test]="$TASKS_DIR/maze2d-until-test.txt"
                         [val]="{missing}")
  EVAL_TASKS=("$TRAIN_TASKS" "${{SPLIT_TASKS[test]}}")
}}
pipeline_main "$@"
"""


def test_a_missing_split_file_is_one_line_and_exit_2_before_anything_is_written(tmp_path):
    missing = tmp_path / "nowhere" / "maze2d-until-val.txt"
    stages = tmp_path / "stages"
    stages.mkdir()
    (stages / "tables.sh").symlink_to(ROOT / "stages" / "tables.sh")
    (stages / "maze2d.sh").write_text(MISSING_VAL.format(root=ROOT, missing=missing))
    for extra in ([], ["--dry-run"]):
        r, log = tables(tmp_path, "--table", "4", "--split", "val", *extra,
                        script=stages / "tables.sh")
        assert r.code == 2, r.err
        assert r.err.strip().splitlines()[-1] == (
            f"maze2d.sh: --splits val: no task file {missing} (try --help)")
        assert not (tmp_path / "runs").exists()
    # the test split of the same wrapper does not need the file
    r, _ = tables(tmp_path, "--table", "4", "--dry-run", script=stages / "tables.sh")
    assert r.code == 0, r.err


def test_the_pipelines_default_splits_keep_their_commands(tmp_path):
    """Without --splits a stage script plans what it planned before: maze2d's train + test
    files together into plans-M.jsonl from the test starts; the quadruped's paper formula."""
    env, _ = fake_env(tmp_path)
    r = run(["bash", ROOT / "stages" / "maze2d.sh", "--preset", "tiny", "--methods", "doppler",
             "--out", tmp_path / "m", "--dry-run"], env=env)
    assert r.code == 0, r.err
    (plan,) = dry_commands(r.out, "plan")
    assert values(plan, "--ltl-file") == [str(TASKS / "maze2d-until-train.txt"),
                                          str(TASKS / "maze2d-until-test.txt")]
    assert "--starts-seed" not in plan
    assert value(plan, "-o") == str(tmp_path / "m" / "seed-0" / "plans-doppler.jsonl")
    r = run(["bash", ROOT / "stages" / "quadruped.sh", "--preset", "tiny", "--methods",
             "doppler", "--env", "quadruped-lab", "--out", tmp_path / "q", "--dry-run"], env=env)
    assert r.code == 0, r.err
    (plan,) = dry_commands(r.out, "plan")
    assert values(plan, "--ltl-file") == [str(tmp_path / "q" / "tasks"
                                              / "quadruped-lab-paper.txt")]
    assert not (tmp_path / "q").exists()


def test_the_pipelines_refuse_an_unknown_split(tmp_path):
    env, _ = fake_env(tmp_path)
    for script, split in (("maze2d.sh", "paper"), ("quadruped.sh", "train")):
        r = run(["bash", ROOT / "stages" / script, "--splits", split, "--out", tmp_path / "o",
                 "--dry-run"], env=env)
        assert r.code == 2 and "--splits must be among" in r.err, r.err


def test_option_model_flags_after_the_separator_reach_the_option_model_only(tmp_path):
    """Table IV on position-conditioned options is one command: STAGE-FLAGS
    --option-model-flags "--inpaint position" reach every seed's option model (diffusion.pt)
    and no other training; Table I's long-horizon plan model and Table II's policy keep their
    own flags."""
    inpaint = ("--", "--option-model-flags", "--inpaint position")
    r, log = tables(tmp_path, "--table", "4", "--results", tmp_path / "res", "--dry-run",
                    *inpaint)
    assert r.code == 0, r.err
    options = [c for c in dry_commands(r.out, "train-diffusion")
               if Path(value(c, "-o")).name == "diffusion.pt"]
    assert sorted(value(c, "--seed") for c in options) == ["0", "1", "2"]
    assert all(values(c, "--inpaint") == ["position"] for c in options)
    critics = dry_commands(r.out, "train-critic")
    assert len(critics) == 3 and not any("--inpaint" in c for c in critics)
    assert str(tmp_path / "res" / "table4") in r.err
    assert not (tmp_path / "runs").exists()
    for table, model in (("1", "plan.pt"), ("2", "policy.pt")):
        r, _ = tables(tmp_path, "--table", table, "--results", tmp_path / "res", "--seeds", "0",
                      "--dry-run", *inpaint)
        assert r.code == 0, r.err
        trainings = {Path(value(c, "-o")).name: c for c in dry_commands(r.out, "train-diffusion")}
        assert values(trainings["diffusion.pt"], "--inpaint") == ["position"]
        assert "--inpaint" not in trainings[model] and "--horizon" in trainings[model]


def test_name_gives_the_results_folder_its_name(tmp_path):
    """--name NAME: the small files go to RESULTS/NAME/ (e.g. Table IV on other option
    models beside the default table4/), and only there."""
    results = tmp_path / "results"
    r, _ = tables(tmp_path, "--table", "4", "--preset", "tiny", "--results", results,
                  "--video", "0", "--name", "table4-inpaint")
    assert r.code == 0, r.err
    assert [p.name for p in results.iterdir()] == ["table4-inpaint"]
    assert (results / "table4-inpaint" / "summary.json").is_file()
