"""`doppler rollout [PLANS|-] -o RESULTS.zarr`: run plan records closed loop in the simulator.

Thin: read and check the plan records (lazily, so `plan | rollout` overlaps the two), load the
models they name, ``planning.rollout.run_rollout``, write the results dataset atomically, one
JSON summary line per episode on stdout, and videos of the first episodes.
"""

from __future__ import annotations

import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import click

from doppler_cli.commands._options import force_option, parse_shard, shard_from_environment
from doppler_cli.commands._planning import check_propositions, device_options, setup_torch
from doppler_cli.console import log
from doppler_cli.errors import InputError

VIDEO_FPS = 25  # maze2d runs at 100 Hz: a quarter of real time, slow enough to follow


def _records(paths: list[str]) -> Iterator[tuple[Any, str, int]]:
    """(record, file, line) of every record, validated, in stream order."""
    from doppler_cli.artifacts import read_jsonl
    from doppler_cli.planning.records import parse_record

    for path in paths:
        where = "<stdin>" if path == "-" else path
        for line, raw in read_jsonl(path, skip_provenance=True):
            yield parse_record(raw, where=where, line=line), where, line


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
    from doppler_cli.artifacts import make_provenance, part_name, write_dataset
    from doppler_cli.artifacts.atomic import check_not_input, refuse_existing
    from doppler_cli.artifacts.dataset import backend_of, is_dataset_path
    from doppler_cli.artifacts.jsonl import dumps_record
    from doppler_cli.envs.registry import make
    from doppler_cli.planning.perturb import PerturbConfig
    from doppler_cli.planning.results import (
        ChunkStore,
        perturbation_events,
        results_arrays,
        summary_line,
    )
    from doppler_cli.planning.rollout import (
        StopSignals,
        check_consistent,
        fingerprint,
        run_rollout,
        setup_from_record,
    )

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
    check_not_input(target, paths)
    refuse_existing(target, force)
    if n_video:
        refuse_existing(video_dir, force)
    perturb_cfg = PerturbConfig(count=perturb_count, near=perturb_near,
                                window=_parse_window(perturb_window)) if perturb else None
    dev = setup_torch(device, threads)

    stream = _records(paths)
    names = ", ".join("<stdin>" if p == "-" else p for p in paths)
    try:
        first, where, line = next(stream)
    except StopIteration:
        raise InputError("empty plan stream: no plan records", path=names) from None
    env = make(first.env)  # an unknown env id -> InputError listing the known ones
    props = env.region_spec.propositions
    env_spec = env.spec()
    bad = sorted({str(p) for p in _props_of(first.formula)} - set(props))
    if bad:
        raise InputError(f"formula uses {', '.join(bad)}, which env {first.env} lacks",
                         path=where, line=line)
    setup = setup_from_record(first, models_dir=models_dir, device=dev, batch=batch,
                              perturb=perturb_cfg, control_noise=control_noise,
                              episode_limit=env.max_episode_steps)
    check_propositions(props, setup.models)

    def all_records() -> Iterator[Any]:
        # A shard takes whole chunks (I, I+N, ... of BATCH consecutive records), so every
        # chunk holds the same episodes as in an unsharded run and gives the same results.
        batch_size = setup.config.batch
        n = 0
        for rec, w, ln in _chain(first, where, line, stream):
            if n:
                check_consistent(first, rec, w, ln)
                bad_props = sorted(_props_of(rec.formula) - set(props))
                if bad_props:
                    raise InputError(f"formula uses {', '.join(bad_props)}, which env "
                                     f"{first.env} lacks", path=w, line=ln)
            if shard is None or (n // batch_size) % shard[1] == shard[0]:
                yield rec
            n += 1
        if shard is not None and n <= shard[0] * batch_size:
            raise InputError(f"empty shard: the stream's {n} records make "
                             f"{-(-n // batch_size)} chunk(s) of {batch_size}, none for shard "
                             f"{shard[0]}/{shard[1]}", path=names)

    extra = {"control_noise": control_noise,
             "perturb": perturb_cfg.to_dict() if perturb_cfg else None, "batch": batch}
    store = ChunkStore(target, fingerprint(setup, seed=seed, shard=shard, extra=extra))
    resumed = store.open(resume)
    if resumed:
        log(f"rollout: resuming, {resumed} chunk(s) already done in {store.dir}")
    echo = _Echo()
    counts: dict[str, int] = {}

    def on_result(result: Any, record: Any) -> None:
        counts[result.verdict] = counts.get(result.verdict, 0) + 1
        echo(dumps_record(summary_line(result, record)))

    log(f"rollout: method {setup.method.name}, M = {setup.config.m}, replan every "
        f"{setup.config.replan_every}, limit {setup.config.max_steps} steps"
        + (f", perturb x{perturb_count}" if perturb_cfg else "")
        + (f", control noise {control_noise}" if control_noise else ""))
    try:
        with StopSignals() as stop:
            results, records = run_rollout(
                all_records(), setup, make_env=lambda: make(first.env), act_dim=env.act_dim,
                seed=seed, store=store, resumed_chunks=resumed, stop=stop,
                on_result=on_result)
    finally:
        env.close()

    arrays = results_arrays(results, records)
    seeds = sorted({int(s) for s in arrays["meta/seed"]})
    rollout_cfg = {"seed": seed, "seeds": seeds, "perturb": extra["perturb"],
                   "control_noise": control_noise, "shard": list(shard) if shard else None}
    attrs = {
        "env_id": first.env, "env_spec": env_spec, "propositions": props,
        "regions": env.region_spec.to_dict(), "method": setup.method.name,
        "settings": setup.settings, "planner": setup.config.to_dict(),
        "models": setup.models.files, "rollout": rollout_cfg,
        "perturbation_events": perturbation_events(results),
        "provenance": make_provenance(argv=None, seed=seed, config={
            "rollout": rollout_cfg, "planner": setup.config.to_dict(),
            "method": setup.method.name, "settings": setup.settings,
            "models": setup.models.files, "device": dev},
            inputs=[*paths, *[m["path"] for m in setup.models.files.values()]]),
    }
    digest = write_dataset(target, arrays, attrs, force=force)
    store.remove()
    n = len(results)
    sat = counts.get("satisfied", 0)
    log(f"rollout: {n} episodes, satisfaction {100 * sat / n:.1f}%, "
        f"{time.perf_counter() - started:.1f} s -> {target} ({digest[:19]})")
    if n_video:
        _videos(first.env, results[:n_video], records[:n_video], video_dir, force)


def _chain(first: Any, where: str, line: int, rest: Iterator[tuple[Any, str, int]]
           ) -> Iterator[tuple[Any, str, int]]:
    yield first, where, line
    yield from rest


def _props_of(formula: Any) -> set[str]:
    from doppler_cli.ltl import propositions_of

    return set(propositions_of(formula))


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
