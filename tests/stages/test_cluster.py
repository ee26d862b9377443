"""stages/cluster/: the SLURM job scripts in local mode (submit.sh --local: array tasks one
after another with SLURM_ARRAY_TASK_ID/COUNT set, as SLURM would), checked against unsharded
runs, and the job layout submit.sh gives the paper's protocol (--dry-run)."""

from __future__ import annotations

import json
import re

import numpy as np
from conftest import ROOT, doppler, run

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
    assert "-- skip: shard 0/2 is there" in r.err and "-- skip:" in r.err
    added = (out / "timings.tsv").read_text()[len(before):].split("\n")
    assert [line.split("\t")[0] for line in added if line] == ["report"]


def _args(out):
    from conftest import CLUSTER_ARGS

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
