"""`doppler plan`: LTL tasks -> the plan stream (one JSON record per (task, start)).

Thin: tasks and env -> seeded starts -> ``planning.planner.run_episodes`` in planning mode
(options chained on the model's own predicted states, no simulator) -> ``planning.records``
-> JSON lines on stdout or ``-o``.
"""

from __future__ import annotations

import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import click

from doppler_cli.artifacts import make_provenance, provenance_record, write_jsonl
from doppler_cli.commands._options import force_option, seed_option, state
from doppler_cli.commands._planning import check_propositions, device_options, setup_torch
from doppler_cli.commands._tasks import load_tasks
from doppler_cli.console import log
from doppler_cli.errors import InputError
from doppler_cli.planning.methods import method_names

DEFAULT_STARTS = 10  # DESIGN §7: 10 seeded starts per task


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


def _stem(path: str) -> str:
    if path == "-":
        return "stdin"
    name = Path(path).name
    return name[:-4] if name.endswith(".txt") else Path(name).stem


@click.command("plan")
@click.option("--ltl-file", "ltl_files", multiple=True, type=click.Path(dir_okay=False,
              allow_dash=True),
              help="Task file (one LTL formula per line; '-' for stdin). Repeatable: the "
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
@click.option("--mode", type=click.Choice(["planning"]), default="planning", show_default=True,
              help="planning: chain options on the model's own predicted end states, no "
                   "simulator (the paper's 'planning' column). `doppler rollout` runs the "
                   "closed loop in the simulator.")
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
              help="Diversity guidance scale zeta of Algorithm 2 (doppler only).")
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
@click.option("--replan-every", type=click.IntRange(min=1), default=None,
              help="Replan after this many executed steps (default: k, the whole option).")
@click.option("--max-options", type=click.IntRange(min=1), default=None,
              help="Step limit in options: the episode stops after MAX_OPTIONS x REPLAN_EVERY "
                   "steps (default: the env's budget: 50 options; 100 for the quadruped rooms, "
                   "whose routes are longer; PushT's is 600 steps).")
@click.option("--max-steps", type=click.IntRange(min=1), default=None,
              help="Step limit in steps (overrides --max-options; default: the env's step "
                   "budget where it has one, PushT 600, else --max-options).")
@click.option("--episode-limit", type=click.IntRange(min=1), default=None,
              help="Second verdict at this many steps (default: the env's D4RL episode "
                   "limit, 600 for maze2d-medium, 800 for maze2d-large).")
@click.option("--batch", type=click.IntRange(min=1), default=64, show_default=True,
              help="Episodes planned together: one sampler call and one critic call per "
                   "step for all of them. Each episode draws its noise from its own "
                   "generator, so --batch changes speed, not results.")
@device_options
@seed_option
@click.option("-o", "--output", default="-", show_default=True,
              type=click.Path(dir_okay=False, allow_dash=True),
              help="Plan stream to write (JSON lines; '-' for stdout).")
