"""`doppler plan`: LTL tasks -> the plan stream (one JSON record per (task, start)).

Thin: flags -> ``planning.plan_stage`` (checks the input, builds the seeded episodes, plans
them in planning mode: options chained on the model's own predicted states, no simulator)
-> JSON lines on stdout or ``-o``, with a progress bar on stderr when it is a terminal.
"""

from __future__ import annotations

import sys
import time
from collections.abc import Iterator
from typing import Any

import click

from doppler_cli.commands._options import force_option, seed_option, state
from doppler_cli.commands._planning import EpisodeProgress, device_options
from doppler_cli.commands._tasks import resolve_task_file
from doppler_cli.console import log
from doppler_cli.errors import InputError
from doppler_cli.planning.baselines.diffuser import OPEN_LOOP_STEPS
from doppler_cli.planning.methods import method_names
from doppler_cli.planning.plan_stage import (
    DEFAULT_PRECISION,
    DEFAULT_STARTS,
    PLAN_MODES,
    PRECISIONS,
)


def _task_files(ltl_files: tuple[str, ...]) -> list[str]:
    if ltl_files:
        if list(ltl_files).count("-") > 1:
            raise InputError("--ltl-file - (stdin) given more than once")
        return list(ltl_files)
    if sys.stdin is None or sys.stdin.isatty():
        raise click.UsageError("give --ltl-file TASKS (or pipe formulas on stdin)")
    return ["-"]


def _quiet_stdout() -> None:
    import os

    devnull = os.open(os.devnull, os.O_WRONLY)
    os.dup2(devnull, sys.stdout.fileno())
    os.close(devnull)


@click.command("plan")
@click.option("--ltl-file", "ltl_files", multiple=True, type=click.Path(dir_okay=False,
              allow_dash=True),
              help="Task file (one LTL formula per line; '-' for stdin; or a shipped set's "
                   "name, see `doppler tasks`). Repeatable: the "
                   "records of all files go to one stream. Default: formulas on stdin.")
@click.option("--env", "env_id", required=True,
              help="Env id (maze2d-medium, maze2d-large, ...); the models must be for it.")
@click.option("--models", "models_dir", required=True,
              type=click.Path(file_okay=False, dir_okay=True),
              help="Run folder holding the models the method needs: diffusion.pt and "
                   "critic.pt (doppler, doppler-iid, q-guidance), plan.pt (diffuser, "
                   "ltldog-s; the long-horizon train-diffusion output), plan.pt and "
                   "regressor.pt (ltldog-r), policy.pt (diffusion-policy).")
@click.option("--method", type=click.Choice(method_names()), default="doppler",
              show_default=True,
              help="Planning method: doppler (diversity-guided options, argmax Q), "
                   "doppler-iid (i.i.d. options, the 'w.o. diversity' ablation), q-guidance "
                   "(options guided by grad Q), diffuser (one unguided long-horizon plan, "
                   "open loop), ltldog-s (long plan guided by a smooth LTL score), ltldog-r "
                   "(long plan guided by a satisfaction regressor), diffusion-policy "
                   "(imitation action chunks, no LTL).")
@click.option("--mode", type=click.Choice(list(PLAN_MODES)), default="planning",
              show_default=True,
              help="planning: chain options on the model's own predicted end states, no "
                   "simulator (the paper's 'planning' column). One value because the other "
                   "mode, the closed loop in the simulator, is its own stage, `doppler "
                   "rollout`; the flag stays so scripts that pass it keep working, and the "
                   "records name their mode.")
@click.option("--starts", type=click.IntRange(min=1), default=DEFAULT_STARTS, show_default=True,
              help="Seeded start states per task, the same for every method and --seed.")
@click.option("--starts-seed", type=int, default=0, show_default=True,
              help="Seed of the start states (independent of --seed, so methods and model "
                   "seeds are compared from the same starts).")
@click.option("--tasks", "n_tasks", type=click.IntRange(min=1), default=None,
              help="Use only the first N tasks of each task file (quick runs).")
@click.option("--split", default=None,
              help="Task split recorded for the report (default: 'train'/'test' from a task "
                   "file named *-train.txt / *-test.txt, else 'all').")
@click.option("-m", "--samples", "m", type=click.IntRange(min=1), default=4, show_default=True,
              help="M, options sampled per decision (the paper deploys M = 4).")
@click.option("--zeta", type=float, default=1.0, show_default=True,
              help="Diversity guidance scale zeta of Algorithm 2 (doppler only), >= 0 "
                   "(0: no diversity guidance).")
