"""stages/cluster/: the SLURM job scripts in local mode (submit.sh --local: array tasks one
after another with SLURM_ARRAY_TASK_ID/COUNT set, as SLURM would), checked against unsharded
runs, and the job layout submit.sh gives the paper's protocol (--dry-run); with a fake
``doppler``, a rerun's jobs redo, make-style, what is older than an input it was made from, as
the local pipeline does (stages/lib/pipeline.sh, done_already)."""

from __future__ import annotations

import json
import os
import re
import shlex
from pathlib import Path

import numpy as np
from conftest import CLUSTER_ARGS, ROOT, doppler, run
from test_preset_flags import commands
from test_stale_outputs import age_everything, touch, value

from doppler_cli.artifacts import open_dataset
from doppler_cli.artifacts.dataset import validate

SUBMIT = ROOT / "stages" / "cluster" / "submit.sh"


def test_local_mode_makes_the_pipeline_layout(cluster):
    out, r = cluster
    parts = sorted(p.name for p in (out / "data").iterdir())
    assert parts == ["part-0000-of-0002.zarr", "part-0001-of-0002.zarr"]
    for p in parts:
        with open_dataset(out / "data" / p) as ds:
            validate(ds)
            assert "data/labels" in ds
    assert json.loads((out / "closure.json").read_text())["schema"] == "doppler.closure/1"
    seed = out / "seed-0"
    for name in ("diffusion.pt", "critic.pt", "plans-doppler.jsonl", "rollout-doppler.zarr"):
        assert (seed / name).exists(), name
    shards = sorted(p.name for p in (seed / "rollout-doppler.parts").iterdir())
    assert shards == ["part-0000-of-0002.zarr", "part-0001-of-0002.zarr"]
    summary = json.loads((out / "report" / "summary.json").read_text())
    assert [(g["env"], g["method"], g["condition"]) for g in summary["groups"]] == [
        ("maze2d-medium", "doppler", "nominal")]
    stages = [line.split("\t")[0] for line in (out / "timings.tsv").read_text().splitlines()]
    for s in ("collect shard 0/2", "label shard 1/2", "closure", "train-diffusion seed 0",
              "train-critic seed 0", "plan doppler seed 0",
              "rollout doppler nominal seed 0 shard 1/2", "merge rollout-doppler seed 0",
              "report"):
        assert s in stages, s
    config = (out / "cluster.env").read_text()
    assert "ROLLOUT_SHARDS=2" in config and "NEEDED=diffusion\\ critic" in config


def test_collect_shards_equal_direct_shards(cluster, tmp_path):
    """Array task 1 of 2 (shard from SLURM_ARRAY_TASK_ID/COUNT) is `collect --shard 1/2`."""
    out, _ = cluster
    r = doppler("collect", "--env", "maze2d-medium", "--steps", "3000", "--seed", "0",
                "--shard", "1/2", "-o", tmp_path / "direct")
    assert r.code == 0, r.err
    with open_dataset(out / "data" / "part-0001-of-0002.zarr") as a, \
            open_dataset(tmp_path / "direct" / "part-0001-of-0002.zarr") as b:
        for name in ("data/obs", "data/action", "data/sim_state", "meta/episode_ends"):
            assert np.array_equal(np.array(a[name]), np.array(b[name])), name


def test_merged_rollout_shards_equal_an_unsharded_rollout(cluster, unsharded):
    out, _ = cluster
    merged = out / "seed-0" / "rollout-doppler.zarr"
    r = doppler("diff", merged, unsharded)
    assert r.code == 0, r.out
    with open_dataset(merged) as ds:
        assert len(ds["meta/episode_ends"]) == 4  # 2 tasks x 2 starts, 4 chunks over 2 shards
        assert ds.attrs["rollout"]["shard"] is None


def test_rerun_skips_finished_jobs(cluster):
    out, _ = cluster
    before = (out / "timings.tsv").read_text()
    r = run(["bash", SUBMIT, *_args(out)])
    assert r.code == 0, r.err[-3000:]
    assert "-- skip: seed-0/rollout-doppler.parts/part-0000-of-0002.zarr exists" in r.err
    assert "-- skip: seed-0/plans-doppler.jsonl exists" in r.err
    added = (out / "timings.tsv").read_text()[len(before):].split("\n")
    assert [line.split("\t")[0] for line in added if line] == ["report"]


def _args(out):
    return [*CLUSTER_ARGS, "--out", out]


