"""`doppler rollout [PLANS|-] -o RESULTS.zarr`: run plan records closed loop in the simulator.

Thin: flags -> ``planning.rollout_stage`` (reads and checks the plan stream, loads the models
its records name, runs the episodes with a resume store) -> the results dataset, one JSON
summary line per episode on stdout, a progress bar on stderr when it is a terminal, and
videos of the first episodes.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path
from typing import Any

import click

from doppler_cli.commands._options import force_option, parse_shard, shard_from_environment
from doppler_cli.commands._planning import EpisodeProgress, device_options
from doppler_cli.console import log
from doppler_cli.errors import InputError

VIDEO_FPS = 25  # maze2d runs at 100 Hz: a quarter of real time, slow enough to follow


def _parse_window(text: str | None) -> tuple[int, int] | None:
    if text is None:
        return None
    try:
        a, b = (int(v) for v in text.split(":"))
    except ValueError:
        raise InputError(f"--perturb-window: expected FIRST:LAST steps, got '{text}'") from None
    if not 1 <= a <= b:
        raise InputError(f"--perturb-window: need 1 <= FIRST <= LAST, got '{text}'")
    return (a, b)


class _Echo:
    """Summary lines on stdout; a reader that goes away (`| head`) stops the lines, not the
    rollout, whose artifact is the results file."""

    def __init__(self) -> None:
        self.open = True

    def __call__(self, line: str) -> None:
        if not self.open:
            return
        try:
            sys.stdout.write(line + "\n")
            sys.stdout.flush()
        except BrokenPipeError:
            self.open = False
            import os

            # Point stdout at /dev/null so the interpreter's final flush does not fail too.
            devnull = os.open(os.devnull, os.O_WRONLY)
            os.dup2(devnull, sys.stdout.fileno())
            os.close(devnull)
            log("rollout: stdout was closed; summary lines stop, the rollout goes on")


@click.command("rollout")
@click.argument("plans", nargs=-1, type=click.Path(dir_okay=False, allow_dash=True))
@click.option("-o", "--output", required=True, type=click.Path(dir_okay=True),
              help="Results dataset to write (.zarr, .zarr.zip, .h5); with --shard, a "
                   "directory that receives part-IIII-of-NNNN.zarr.")
@click.option("--perturb", is_flag=True,
              help="Kidnapped-robot test: carry the robot to another free pose at random "
                   "steps, often next to a region the current formula must avoid; the planner "
                   "replans at once. Seeded and recorded.")
@click.option("--perturb-count", type=click.IntRange(min=1), default=1, show_default=True,
              help="Perturbations per episode (with --perturb).")
@click.option("--perturb-near", type=click.FloatRange(0.0, 1.0), default=0.5,
              show_default=True,
              help="Probability that a perturbation lands next to a region the current "
                   "formula must avoid (else anywhere free).")
@click.option("--perturb-window", default=None, metavar="FIRST:LAST",
              help="Steps in which perturbations happen (default: 10 to half the env's "
                   "episode limit).")
@click.option("--control-noise", type=click.FloatRange(min=0.0), default=0.0,
              show_default=True,
              help="Std of Gaussian actuation noise added to every action (env units).")
@click.option("--video", "n_video", type=click.IntRange(min=0), default=0, show_default=True,
              help="Write the first N episodes as mp4 to OUTPUT.videos/ (schematic with the "
                   "regions coloured by the formula's progress, beside the simulator camera).")
@click.option("--shard", "shard_text", default=None, metavar="I/N",
              help="Run chunks I, I+N, I+2N, ... (of BATCH consecutive records) into "
                   "OUTPUT/part-IIII-of-NNNN.zarr: every episode gives the same result as "
                   "unsharded. Default from SLURM_ARRAY_TASK_ID/SLURM_ARRAY_TASK_COUNT.")
@click.option("--resume", is_flag=True,
              help="Skip the chunks of episodes an interrupted run of the same command "
                   "finished (same seed, same results).")
@click.option("--seed", type=int, default=None,
              help="Seed of the rollout's sampling, perturbations and noise (default: each "
                   "record's seed, i.e. plan's --seed).")
@click.option("--models", "models_dir", default=None,
              type=click.Path(file_okay=False, dir_okay=True),
              help="Read the models from this run folder instead of the paths in the records "
                   "(moved runs); their content hashes must still match.")
@click.option("--batch", type=click.IntRange(min=1), default=None,
              help="Episodes run together (default: the records' plan --batch).")
@device_options
@force_option
def rollout_command(plans: tuple[str, ...], output: str, perturb: bool, perturb_count: int,
                    perturb_near: float, perturb_window: str | None, control_noise: float,
                    n_video: int, shard_text: str | None, resume: bool, seed: int | None,
                    models_dir: str | None, batch: int | None, device: str,
                    threads: int | None, force: bool) -> None:
    """Run each plan record of PLANS (files, or '-' / nothing for stdin) closed loop in the
    simulator, replanning with the models the record names, and write rollout results.

    From the record's start the planner samples M options, picks the critic's best, tracks
    its states with the env's controller, progresses the formula on the labels of the states
    reached, replans every REPLAN_EVERY steps and at once after a perturbation, and stops at
    true, false or the step limit. OUTPUT holds the episodes in the dataset layout with the
    labels they were judged by and meta/task, formula, verdict, steps, replans,
    perturbations, seed (and the planning verdicts of the records, for `doppler report`).
    Prints one JSON line per episode.
    """
    from doppler_cli.artifacts import part_name
    from doppler_cli.artifacts.atomic import refuse_existing
    from doppler_cli.artifacts.dataset import backend_of, is_dataset_path
    from doppler_cli.artifacts.jsonl import dumps_record
    from doppler_cli.planning.checks import check_outputs
    from doppler_cli.planning.results import summary_line
    from doppler_cli.planning.rollout_stage import (
        RolloutSettings,
        perturb_config,
        prepare_rollout,
    )
    from doppler_cli.runtime import StopSignals, set_threads

    started = time.perf_counter()
    paths = list(plans) or ["-"]
    if paths.count("-") > 1:
        raise InputError("'-' (stdin) given more than once")
    shard = parse_shard(shard_text) if shard_text is not None else shard_from_environment()
    out = Path(output)
    if shard is not None:
        if is_dataset_path(out):
            raise InputError("with a shard, -o names a directory of parts; drop the dataset "
                             "suffix", path=str(out))
        if out.exists() and not out.is_dir():
            raise InputError("exists and is not a directory (shard parts go inside it)",
                             path=str(out))
        target = out / part_name(*shard, ".zarr")
        video_dir = out.with_name(out.name + ".videos") / Path(part_name(*shard, "")).name
    else:
        backend_of(out)  # an unknown suffix fails before any work
        target = out
        video_dir = out.with_name(out.name + ".videos")
    outputs = [target, video_dir] if n_video else [target]
    check_outputs(outputs, paths)
    refuse_existing(target, force)
    if n_video:
        refuse_existing(video_dir, force)
    settings = RolloutSettings(
        perturb=perturb_config(perturb_count, perturb_near, _parse_window(perturb_window))
        if perturb else None,
        control_noise=control_noise, seed=seed, models_dir=models_dir, batch=batch,
        shard=shard, resume=resume, device=device)
    settings.check()
    set_threads(threads)

    with prepare_rollout(paths, target, settings) as job:
        check_outputs(outputs, job.inputs)  # the models the records name, too
        resumed = job.open_store()
        if resumed:
            log(f"rollout: resuming, {resumed} chunk(s) already done in {job.store.dir}")
        echo = _Echo()
        setup = job.setup
        log(f"rollout: method {setup.method.name}, M = {setup.config.m}, replan every "
            f"{setup.config.replan_every}, limit {setup.config.max_steps} steps"
            + (f", perturb x{perturb_count}" if perturb else "")
            + (f", control noise {control_noise}" if control_noise else ""))
        with StopSignals() as stop, EpisodeProgress("rollout", job.total) as bar:
            results, records = job.run(
                on_result=lambda r, rec: echo(dumps_record(summary_line(r, rec))),
                on_episode=lambda r: bar(r.verdict), stop=stop)
        digest = job.write(results, records, force=force)
        env_id = job.stream.first.env
    n = len(results)
    sat = job.counts.get("satisfied", 0)
    log(f"rollout: {n} episodes, satisfaction {100 * sat / n:.1f}%, "
        f"{time.perf_counter() - started:.1f} s -> {target} ({digest[:19]})")
    if n_video:
        _videos(env_id, results[:n_video], records[:n_video], video_dir, force)


def _videos(env_id: str, results: list[Any], records: list[Any], directory: Path,
            force: bool) -> None:
    from doppler_cli.artifacts.atomic import atomic_output
    from doppler_cli.envs.registry import make
    from doppler_cli.evaluation.videos import write_episode_video

    env = make(env_id)
    try:
        with atomic_output(directory, force=force, is_dir=True) as tmp:
            for k, (res, rec) in enumerate(zip(results, records, strict=True)):
                write_episode_video(tmp / f"episode-{k:03d}.mp4", env, res.obs, res.sim_state,
                                    res.labels, res.perturbed, rec.formula, fps=VIDEO_FPS,
                                    title=f"{rec.task} start {rec.start_index}: "
                                          f"{res.verdict}")
    finally:
        env.close()
    log(f"rollout: {len(results)} video(s) -> {directory}")