@force_option
def plan_command(ltl_files: tuple[str, ...], env_id: str, models_dir: str, method: str,
                 mode: str, starts: int, starts_seed: int, n_tasks: int | None,
                 split: str | None, m: int, zeta: float, critic_value: str,
                 option_select: str, replan_every: int | None,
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
    from doppler_cli.artifacts.atomic import check_not_input, refuse_existing
    from doppler_cli.envs.registry import make
    from doppler_cli.planning.methods import OptionMethod, get_method, load_models
    from doppler_cli.planning.planner import EpisodeSpec, PlannerConfig, run_episodes
    from doppler_cli.planning.records import plan_record, split_of
    from doppler_cli.planning.starts import start_state

    started = time.perf_counter()
    files = _task_files(ltl_files)
    if output != "-":
        check_not_input(output, files)
        refuse_existing(output, force)  # before any work
    seed_value = state().resolve_seed(seed)
    env = make(env_id)  # unknown env -> InputError listing the known ones
    props = env.region_spec.propositions
    tasks_by_file = []
    for path in files:
        tasks = load_tasks(path, props)  # a proposition the env lacks -> file:line:col
        tasks_by_file.append((path, tasks[:n_tasks] if n_tasks else tasks))
    dev = setup_torch(device, threads)
    meth = get_method(method)
    if critic_value != "q1" and not isinstance(meth, OptionMethod):
        raise InputError(f"--critic-value {critic_value}: method '{method}' does not rank "
                         "options by the critic (doppler and doppler-iid do)")
    if option_select != "critic" and not isinstance(meth, OptionMethod):
        raise InputError(f"--option-select {option_select}: method '{method}' does not "
                         "choose among options (doppler, doppler-iid and q-guidance do)")
    models = load_models(models_dir, meth.requires, env_id=env_id, device=dev)
    check_propositions(props, models)
    k = meth.horizon(models) - 1
    try:
        config = PlannerConfig(m=m, zeta=zeta, replan_every=replan_every,
                               max_options=max_options, max_steps=max_steps,
                               episode_limit=episode_limit, batch=batch
                               ).resolve(k, env.max_episode_steps, meth.open_loop,
                                         option_budget=env.option_budget,
                                         step_budget=env.step_budget)
    except ValueError as exc:
        raise InputError(str(exc)) from None
    settings = meth.settings(m, zeta)
    if critic_value != "q1":  # absent = q1, so default records are those of earlier versions
        settings["value"] = critic_value
    if option_select != "critic":  # likewise absent = critic
        settings["select"] = option_select

    specs: list[EpisodeSpec] = []
    meta: dict[str, tuple[str, int]] = {}
    for path, tasks in tasks_by_file:
        stem = _stem(path)
        task_split = split or split_of(stem)
        for task in tasks:
            task_id = f"{stem}:{task.line}"
            for j in range(starts):
                key = f"{task_id}#{j}"
                if key in meta:
                    raise InputError(f"task {task_id} appears twice (the same file given "
                                     "twice?)", path=path)
                meta[key] = (task_split, j)
                specs.append(EpisodeSpec(key=key, task=task_id, formula=task.formula,
                                         start=start_state(env, task.formula, j, starts_seed),
                                         seed=seed_value, settings=settings))
    planner = {k_: v for k_, v in config.to_dict().items()
               if k_ not in ("perturb", "control_noise")}
    planner["starts_seed"] = starts_seed
    run_config = {"env": env_id, "method": method, "mode": mode, "settings": settings,
                  "planner": planner, "starts": starts, "tasks": n_tasks, "split": split,
                  "models": models.files, "device": dev}
    provenance = make_provenance(argv=None, seed=seed_value, config=run_config,
                                 inputs=[*files, *[f["path"] for f in models.files.values()]])
    log(f"plan: {len(specs)} episodes ({sum(len(t) for _, t in tasks_by_file)} tasks x "
        f"{starts} starts), method {method}, M = {m}, k = {k}, replan every "
        f"{config.replan_every}, limit {config.max_steps} steps")
    counts = {"satisfied": 0, "violated": 0}

    def records() -> Iterator[dict[str, Any]]:
        for result in run_episodes(specs, method=meth, models=models, config=config,
                                   mode="planning", make_env=lambda: make(env_id),
                                   act_dim=env.act_dim):
            task_split, j = meta[result.spec.key]
            counts[result.verdict] = counts.get(result.verdict, 0) + 1
            yield plan_record(result, env_id=env_id, method=method, models=models.files,
                              planner=planner, split=task_split, start_index=j,
                              propositions=props, mode=mode)

    try:
        n = write_jsonl(output, records(), first=provenance_record(provenance), force=force)
    except BrokenPipeError:
        # `plan | head`: the reader has what it wanted. Stop quietly (click would turn the
        # EPIPE into a silent exit 1); stdout goes to /dev/null so the final flush is quiet.
        _quiet_stdout()
        return
    finally:
        env.close()
    seconds = time.perf_counter() - started
    rate = counts["satisfied"] / n if n else 0.0
    log(f"plan: {n} records, planning satisfaction {100 * rate:.1f}% in {seconds:.1f} s"
        + (f" -> {output}" if output != "-" else ""))
    if output != "-":
        from doppler_cli.artifacts.jsonl import dumps_record

        click.echo(dumps_record({"output": output, "records": n, "satisfied": counts["satisfied"],
                                 "satisfaction": round(rate, 4), "seconds": round(seconds, 2)}))
