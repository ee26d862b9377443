"""A model's training command is recorded next to it (RUN/MODEL.cmd, stages/lib/pipeline.sh),
so a rerun keeps a model only when it would train it the same way: the same flags skip, other
flags stop the run before any stage (exit 2, one line, the model kept), a model made before
the records warns and is kept, and --force retrains and rewrites the record. The cluster's
train job records and checks the same way, and its submit.sh checks before any job. A fake
``doppler`` (DOPPLER=...) records each command and writes its -o file, so the real stage
scripts run in seconds without training anything."""

from __future__ import annotations

import os
import shlex
import stat
from pathlib import Path

from conftest import DOPPLER, ROOT, run

FAKE = """#!/usr/bin/env bash
printf '%s\\n' "$*" >> "$FAKE_LOG"
[[ $1 == methods ]] && exec {doppler} "$@"  # the registry's answers are the installed doppler's
out="" prev=""
for a in "$@"; do [[ $prev == -o ]] && out=$a; prev=$a; done
if [[ $1 == collect ]]; then mkdir -p "$out"  # a dataset is a folder
elif [[ -n $out ]]; then mkdir -p "$(dirname "$out")"; printf '%s\\n' "$*" > "$out"; fi
[[ $1 == label ]] && mkdir -p "$2/data/labels"
exit 0
"""


def fake_env(tmp_path: Path) -> tuple[dict[str, str], Path]:
    exe = tmp_path / "doppler"
    exe.write_text(FAKE.replace("{doppler}", shlex.quote(str(DOPPLER))))
    exe.chmod(exe.stat().st_mode | stat.S_IXUSR)
    log = tmp_path / "commands.log"
    return {**os.environ, "DOPPLER": str(exe), "FAKE_LOG": str(log)}, log


def ran(log: Path) -> list[str]:
    """The subcommands the fake ran (the registry query left out); the log emptied."""
    names = [line.split(" ", 1)[0] for line in log.read_text().splitlines()]
    log.write_text("")
    return [n for n in names if n != "methods"]


def maze(tmp_path: Path, *args: object):
    env, log = fake_env(tmp_path)
    r = run(["bash", ROOT / "stages" / "maze2d.sh", "--preset", "tiny", "--seeds", "0",
             "--methods", "doppler", "--video", "0", "--no-perturb", "--jobs", "1",
             "--no-report", "--out", tmp_path / "out", *args], env=env)
    return r, ran(log)


def test_a_trained_model_has_its_command_next_to_it(tmp_path):
    r, names = maze(tmp_path, "--critic-steps", "30")
    assert r.code == 0, r.err
    assert names.count("train-critic") == 1
    seed = tmp_path / "out" / "seed-0"
    record = shlex.split((seed / "critic.pt.cmd").read_text())
    # the words after the doppler command, the paths under the run's folder relative to it
    assert record[:2] == ["train-critic", "data.zarr"]
    assert record[record.index("-o") + 1] == "seed-0/critic.pt"
    assert record[record.index("--diffusion") + 1] == "seed-0/diffusion.pt"
    assert record[record.index("--steps") + 1] == "30"
    assert "--seed" in record and "--preset" in record
    assert "--threads" not in record and "--resume" not in record  # how it runs, not what
    assert shlex.split((seed / "diffusion.pt.cmd").read_text())[0] == "train-diffusion"
    assert not list(seed.glob("*.tmp*"))


def test_a_rerun_with_the_same_flags_skips_the_models(tmp_path):
    assert maze(tmp_path, "--critic-steps", "30")[0].code == 0
    r, names = maze(tmp_path, "--critic-steps", "30")
    assert r.code == 0, r.err
    assert names == []
    assert "-- skip: seed-0/critic.pt exists" in r.err and "warning" not in r.err


def test_other_critic_flags_stop_the_run_before_any_stage(tmp_path):
    assert maze(tmp_path, "--critic-steps", "30")[0].code == 0
    seed = tmp_path / "out" / "seed-0"
    model, record = (seed / "critic.pt").read_bytes(), (seed / "critic.pt.cmd").read_bytes()
    timings = (tmp_path / "out" / "timings.tsv").read_bytes()
    for extra in ([], ["--dry-run"]):
        r, names = maze(tmp_path, "--critic-flags", "--option-labels", "--critic-steps", "30",
                        *extra)
        assert r.code == 2, r.err
        assert r.err.splitlines() == [
            f"maze2d.sh: error: {seed / 'critic.pt'} was trained by a different command"
            " (recorded in critic.pt.cmd: nothing where this run has '--option-labels');"
            " rerun with --force to retrain, or use another --out"]
        assert names == [] and r.out == ""
    assert (seed / "critic.pt").read_bytes() == model
    assert (seed / "critic.pt.cmd").read_bytes() == record
    assert (tmp_path / "out" / "timings.tsv").read_bytes() == timings