@click.option("--critic-value", type=click.Choice(["q1", "min", "mean"]), default="q1",
              show_default=True,
              help="Which value of the twin critic ranks the M options (doppler, "
                   "doppler-iid): q1 (Algorithm 1's argmax Q1), min (min(Q1, Q2), the "
                   "clipped double-Q value) or mean. Recorded in the plan records.")
@click.option("--option-select", type=click.Choice(["critic", "progress"]), default="critic",
              show_default=True,
              help="How the executed option is chosen among the M (doppler, doppler-iid, "
                   "q-guidance): critic (Algorithm 1's argmax Q) or progress (first by what "
                   "the option's own imagined labels do to the formula -- satisfied, "
                   "progressed (fewer labelled steps left to satisfy it), unchanged, "
                   "regressed (more), violated -- then by Q). Recorded in the plan "
                   "records, so rollout uses it too.")
@click.option("--open-loop-steps", type=click.Choice(list(OPEN_LOOP_STEPS)), default="plan",
              show_default=True,
              help="How long an open-loop baseline (diffuser, ltldog-s, ltldog-r) executes its "
                   "one plan in the simulator: plan (until its rows run out) or limit (the "
                   "LTLDoG / Diffuser reference's protocol: tracked for the env's episode "
                   "limit, holding the last waypoint at rest after the plan's end; the "
                   "formula is judged on everything executed). Planning mode judges the plan "
                   "as sampled either way. Recorded in the plan records, so rollout uses it.")
@click.option("--guide-scale", type=float, default=None,
              help="The LTL guidance scale of ltldog-s (its posterior step's scale on the "
                   "DTL score's gradient; default 10, the reference's) or ltldog-r (its "
                   "regressor gradient's; default 50), >= 0. The reference's value was set "
                   "for its own score's units; another is a tuned setting with its own report "
                   "row (ltldog-s (scale=...)). Recorded in the plan records.")
@click.option("--precision", type=click.Choice(list(PRECISIONS)), default=DEFAULT_PRECISION,
              show_default=True,
              help="Floating-point precision of the diffusion model's denoiser calls while "
                   "sampling: float32 (the exact path) or bfloat16 (torch.autocast on the "
                   "device; the sample, noise, schedule, guidance objective and critic stay "
                   "float32). bfloat16 CHANGES THE FLOATING-POINT RESULTS (options, and so "
                   "verdicts): a run with it is a variant whose satisfaction must be validated "
                   "against float32 before it stands in for it. Recorded in the plan records, "
                   "so rollout replans with it too. On a CPU it is faster only for large "
                   "batches and slower for one decision (docs/experiments/speed.md).")
@click.option("--sampling-steps", type=int, default=None,
              help="Reverse diffusion steps per sample, K with 1 <= K <= T of the loaded "
                   "model (default: all T). K < T runs the respaced sampler of Nichol & "
                   "Dhariwal's Improved DDPM on the same trained model: K evenly spaced steps "
                   "of the T (always the first and last; K = 1 the last alone), the posterior "
                   "jumping between them, the network called at the original steps; guidance "
                   "stays off for the last off_last (2 by default) of the K steps, so K <= 2 "
                   "samples unguided. "
                   "Faster, and it CHANGES THE "
                   "SAMPLES (options, and so verdicts): a run with it is a variant with its own "
                   "report row, never the default. Applies to every method's sampler (the "
                   "baselines' plan and policy models too). Recorded in the plan records when "
                   "K < T, so rollout replans with it too.")
@click.option("--replan-every", type=click.IntRange(min=1), default=None,
              help="Replan after this many executed steps (default: k, the whole option).")
@click.option("--max-options", type=click.IntRange(min=1), default=None,
              help="Step limit in options: the episode stops after MAX_OPTIONS x REPLAN_EVERY "
                   "steps (default: the env's budget: 50 options; 100 for the quadruped rooms, "
                   "whose routes are longer; PushT's is 300 steps). A limit above the env's "
                   "is recorded as the setting max_steps: its report row has its own label.")
@click.option("--max-steps", type=click.IntRange(min=1), default=None,
              help="Step limit in steps (overrides --max-options; default: the env's step "
                   "budget where it has one, PushT 300, else --max-options; above it, recorded "
                   "as max_steps, like --max-options).")
@click.option("--episode-limit", type=click.IntRange(min=1), default=None,
              help="Second verdict at this many steps (default: the env's D4RL episode "
                   "limit, 600 for maze2d-medium, 800 for maze2d-large).")