def test_dry_run_maps_the_paper_protocol(tmp_path):
    """The paper's Maze2d protocol: 200 tasks x 10 starts, 6 methods, 3 seeds, 2 conditions."""
    r = run(["bash", SUBMIT, "--dry-run", "--domain", "maze2d", "--preset", "paper", "--out",
             tmp_path / "paper", "--seeds", "0 1 2", "--methods", "all", "--nodes", "2",
             "--gpus", "4", "--", "--partition", "gpu"])
    assert r.code == 0, r.err
    lines = [x for x in r.out.splitlines() if x.startswith("sbatch ")]
    assert len(lines) == 1 + 1 + 1 + 36 + 1
    assert "--array=0-7" in lines[0] and lines[0].endswith("collect.sbatch")
    assert "--array=0-2 --dependency=afterok:J1 --nodes=2 --gres=gpu:4" in lines[1]
    assert "--array=0-17 --dependency=afterok:J2" in lines[2]
    rollouts = lines[3:-1]
    assert all("--array=0-31 --dependency=afterok:J3" in x for x in rollouts)
    assert {tuple(x.split()[-3:]) for x in rollouts} == {
        (str(s), m, c) for s in range(3)
        for m in ("doppler", "doppler-iid", "q-guidance", "diffuser", "ltldog-s", "ltldog-r")
        for c in ("nominal", "perturb")}
    deps = re.search(r"--dependency=afterok:(\S+)", lines[-1]).group(1).split(":")
    assert deps == [f"J{i}" for i in range(4, 40)] and lines[-1].endswith("report.sbatch")
    assert all("--partition gpu" in x for x in lines)
    assert "models: diffusion critic plan regressor" in r.err


MAZE_MEDIUM = ("--domain", "maze2d", "--env", "maze2d-medium", "--methods", "doppler")


def _train_job_flags(tmp_path, role, *extra, where=MAZE_MEDIUM):
    """The flags train.sbatch's training of ROLE gets: submit.sh --dry-run (small preset,
    WHERE: domain, env, methods) writes the run's cluster.env, then the job's own cl_load and
    pl_role_flags read it back."""
    out = tmp_path / "c"
    r = run(["bash", SUBMIT, "--dry-run", *where, "--preset", "small", "--out", out, *extra])
    assert r.code == 0, r.err
    script = (f'export CLUSTER_CONFIG="{out}/cluster.env" DOPPLER_ROOT="{ROOT}" '
              f'DOPPLER="{ROOT}/.venv/bin/doppler"; source "{ROOT}/stages/cluster/lib.sh"; '
              f'cl_load; pl_role_flags {role} "$DIFFUSION_STEPS" "$CRITIC_STEPS"; '
              'echo "${PL_FLAGS[*]}"')
    r = run(["bash", "-c", script])
    assert r.code == 0, r.err
    return r.out.strip()


def _critic_flags_of_a_train_job(tmp_path, *extra):
    return _train_job_flags(tmp_path, "critic", *extra)


def test_critic_flags_reach_the_train_job(tmp_path):
    """Without --critic-flags the job trains maze2d's preset critic (CRITIC_FLAGS: rows and
    labels, 12,000 steps); with them, exactly the given flags, as stages/maze2d.sh does."""
    assert _critic_flags_of_a_train_job(tmp_path) == "--steps 12000 --option-labels"
    assert _critic_flags_of_a_train_job(
        tmp_path, "--critic-flags", "--steps 12000") == "--steps 12000"
    flags = _critic_flags_of_a_train_job(tmp_path, "--critic-flags", "--steps 500",
                                         "--critic-steps", "30")
    assert flags == "--steps 500 --steps 30"  # --critic-steps still has the last word


PUSHT = ("--domain", "pusht", "--methods", "doppler diffusion-policy")


def test_option_model_flags_reach_the_train_job(tmp_path):
    """Without --option-model-flags the job trains PushT's preset option model
    (DIFFUSION_FLAGS: 30,000 steps); with them, exactly the given flags, and Diffusion
    Policy's policy, which shares the table, keeps it, as stages/pusht.sh does."""
    def flags(role, *extra):
        return _train_job_flags(tmp_path, role, *extra, where=PUSHT)

    assert flags("diffusion") == "--steps 30000"
    given = ("--option-model-flags", "--inpaint position")
    assert flags("diffusion", *given) == "--inpaint position"
    assert flags("policy", *given) == "--steps 30000"
    assert flags("diffusion", "--option-model-flags", "") == ""
    assert flags("diffusion", *given, "--diffusion-steps", "40") == (
        "--inpaint position --steps 40")  # --diffusion-steps still has the last word
    assert flags("critic", *given) == flags("critic")
    r = run(["bash", SUBMIT, "--help"])
    assert r.code == 0 and '--option-model-flags "FLAGS"' in r.out
    assert r.out.rstrip().endswith("the rollout shards, DIR/seed-S/*.parts/.")  # all of it


