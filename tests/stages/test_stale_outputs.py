"""A rerun of a stage script redoes, make-style, every output older than an input it was made
from (stages/lib/pipeline.sh, done_already): a plan stream older than a model its method plans
with, a rollout older than its plan stream, a critic older than the option model it was
trained on; a stale model is retrained from scratch (--force, no --resume), and an unfinished
rollout resumes only when its plan is not newer than its saved chunks. The fake ``doppler`` of
test_preset_flags records each command and touches its -o output; file times are set with
os.utime, so no test sleeps."""

from __future__ import annotations

import os
import shlex
from pathlib import Path

from conftest import ROOT, run
from test_preset_flags import commands, fake_doppler

T0 = 1_000_000_000  # a time before any run: every output is set to it between the runs


def maze(tmp_path: Path, *args: str):
    """stages/maze2d.sh at the tiny preset with the fake doppler: doppler (option model and
    critic) and diffuser (the long-horizon plan model), seeds 0 and 1, nominal and perturbed
    rollouts, no report. Returns the run and its log of commands (emptied first)."""
    exe, log = fake_doppler(tmp_path)
    log.write_text("")
    env = {**os.environ, "DOPPLER": str(exe), "FAKE_LOG": str(log)}
    r = run(["bash", ROOT / "stages" / "maze2d.sh", "--preset", "tiny", "--seeds", "0 1",
             "--methods", "doppler diffuser", "--video", "0", "--jobs", "1", "--no-report",
             "--out", tmp_path / "out", *args], env=env)
    assert r.code == 0, r.err
    return r, log


def age_everything(out: Path) -> None:
    """Every file and folder of the run to one old time (equal times are up to date)."""
    for p in [out, *out.rglob("*")]:
        os.utime(p, (T0, T0))


def touch(path: Path, seconds: int = 100) -> None:
    os.utime(path, (T0 + seconds, T0 + seconds))


def stage_commands(log: Path) -> list[list[str]]:
    """The train, plan and rollout commands the fake ran."""
    return [c for name in ("train-diffusion", "train-critic", "plan", "rollout")
            for c in commands(log, name)]


def value(cmd: list[str], flag: str) -> str:
    return cmd[cmd.index(flag) + 1]


def test_a_rerun_with_nothing_newer_runs_no_stage(tmp_path):
    out = tmp_path / "out"
    _, log = maze(tmp_path)
    assert len(commands(log, "plan")) == 4  # 2 methods x 2 seeds
    age_everything(out)
    r, log = maze(tmp_path)
    assert stage_commands(log) == []
    assert "-- redo" not in r.err and "-- skip: seed-1/plans-doppler.jsonl exists" in r.err


def test_a_model_newer_than_the_plans_redoes_its_methods_plans_and_rollouts(tmp_path):
    out = tmp_path / "out"
    maze(tmp_path)
    age_everything(out)
    touch(out / "seed-0" / "critic.pt")  # retrained by hand
    r, log = maze(tmp_path)
    assert commands(log, "train-diffusion") == commands(log, "train-critic") == []
    (plan,) = commands(log, "plan")
    assert value(plan, "-o") == str(out / "seed-0" / "plans-doppler.jsonl")
    assert "--force" in plan  # replaces the old stream
    rollouts = commands(log, "rollout")
    assert sorted(value(c, "-o") for c in rollouts) == [
        str(out / "seed-0" / "rollout-doppler-perturb.zarr"),
        str(out / "seed-0" / "rollout-doppler.zarr")]
    for c in rollouts:
        assert c[1] == str(out / "seed-0" / "plans-doppler.jsonl")
        assert "--force" in c and "--resume" not in c  # from scratch, replacing the old one
    assert "-- redo: seed-0/plans-doppler.jsonl is older than seed-0/critic.pt" in r.err
    assert "-- skip: seed-0/plans-diffuser.jsonl exists" in r.err  # plan.pt is not newer
    assert "-- skip: seed-1/rollout-doppler.zarr exists" in r.err


def test_a_plan_newer_than_its_rollout_redoes_only_that_rollout(tmp_path):
    out = tmp_path / "out"
    maze(tmp_path)
    age_everything(out)
    touch(out / "seed-1" / "plans-diffuser.jsonl")
    r, log = maze(tmp_path)
    assert commands(log, "plan") == []
    assert sorted(value(c, "-o") for c in commands(log, "rollout")) == [
        str(out / "seed-1" / "rollout-diffuser-perturb.zarr"),
        str(out / "seed-1" / "rollout-diffuser.zarr")]
    assert "-- redo: seed-1/rollout-diffuser.zarr is older than seed-1/plans-diffuser.jsonl" \
        in r.err


def test_a_critic_older_than_its_option_model_is_retrained_from_scratch(tmp_path):
    out = tmp_path / "out"
    maze(tmp_path)
    age_everything(out)
    touch(out / "seed-1" / "diffusion.pt")
    r, log = maze(tmp_path)
    assert commands(log, "train-diffusion") == []
    (critic,) = commands(log, "train-critic")
    assert value(critic, "-o") == str(out / "seed-1" / "critic.pt")
    assert "--force" in critic and "--resume" not in critic  # not continued from critic.train.pt
    assert "-- redo: seed-1/critic.pt is older than seed-1/diffusion.pt" in r.err
    # the retrained critic makes doppler's plans and rollouts of that seed stale in turn
    assert [value(c, "-o") for c in commands(log, "plan")] == [
        str(out / "seed-1" / "plans-doppler.jsonl")]
    assert len(commands(log, "rollout")) == 2