@click.option("--batch", type=click.IntRange(min=1), default=64, show_default=True,
              help="Episodes planned together: one sampler call and one critic call per "
                   "step for all of them. Each episode draws its noise from its own "
                   "generator, so --batch changes speed, not the random draws; batched "
                   "network kernels round differently at another batch size, so keep --batch "
                   "(and the task set) for byte-identical output.")
@device_options
@seed_option
@click.option("-o", "--output", default="-", show_default=True,
              type=click.Path(dir_okay=False, allow_dash=True),
              help="Plan stream to write (JSON lines; '-' for stdout).")
@force_option
def plan_command(ltl_files: tuple[str, ...], env_id: str, models_dir: str, method: str,
                 mode: str, starts: int, starts_seed: int, n_tasks: int | None,
                 split: str | None, m: int, zeta: float, critic_value: str,
                 option_select: str, open_loop_steps: str, guide_scale: float | None,
                 precision: str,
                 sampling_steps: int | None, replan_every: int | None,
                 max_options: int | None, max_steps: int | None, episode_limit: int | None,
                 batch: int, device: str, threads: int | None, seed: int | None, output: str,
                 force: bool) -> None:
    """Plan every task of the task files from seeded start states and write the plan stream.

    At (s, φ) the method samples M options from the diffusion model (one batched call for all
    episodes), scores them with the critic Q(s, φ, o), executes the best one on the model's
    own predicted states, progresses φ on their labels and replans every REPLAN_EVERY steps,
    until φ is true or false or the step limit (open formulas are judged with finite-trace
    semantics). One record per (task, start): task, formula, env, start sim state, seed,
    method, models (paths and content hashes), the imagined states/actions/labels, verdict
    and steps (schema in doppler_cli/planning/records.py). Pipe it into `doppler rollout`.
    """
    from doppler_cli.artifacts import provenance_record, write_jsonl
    from doppler_cli.artifacts.atomic import refuse_existing
    from doppler_cli.planning.checks import check_outputs
    from doppler_cli.planning.plan_stage import PlanSettings, model_paths, prepare_plan
    from doppler_cli.runtime import set_threads

    started = time.perf_counter()
    files = [resolve_task_file(f) for f in _task_files(ltl_files)]  # names -> files
    if output != "-":
        check_outputs([output], [*files, *model_paths(models_dir, method)])
        refuse_existing(output, force)  # before any work
    settings = PlanSettings(
        method=method, mode=mode, starts=starts, starts_seed=starts_seed, tasks=n_tasks,
        split=split, m=m, zeta=zeta, critic_value=critic_value, option_select=option_select,
        open_loop_steps=open_loop_steps, guide_scale=guide_scale,
        replan_every=replan_every, max_options=max_options, max_steps=max_steps,
        episode_limit=episode_limit, batch=batch, seed=state().resolve_seed(seed),
        device=device, precision=precision, sampling_steps=sampling_steps)
    settings.check()
    set_threads(threads)
    job = prepare_plan(files, env_id, models_dir, settings)
    log(f"plan: {job.total} episodes ({job.n_tasks} tasks x {starts} starts), method "
        f"{method}, M = {m}, k = {job.k}, replan every {job.config.replan_every}, limit "
        f"{job.config.max_steps} steps")

    try:
        with EpisodeProgress("plan", job.total) as bar:
            def records() -> Iterator[dict[str, Any]]:
                for record in job.records():
                    bar(record["verdict"])
                    yield record

            n = write_jsonl(output, records(), first=provenance_record(job.provenance),
                            force=force)
    except BrokenPipeError:
        # `plan | head`: the reader has what it wanted. Stop quietly (click would turn the
        # EPIPE into a silent exit 1); stdout goes to /dev/null so the final flush is quiet.
        _quiet_stdout()
        return
    finally:
        job.close()
    seconds = time.perf_counter() - started
    satisfied = job.counts["satisfied"]
    rate = satisfied / n if n else 0.0
    log(f"plan: {n} records, planning satisfaction {100 * rate:.1f}% in {seconds:.1f} s"
        + (f" -> {output}" if output != "-" else ""))
    if output != "-":
        from doppler_cli.artifacts.jsonl import dumps_record

        click.echo(dumps_record({"output": output, "records": n, "satisfied": satisfied,
                                 "satisfaction": round(rate, 4), "seconds": round(seconds, 2)}))