def test_the_option_model_flags_are_recorded_and_other_ones_stop_the_run(tmp_path):
    """--option-model-flags are part of the option model's training command, so its
    diffusion.pt.cmd records them and a rerun with other ones (or with the table's, by leaving
    the flag out) stops before any stage, the models kept."""
    inpaint = ("--option-model-flags", "--inpaint position")
    r, names = maze(tmp_path, *inpaint)
    assert r.code == 0, r.err
    assert names.count("train-diffusion") == 1
    seed = tmp_path / "out" / "seed-0"
    record = shlex.split((seed / "diffusion.pt.cmd").read_text())
    assert record[0] == "train-diffusion"
    assert record[record.index("--inpaint") + 1] == "position"
    assert "--inpaint" not in (seed / "critic.pt.cmd").read_text()
    r, names = maze(tmp_path, *inpaint)
    assert r.code == 0 and names == [], r.err
    saved = {p.name: p.read_bytes() for p in seed.iterdir()}
    for extra, now in ((["--option-model-flags", "--inpaint obs"], "'--inpaint obs'"),
                       ([], "nothing"), (["--option-model-flags", ""], "nothing"),
                       (["--option-model-flags", "--inpaint obs", "--dry-run"],
                        "'--inpaint obs'")):
        r, names = maze(tmp_path, *extra)
        assert r.code == 2, (extra, r.err)
        assert r.err.splitlines() == [
            f"maze2d.sh: error: {seed / 'diffusion.pt'} was trained by a different command"
            f" (recorded in diffusion.pt.cmd: '--inpaint position' where this run has {now});"
            " rerun with --force to retrain, or use another --out"], extra
        assert names == [] and r.out == ""
    assert {p.name: p.read_bytes() for p in seed.iterdir()} == saved


def test_other_step_counts_name_the_flag_that_differs(tmp_path):
    assert maze(tmp_path, "--critic-steps", "30", "--diffusion-steps", "40")[0].code == 0
    r, _ = maze(tmp_path, "--critic-steps", "30", "--diffusion-steps", "41")
    assert r.code == 2 and len(r.err.splitlines()) == 1, r.err
    assert "diffusion.pt was trained by a different command" in r.err
    assert "recorded in diffusion.pt.cmd: '--steps 40' where this run has '--steps 41'" in r.err


def test_a_model_without_a_record_warns_and_is_kept(tmp_path):
    assert maze(tmp_path)[0].code == 0
    seed = tmp_path / "out" / "seed-0"
    (seed / "critic.pt.cmd").unlink()
    model = (seed / "critic.pt").read_bytes()
    r, names = maze(tmp_path, "--critic-steps", "7")
    assert r.code == 0, r.err
    assert names == []
    warnings = [line for line in r.err.splitlines() if "warning" in line]
    assert warnings == [f"maze2d.sh: warning: {seed / 'critic.pt'} has no critic.pt.cmd (made"
                        " before the pipeline recorded its training command): kept, its flags"
                        " cannot be checked"]
    assert (seed / "critic.pt").read_bytes() == model
    assert not (seed / "critic.pt.cmd").exists()  # no record of a command it was not made by


def test_force_retrains_and_rewrites_the_record(tmp_path):
    assert maze(tmp_path, "--critic-steps", "30")[0].code == 0
    seed = tmp_path / "out" / "seed-0"
    r, names = maze(tmp_path, "--critic-steps", "31", "--force")
    assert r.code == 0, r.err
    assert names.count("train-critic") == 1 and names.count("plan") == 1
    record = shlex.split((seed / "critic.pt.cmd").read_text())
    assert record[record.index("--steps") + 1] == "31"
    assert shlex.split((seed / "critic.pt").read_text())[0] == "train-critic"
    r, names = maze(tmp_path, "--critic-steps", "31")
    assert r.code == 0 and names == [], r.err


def test_a_dry_run_writes_no_record(tmp_path):
    r, names = maze(tmp_path, "--dry-run")
    assert r.code == 0, r.err
    assert names == [] and "train-critic" in r.out
    assert not (tmp_path / "out").exists()


def cluster_train(tmp_path: Path, out: Path, csteps: str):
    """train.sbatch for seed 0 (no SLURM: the array index given by hand) on maze2d's tiny
    preset: the run."""
    env, log = fake_env(tmp_path)
    cfg = out / "cluster.env"
    settings = {"DOPPLER_ROOT": ROOT, "DOPPLER": env["DOPPLER"], "DOMAIN": "maze2d",
                "ENV": "maze2d-medium", "PRESET": "tiny", "OUT": out, "SEEDS": "0",
                "NEEDED": "diffusion critic", "DIFFUSION_STEPS": "40", "CRITIC_STEPS": csteps,
                "NPROC": "1", "DEVICE": "cpu", "THREADS": "1"}
    cfg.write_text("".join(f"{k}={shlex.quote(str(v))}\n" for k, v in settings.items()))
    env.update(CLUSTER_CONFIG=str(cfg), DOPPLER_ROOT=str(ROOT), SLURM_ARRAY_TASK_ID="0")
    r = run(["bash", ROOT / "stages" / "cluster" / "train.sbatch"], env=env)
    return r, ran(log)


def test_the_cluster_train_job_records_and_checks_the_same_way(tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    r, names = cluster_train(tmp_path, out, "30")
    assert r.code == 0, r.err
    assert names == ["train-diffusion", "train-critic"]
    record = shlex.split((out / "seed-0" / "critic.pt.cmd").read_text())
    assert record[:2] == ["train-critic", "data"]  # the cluster's dataset: DIR/data/
    assert "--device" not in record and "--resume" not in record
    assert record[record.index("--steps") + 1] == "30"
    r, names = cluster_train(tmp_path, out, "30")
    assert r.code == 0 and names == [], r.err
    r, names = cluster_train(tmp_path, out, "31")
    assert r.code == 2 and names == [], r.err
    assert ("critic.pt.cmd: '--steps 30' where this run has '--steps 31'); remove it and its"
            " .cmd to retrain, or submit with another --out") in r.err
    # submit.sh finds it before submitting any job
    env, _ = fake_env(tmp_path)
    r = run(["bash", ROOT / "stages" / "cluster" / "submit.sh", "--dry-run", "--domain",
             "maze2d", "--preset", "tiny", "--methods", "doppler", "--diffusion-steps", "40",
             "--critic-steps", "31", "--out", out], env=env)
    assert r.code == 2, r.err
    assert r.out == "" and "critic.pt was trained by a different command" in r.err
    assert not (out / "slurm").exists()