def test_an_interrupted_critic_resumes_only_from_a_state_newer_than_its_option_model(tmp_path):
    out = tmp_path / "out"
    maze(tmp_path)
    seed = out / "seed-0"
    (seed / "critic.pt").unlink()
    (seed / "critic.train.pt").write_text("state")  # what an interrupted training leaves
    age_everything(out)
    r, log = maze(tmp_path, "--dry-run")
    (critic,) = [shlex.split(line)[1:] for line in r.out.splitlines()
                 if shlex.split(line)[1] == "train-critic"]
    assert "--resume" in critic and "--force" not in critic
    touch(seed / "diffusion.pt")
    r, log = maze(tmp_path)
    (critic,) = commands(log, "train-critic")
    assert "--force" in critic and "--resume" not in critic
    assert "-- redo: seed-0/critic.train.pt (an unfinished run) is older than" \
        " seed-0/diffusion.pt: not resumed" in r.err


def test_an_unfinished_rollout_resumes_unless_its_plan_is_newer(tmp_path):
    out = tmp_path / "out"
    maze(tmp_path)
    seed = out / "seed-0"
    (seed / "rollout-doppler.zarr").unlink()
    (seed / ".rollout-doppler.zarr.partial").mkdir()  # its finished chunks
    age_everything(out)
    _, log = maze(tmp_path)
    (rollout,) = commands(log, "rollout")
    assert "--resume" in rollout and "--force" not in rollout
    (seed / "rollout-doppler.zarr").unlink()
    age_everything(out)
    touch(seed / "plans-doppler.jsonl")  # a plan newer than the chunks (and both rollouts)
    r, log = maze(tmp_path)
    rollouts = {value(c, "-o"): c for c in commands(log, "rollout")}
    assert sorted(rollouts) == [str(seed / "rollout-doppler-perturb.zarr"),
                                str(seed / "rollout-doppler.zarr")]
    assert "--resume" not in rollouts[str(seed / "rollout-doppler.zarr")]
    assert "-- redo: seed-0/.rollout-doppler.zarr.partial (an unfinished run) is older than" \
        " seed-0/plans-doppler.jsonl: not resumed" in r.err


def test_a_dry_run_prints_the_stages_the_rerun_runs(tmp_path):
    out = tmp_path / "out"
    maze(tmp_path)
    age_everything(out)
    touch(out / "seed-0" / "diffusion.pt")
    dry, log = maze(tmp_path, "--dry-run")
    assert stage_commands(log) == []  # a dry run runs nothing
    printed = sorted(c for c in (shlex.split(line)[1:] for line in dry.out.splitlines())
                     if c[0] not in ("collect", "label"))  # the fake's data.zarr has no labels
    # the dry run saw the retrained critic's plans and rollouts as stale though it wrote nothing
    assert [c[0] for c in printed] == ["plan", "rollout", "rollout", "train-critic"]
    _, log = maze(tmp_path)
    assert sorted(stage_commands(log)) == printed


def test_an_interrupted_redo_continues_from_its_own_state(tmp_path):
    out = tmp_path / "out"
    maze(tmp_path)
    seed = out / "seed-0"
    (seed / "critic.train.pt").write_text("state")
    age_everything(out)
    touch(seed / "diffusion.pt")  # the option model retrained: the critic is out of date
    touch(seed / "critic.train.pt", 200)  # the critic's redo began after it, then stopped
    r, log = maze(tmp_path)
    (critic,) = commands(log, "train-critic")
    assert "--force" in critic and "--resume" in critic  # replaces critic.pt, from its state
    assert "-- redo: seed-0/critic.pt is older than seed-0/diffusion.pt" in r.err


def test_a_model_link_re_pointed_at_an_older_file_redoes_what_was_made_from_it(tmp_path):
    """A model path that is a symbolic link is newer than a plan stream when its target is or
    when the link itself is: re-pointing critic.pt at an older checkpoint makes the plans made
    from the previous one stale, though bash's -nt (which follows links) sees an older file."""
    out = tmp_path / "out"
    maze(tmp_path)
    seed = out / "seed-0"
    (seed / "critic.pt").rename(seed / "critic-a.pt")
    (seed / "critic.pt").symlink_to("critic-a.pt")
    age_everything(out)
    os.utime(seed / "critic.pt", (T0, T0), follow_symlinks=False)  # the link itself
    r, log = maze(tmp_path)
    assert stage_commands(log) == []  # an untouched link: nothing to redo
    assert "-- skip: seed-0/plans-doppler.jsonl exists" in r.err
    older = seed / "critic-b.pt"  # older than the plans, newer than the option model
    older.write_text("an earlier checkpoint")
    os.utime(older, (T0 - 100, T0 - 100))
    os.utime(seed / "diffusion.pt", (T0 - 200, T0 - 200))
    (seed / "critic.pt").unlink()
    (seed / "critic.pt").symlink_to("critic-b.pt")
    os.utime(seed / "critic.pt", (T0 + 100, T0 + 100), follow_symlinks=False)  # re-pointed
    assert (seed / "critic.pt").stat().st_mtime < (seed / "plans-doppler.jsonl").stat().st_mtime
    r, log = maze(tmp_path)
    (plan,) = commands(log, "plan")
    assert value(plan, "-o") == str(seed / "plans-doppler.jsonl") and "--force" in plan
    assert sorted(value(c, "-o") for c in commands(log, "rollout")) == [
        str(seed / "rollout-doppler-perturb.zarr"), str(seed / "rollout-doppler.zarr")]
    assert commands(log, "train-critic") == []  # the critic's own inputs did not change
    assert "-- redo: seed-0/plans-doppler.jsonl is older than seed-0/critic.pt" in r.err
    assert "-- skip: seed-0/plans-diffuser.jsonl exists" in r.err