# A fake doppler for the job scripts: it logs each command and makes its output (a shard's
# part inside -o with SLURM_ARRAY_TASK_ID/COUNT, as doppler's --shard default does: a folder
# for collect, a file for rollout); `doppler methods` is the installed doppler's answer.
FAKE = """#!/usr/bin/env bash
printf '%s\\n' "$*" >> "$FAKE_LOG"
[[ $1 == methods ]] && exec {doppler} "$@"
out="" prev=""
for a in "$@"; do [[ $prev == -o ]] && out=$a; prev=$a; done
if [[ ( $1 == collect || $1 == rollout ) && -n ${{SLURM_ARRAY_TASK_ID:-}} ]]; then
  mkdir -p "$out"
  out=$out/$(printf 'part-%04d-of-%04d.zarr' "$SLURM_ARRAY_TASK_ID" "$SLURM_ARRAY_TASK_COUNT")
fi
case $1 in
  collect|report) mkdir -p "$out" ;;
  label) mkdir -p "$2/data/labels" ;;
  *) if [[ -n $out ]]; then mkdir -p "$(dirname "$out")"; touch "$out"; fi ;;
esac
"""


def submit_fake(tmp_path: Path):
    """submit.sh --local (the tests' cluster sizes: 2 rollout shards) with the fake doppler:
    the run and its log of commands (emptied first)."""
    exe, log = tmp_path / "doppler", tmp_path / "commands.log"
    exe.write_text(FAKE.format(doppler=shlex.quote(str(ROOT / ".venv" / "bin" / "doppler"))))
    exe.chmod(0o755)
    log.write_text("")
    env = {**os.environ, "DOPPLER": str(exe), "FAKE_LOG": str(log)}
    r = run(["bash", SUBMIT, *_args(tmp_path / "out")], env=env)
    assert r.code == 0, r.err[-3000:]
    return r, log


def job_commands(log: Path) -> list[list[str]]:
    """The commands the jobs ran but the report (which every run redoes)."""
    return [c for name in ("collect", "label", "closure", "train-diffusion", "train-critic",
                           "plan", "rollout", "merge") for c in commands(log, name)]


def test_a_cluster_rerun_with_nothing_newer_runs_no_job_step(tmp_path):
    out = tmp_path / "out"
    _, log = submit_fake(tmp_path)
    assert [c[0] for c in job_commands(log)].count("rollout") == 2
    age_everything(out)
    r, log = submit_fake(tmp_path)
    assert job_commands(log) == [] and len(commands(log, "report")) == 1
    assert "-- redo" not in r.err
    for skipped in ("seed-0/critic.pt", "seed-0/plans-doppler.jsonl",
                    "seed-0/rollout-doppler.parts/part-0001-of-0002.zarr",
                    "seed-0/rollout-doppler.zarr"):
        assert f"-- skip: {skipped} exists" in r.err, skipped


def test_a_cluster_rerun_redoes_the_plans_rollouts_and_merge_made_from_a_newer_model(tmp_path):
    out = tmp_path / "out"
    seed = out / "seed-0"
    submit_fake(tmp_path)
    age_everything(out)
    touch(seed / "critic.pt")  # retrained by hand
    r, log = submit_fake(tmp_path)
    assert commands(log, "train-diffusion") == commands(log, "train-critic") == []
    (plan,) = commands(log, "plan")
    assert value(plan, "-o") == str(seed / "plans-doppler.jsonl") and "--force" in plan
    rollouts = commands(log, "rollout")
    assert len(rollouts) == 2  # both shards of the stream
    for c in rollouts:
        assert "--force" in c and "--resume" not in c  # from scratch, replacing the old part
    (merge,) = commands(log, "merge")
    assert value(merge, "-o") == str(seed / "rollout-doppler.zarr") and "--force" in merge
    for line in ("seed-0/plans-doppler.jsonl is older than seed-0/critic.pt",
                 "seed-0/rollout-doppler.parts/part-0000-of-0002.zarr is older than"
                 " seed-0/plans-doppler.jsonl",
                 "seed-0/rollout-doppler.zarr is older than"
                 " seed-0/rollout-doppler.parts/part-0000-of-0002.zarr"):
        assert f"-- redo: {line}" in r.err, line


