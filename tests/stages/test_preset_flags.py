"""The preset tables' training flags reach train-diffusion / train-critic the way
stages/lib/pipeline.sh documents: a table's ``--steps`` is a default that ``--diffusion-steps``
/ ``--critic-steps`` override, the plan model's own schedule comes after ``--diffusion-steps``,
and the cluster's train job passes the same flags as the local pipeline. A fake ``doppler``
(DOPPLER=...) records each command and makes its output (``doppler methods``, the registry's
listing, it hands to the installed doppler), so the real stage scripts run in seconds without
training anything."""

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
[[ $1 == train-critic && -n ${FAKE_STOP_AT_CRITIC:-} ]] && exit 3
exit 0
"""


def fake_doppler(tmp_path: Path) -> tuple[Path, Path]:
    exe = tmp_path / "doppler"
    exe.write_text(FAKE.replace("{doppler}", shlex.quote(str(DOPPLER))))
    exe.chmod(exe.stat().st_mode | stat.S_IXUSR)
    return exe, tmp_path / "commands.log"


def commands(log: Path, name: str) -> list[list[str]]:
    return [shlex.split(line) for line in log.read_text().splitlines()
            if line.split(" ", 1)[0] == name]


def last_value(args: list[str], flag: str) -> str | None:
    """What click sees for a repeated option: its last value."""
    values = [args[i + 1] for i, a in enumerate(args[:-1]) if a == flag]
    return values[-1] if values else None


# A domain wrapper whose preset tables set --steps: the real quadruped.sh's declarations (it
# only declares when sourced), then tables with a --steps of their own.
TABLES = """source {root}/stages/quadruped.sh
declare -gA DIFFUSION_FLAGS=([quadruped-office/small]="--steps 9000")
declare -gA CRITIC_FLAGS=([quadruped-office/small]="--steps 12000")
"""


def run_to_critic(tmp_path: Path, script: Path, *args: object) -> Path:
    """A stage script's pipeline for seed 0 with the fake doppler, up to train-critic (where
    the fake stops it): the log of the commands it ran (appended to across calls)."""
    exe, log = fake_doppler(tmp_path)
    env = {**os.environ, "DOPPLER": str(exe), "FAKE_LOG": str(log), "FAKE_STOP_AT_CRITIC": "1"}
    r = run(["bash", script, "--methods", "doppler", "--seeds", "0", "--video", "0", *args],
            env=env)
    assert r.code == 3 and "stage 'train-critic seed 0' failed (exit 3)" in r.err, r.err
    return log


def run_stage(tmp_path: Path, *extra: str) -> tuple[list[str], list[str]]:
    """The wrapper's pipeline, office at the small preset, up to train-critic: the
    train-diffusion and train-critic arguments."""
    wrapper = tmp_path / "wrapper.sh"
    wrapper.write_text(TABLES.format(root=ROOT) + 'pipeline_main "$@"\n')
    log = run_to_critic(tmp_path, wrapper, "--preset", "small", "--env", "quadruped-office",
                        "--out", tmp_path / "out", *extra)
    (diffusion,) = commands(log, "train-diffusion")
    (critic,) = commands(log, "train-critic")
    return diffusion, critic


def test_a_tables_steps_reach_the_training(tmp_path):
    diffusion, critic = run_stage(tmp_path)
    assert last_value(diffusion, "--steps") == "9000"
    assert last_value(critic, "--steps") == "12000"


def test_the_steps_flags_override_the_tables(tmp_path):
    diffusion, critic = run_stage(tmp_path, "--diffusion-steps", "40", "--critic-steps", "500")
    assert last_value(diffusion, "--steps") == "40"
    assert last_value(critic, "--steps") == "500"


def test_the_lr_schedule_reaches_both_trainers_only_when_asked(tmp_path):
    (tmp_path / "a").mkdir()
    (tmp_path / "b").mkdir()
    diffusion, critic = run_stage(tmp_path / "a")
    assert "--lr-schedule" not in diffusion and "--lr-schedule" not in critic
    diffusion, critic = run_stage(tmp_path / "b", "--lr-schedule", "cosine")
    assert last_value(diffusion, "--lr-schedule") == "cosine"
    assert last_value(critic, "--lr-schedule") == "cosine"


def test_cluster_train_job_passes_the_pipeline_flags(tmp_path):
    """train.sbatch for one seed (no SLURM: the array index given by hand) on a root whose
    quadruped.sh is the wrapper: a table's --steps is a default that DIFFUSION_STEPS /
    CRITIC_STEPS override (for the option model, the critic and Diffusion Policy's policy),
    and the long-horizon plan model gets PLAN_MODEL_FLAGS (the real table: --batch-size 64
    --steps 3000) after DIFFUSION_STEPS, as stages/lib/pipeline.sh passes them."""
    exe, log = fake_doppler(tmp_path)
    root = tmp_path / "root"
    (root / "stages").mkdir(parents=True)
    (root / "stages" / "cluster").symlink_to(ROOT / "stages" / "cluster")
    (root / "stages" / "quadruped.sh").write_text(TABLES.format(root=ROOT))
    for steps, want_d, want_c in (("", "9000", "12000"), ("700", "700", "700")):
        out = tmp_path / f"out{steps}"
        out.mkdir()
        cfg = out / "cluster.env"
        settings = {"DOPPLER_ROOT": root, "DOPPLER": exe, "DOMAIN": "quadruped",
                    "ENV": "quadruped-office", "PRESET": "small", "OUT": out, "SEEDS": "0",
                    "NEEDED": "diffusion critic plan policy", "DIFFUSION_STEPS": steps,
                    "CRITIC_STEPS": steps, "NPROC": "1", "DEVICE": "cpu", "THREADS": "1"}
        cfg.write_text("".join(f"{k}={shlex.quote(str(v))}\n" for k, v in settings.items()))
        env = {**os.environ, "CLUSTER_CONFIG": str(cfg), "DOPPLER_ROOT": str(root),
               "FAKE_LOG": str(log), "SLURM_ARRAY_TASK_ID": "0"}
        r = run(["bash", ROOT / "stages" / "cluster" / "train.sbatch"], env=env)
        assert r.code == 0, r.err
        option, plan, policy = commands(log, "train-diffusion")[-3:]
        assert last_value(option, "--steps") == want_d
        # Diffusion Policy's model shares DIFFUSION_FLAGS, and DIFFUSION_STEPS beats it too
        assert "--horizon" in policy and last_value(policy, "--steps") == want_d
        assert last_value(commands(log, "train-critic")[-1], "--steps") == want_c
        assert "--horizon" in plan and last_value(plan, "--steps") == "3000"
        assert last_value(plan, "--batch-size") == "64"


# The stage scripts' own tables: PushT's small preset trains the option model 30k steps
# and both mazes' and the office's small presets train the critic 12,000 steps
# (BENCHMARKS.md, "Which run chose each setting"); --diffusion-steps / --critic-steps
# still override them, and the other rooms and presets keep the subcommand's schedule.
OWN_TABLES = [
    ("pusht.sh", ["--preset", "small"], "train-diffusion", "30000"),
    ("pusht.sh", ["--preset", "small", "--diffusion-steps", "40"], "train-diffusion", "40"),
    ("pusht.sh", ["--preset", "tiny"], "train-diffusion", None),
    ("maze2d.sh", ["--preset", "small", "--env", "maze2d-medium"], "train-critic", "12000"),
    ("maze2d.sh", ["--preset", "small", "--env", "maze2d-medium", "--critic-steps", "40"],
     "train-critic", "40"),
    ("maze2d.sh", ["--preset", "small", "--env", "maze2d-large"], "train-critic", "12000"),
    ("maze2d.sh", ["--preset", "tiny", "--env", "maze2d-medium"], "train-critic", None),
    ("quadruped.sh", ["--preset", "small", "--env", "quadruped-office"], "train-critic", None),
    ("quadruped.sh", ["--preset", "small", "--env", "quadruped-lab"], "train-critic", None),
]


@pytest.mark.parametrize(("script", "args", "stage", "want"), OWN_TABLES)
def test_a_stage_scripts_own_table_sets_the_training_steps(tmp_path, script, args, stage,
                                                           want):
    log = run_to_critic(tmp_path, ROOT / "stages" / script, "--out", tmp_path / "out", *args)
    cmd = commands(log, stage)[-1]
    assert "--horizon" not in cmd  # the option model, not the plan model or the policy
    assert last_value(cmd, "--steps") == want


def maze_critic(tmp_path: Path, *extra: str, env: str = "maze2d-medium") -> list[str]:
    """train-critic's arguments of maze2d.sh's pipeline for ENV at the small preset."""
    log = run_to_critic(tmp_path, ROOT / "stages" / "maze2d.sh", "--preset", "small",
                        "--env", env, "--out", tmp_path / "out", *extra)
    (critic,) = commands(log, "train-critic")
    return critic


def test_the_maze_critic_reads_option_labels_unless_the_critic_flags_replace_the_table(
        tmp_path):
    (tmp_path / "a").mkdir()
    (tmp_path / "b").mkdir()
    table = maze_critic(tmp_path / "a")
    assert "--option-labels" in table and last_value(table, "--steps") == "12000"
    rows_only = maze_critic(tmp_path / "b", "--critic-flags", "--steps 12000")
    assert "--option-labels" not in rows_only and last_value(rows_only, "--steps") == "12000"


def test_the_large_maze_critic_is_chosen_the_same_way(tmp_path):
    critic = maze_critic(tmp_path, env="maze2d-large")
    assert "--option-labels" in critic and last_value(critic, "--steps") == "12000"


def test_critic_steps_still_override_the_critic_flags(tmp_path):
    critic = maze_critic(tmp_path, "--critic-flags", "--steps 12000", "--critic-steps", "30")
    assert last_value(critic, "--steps") == "30" and "--option-labels" not in critic


def dry_run_trainings(tmp_path: Path, script: str, *args: str) -> dict[str, list[str]]:
    """The training commands a stage script's --dry-run prints for seed 0 (run nothing), by
    the model file each writes (its -o: diffusion.pt, critic.pt, plan.pt, policy.pt, ...)."""
    r = run(["bash", ROOT / "stages" / script, "--seeds", "0", "--out", tmp_path / "out",
             "--dry-run", *args])
    assert r.code == 0, r.err
    trainings = {}
    for line in r.out.splitlines():
        cmd = shlex.split(line)
        if cmd[1].startswith("train-"):
            trainings[Path(last_value(cmd, "-o")).name] = cmd
    assert not (tmp_path / "out").exists()
    return trainings


def flags_after_seed(cmd: list[str]) -> list[str]:
    """The training's flags from the preset tables, the step counts and --option-model-flags:
    the words between --seed S and --resume (stages/lib/pipeline.sh's order)."""
    return cmd[cmd.index("--seed") + 2:cmd.index("--resume")]


# PushT at the small preset: its DIFFUSION_FLAGS table ("--steps 30000") is the option model's
# and Diffusion Policy's policy's; ltldog-s trains the long-horizon plan model.
PUSHT_SMALL = ("pusht.sh", "--preset", "small", "--methods", "doppler diffusion-policy ltldog-s")


def test_option_model_flags_replace_the_table_for_the_option_model_only(tmp_path):
    table = dry_run_trainings(tmp_path, *PUSHT_SMALL)
    given = dry_run_trainings(tmp_path, *PUSHT_SMALL, "--option-model-flags", "--inpaint position")
    assert set(given) == {"diffusion.pt", "critic.pt", "plan.pt", "policy.pt"}
    assert flags_after_seed(table["diffusion.pt"]) == ["--steps", "30000"]
    # replaced, not appended: the table's --steps is gone with it
    assert flags_after_seed(given["diffusion.pt"]) == ["--inpaint", "position"]
    for other in ("critic.pt", "plan.pt", "policy.pt"):
        assert given[other] == table[other], other
        assert "--inpaint" not in given[other], other
    assert last_value(given["policy.pt"], "--steps") == "30000"  # the policy keeps the table


def test_diffusion_steps_still_override_the_option_model_flags(tmp_path):
    option = dry_run_trainings(tmp_path, *PUSHT_SMALL, "--option-model-flags",
                               "--steps 500 --inpaint position", "--diffusion-steps", "40")
    assert flags_after_seed(option["diffusion.pt"]) == [
        "--steps", "500", "--inpaint", "position", "--steps", "40"]
    assert last_value(option["diffusion.pt"], "--steps") == "40"
    assert last_value(option["policy.pt"], "--steps") == "40"
    assert "--inpaint" not in option["policy.pt"]


def test_empty_option_model_flags_train_the_option_model_without_the_table(tmp_path):
    option = dry_run_trainings(tmp_path, *PUSHT_SMALL, "--option-model-flags", "")
    assert flags_after_seed(option["diffusion.pt"]) == []
    assert last_value(option["policy.pt"], "--steps") == "30000"


def test_option_model_flags_and_critic_flags_are_independent(tmp_path):
    both = dry_run_trainings(tmp_path, "maze2d.sh", "--preset", "small", "--env",
                             "maze2d-large", "--methods", "doppler diffuser",
                             "--option-model-flags", "--inpaint position",
                             "--critic-flags", "--steps 12000")
    assert flags_after_seed(both["diffusion.pt"]) == ["--inpaint", "position"]
    assert flags_after_seed(both["critic.pt"]) == ["--steps", "12000"]
    assert "--inpaint" not in both["plan.pt"] and "--cross-episodes" in both["plan.pt"]


@pytest.mark.parametrize(("room", "steps"), [("quadruped-lab", None),
                                             ("quadruped-office", None)])
def test_the_quadruped_critic_reads_option_labels_at_the_small_preset(tmp_path, room, steps):
    log = run_to_critic(tmp_path, ROOT / "stages" / "quadruped.sh", "--preset", "small",
                        "--env", room, "--out", tmp_path / "out")
    (critic,) = commands(log, "train-critic")
    assert "--option-labels" in critic and last_value(critic, "--steps") == steps


@pytest.mark.parametrize("preset", ["small", "paper"])
def test_the_pusht_critic_reads_labels_and_computes_its_reward(tmp_path, preset):
    trainings = dry_run_trainings(tmp_path, "pusht.sh", "--preset", preset, "--methods",
                                  "doppler")
    critic = trainings["critic.pt"]
    assert "--option-labels" in critic and "--known-reward" in critic
    assert last_value(critic, "--task-reward-weight") == "2.0"