def test_a_cluster_critic_older_than_its_option_model_is_retrained_from_scratch(tmp_path):
    out = tmp_path / "out"
    seed = out / "seed-0"
    submit_fake(tmp_path)
    (seed / "critic.train.pt").write_text("state")  # an older training's state
    age_everything(out)
    touch(seed / "diffusion.pt")
    r, log = submit_fake(tmp_path)
    assert commands(log, "train-diffusion") == []
    (critic,) = commands(log, "train-critic")
    assert "--force" in critic and "--resume" not in critic
    assert "-- redo: seed-0/critic.pt is older than seed-0/diffusion.pt" in r.err
    assert "-- redo: seed-0/critic.train.pt (an unfinished run) is older than" \
        " seed-0/diffusion.pt: not resumed" in r.err
    assert len(commands(log, "plan")) == 1  # made from the retrained critic in turn


def test_an_interrupted_cluster_training_resumes_from_a_state_newer_than_its_inputs(tmp_path):
    out = tmp_path / "out"
    seed = out / "seed-0"
    submit_fake(tmp_path)
    (seed / "critic.pt").unlink()
    (seed / "critic.train.pt").write_text("state")  # what a pre-empted training leaves
    age_everything(out)
    touch(seed / "critic.train.pt")
    r, log = submit_fake(tmp_path)
    (critic,) = commands(log, "train-critic")
    assert "--resume" in critic and "--force" not in critic
    assert "-- skip: seed-0/diffusion.pt exists" in r.err


def test_an_interrupted_rollout_shard_resumes_unless_its_plan_is_newer(tmp_path):
    out = tmp_path / "out"
    seed = out / "seed-0"
    parts = seed / "rollout-doppler.parts"
    submit_fake(tmp_path)
    (parts / "part-0001-of-0002.zarr").unlink()
    (parts / ".part-0001-of-0002.zarr.partial").mkdir()  # a requeued shard's finished chunks
    age_everything(out)
    r, log = submit_fake(tmp_path)
    (rollout,) = commands(log, "rollout")  # shard 1 only
    assert "--resume" in rollout and "--force" not in rollout
    assert "-- skip: seed-0/rollout-doppler.parts/part-0000-of-0002.zarr exists" in r.err
    (parts / "part-0001-of-0002.zarr").unlink()
    age_everything(out)
    touch(seed / "plans-doppler.jsonl")  # a plan newer than the chunks (and both parts)
    r, log = submit_fake(tmp_path)
    rollouts = commands(log, "rollout")
    assert len(rollouts) == 2
    assert all("--resume" not in c for c in rollouts)
    assert "-- redo: seed-0/rollout-doppler.parts/.part-0001-of-0002.zarr.partial (an" \
        " unfinished run) is older than seed-0/plans-doppler.jsonl: not resumed" in r.err


def redone(err: str) -> set[str]:
    """The outputs a run's '-- redo: X ...' lines name."""
    return {line.split()[2] for line in err.splitlines() if line.startswith("-- redo: ")}


def test_a_cluster_dry_run_says_what_the_jobs_will_redo_and_why(tmp_path):
    out = tmp_path / "out"
    seed = out / "seed-0"
    submit_fake(tmp_path)
    age_everything(out)
    touch(seed / "critic.pt")
    exe, log = tmp_path / "doppler", tmp_path / "commands.log"
    log.write_text("")
    args = [a for a in _args(out) if a != "--local"]
    env = {**os.environ, "DOPPLER": str(exe), "FAKE_LOG": str(log)}
    dry = run(["bash", SUBMIT, "--dry-run", *args], env=env)
    assert dry.code == 0, dry.err
    assert job_commands(log) == [] and commands(log, "report") == []  # nothing ran
    assert "-- skip: seed-0/diffusion.pt exists" in dry.err
    assert "-- skip: seed-0/critic.pt exists" in dry.err
    for line in ("seed-0/plans-doppler.jsonl is older than seed-0/critic.pt",
                 "seed-0/rollout-doppler.parts/part-0001-of-0002.zarr: this run remakes"
                 " seed-0/plans-doppler.jsonl",
                 "seed-0/rollout-doppler.zarr: this run remakes"
                 " seed-0/rollout-doppler.parts/part-0000-of-0002.zarr"):
        assert f"-- redo: {line}" in dry.err, line
    r, _ = submit_fake(tmp_path)
    want = {"seed-0/plans-doppler.jsonl", "seed-0/rollout-doppler.parts/part-0000-of-0002.zarr",
            "seed-0/rollout-doppler.parts/part-0001-of-0002.zarr", "seed-0/rollout-doppler.zarr"}
    assert {x.rstrip(":") for x in redone(dry.err)} == {x.rstrip(":") for x in redone(r.err)}
    assert {x.rstrip(":") for x in redone(r.err)} == want
