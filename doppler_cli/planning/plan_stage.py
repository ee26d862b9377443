"""The plan stage as a library: task files, an env and a run folder -> plan records.

What ``doppler plan`` runs, callable without click::

    from doppler_cli.planning.plan_stage import PlanSettings, plan_tasks

    for record in plan_tasks(["tasks-test.txt"], "maze2d-medium", "runs/x/seed-0",
                             PlanSettings(starts=2, seed=0)):
        print(record["task"], record["verdict"])

:func:`prepare_plan` checks everything (flags, task files, models, planner limits) and builds
the episodes before any is planned, so bad input fails with an InputError and nothing done;
:meth:`PlanJob.records` then plans them (``planning.planner.run_episodes`` in planning mode:
options chained on the model's own predicted states, no simulator) and yields one record per
(task, start) in the schema of :mod:`.records`.
"""

from __future__ import annotations

import os
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from doppler_cli.artifacts.task_files import load_tasks
from doppler_cli.errors import InputError

from .checks import check_finite, check_propositions, check_seed

if TYPE_CHECKING:
    from .methods import Models

__all__ = ["DEFAULT_PRECISION", "DEFAULT_STARTS", "PLAN_MODES", "PRECISIONS", "SAMPLED_ROLES",
           "PlanJob", "PlanSettings", "model_paths", "plan_tasks", "prepare_plan",
           "sampling_steps_setting", "task_stem"]

DEFAULT_STARTS = 10  # DESIGN §7.1: 10 seeded starts per task
# The plan stage has one mode: options chained on the model's own predicted states (the
# paper's "planning" column). The closed loop in the simulator is the rollout stage.
PLAN_MODES = ("planning",)
# The sampler's denoiser precisions (plan --precision), as models.sampling.PRECISIONS names
# them (repeated here so the CLI's choices need no torch import): float32 is the exact path,
# bfloat16 a floating-point variant to be validated.
PRECISIONS = ("float32", "bfloat16")
DEFAULT_PRECISION = "float32"
# The model roles the methods draw from with models.sampling.sample (the option model, the
# baselines' long-horizon plan model, the policy's chunk model): plan --sampling-steps K
# respaces all of them, so K must fit each one's diffusion steps.
SAMPLED_ROLES = ("diffusion", "plan", "policy")


def sampling_steps_setting(k: int | None, models: Models, *,
                           flag: str = "--sampling-steps") -> int | None:
    """The ``sampling_steps`` setting to record for ``k`` with these models: None when ``k``
    is None or all T steps of every diffusion model the method samples from
    (:data:`SAMPLED_ROLES`; the default path, bit for bit, so recorded as absent), else ``k``.
    InputError naming ``flag`` unless 1 <= k <= T of each (the sampler's own check,
    ``models.sampling.check_sampling_steps``, raises ValueError and knows one model)."""
    if k is None:
        return None
    if isinstance(k, bool) or not isinstance(k, int) or k < 1:
        raise InputError(f"{flag} {k!r}: expected an integer >= 1")
    fewer = False
    for role in SAMPLED_ROLES:
        if role in models:
            t = models[role].model.n_steps
            if k > t:
                raise InputError(f"{flag} {k}: the {role} model has {t} diffusion steps "
                                 f"(give 1..{t})", path=str(models[role].path))
            fewer = fewer or k < t
    return k if fewer else None


def critic_variant_settings(models: Models) -> dict[str, Any]:
    """The settings entries that name a critic trained with a non-default option
    (``train-critic --option-labels``, ``--clip-target`` and ``--known-reward``), so a report
    never pools its episodes with those of the default critic: ``critic_inputs: labels`` when
    the critic reads the options' labels (``labels+next`` when H also reads the formula the
    option leaves, ``--next-formula``), ``critic_target: clipped`` when its Bellman targets
    were clipped, ``critic_reward: known`` when its option reward is computed; ``{}`` for a
    default critic or a method without one (records as before)."""
    if "critic" not in models:
        return {}
    critic = models["critic"]
    out: dict[str, Any] = {}
    if critic.config.option_labels is not None:
        out["critic_inputs"] = "labels+next" if critic.config.next_formula else "labels"
    if critic.training.get("target_clip") is not None:
        out["critic_target"] = "clipped"
    if critic.config.known_reward is not None:
        out["critic_reward"] = "known"
    return out


def option_model_variant_settings(models: Models) -> dict[str, Any]:
    """The settings entry that names an option model trained with a non-default start
    conditioning (``train-diffusion --inpaint position``: the official code's, which fixes the
    start position and leaves the velocity to the model), so a report never pools its episodes
    with those of the default model (the full start obs inpainted): ``inpaint: position``;
    ``{}`` for the default or a method without an option model (records as before)."""
    if "diffusion" not in models:
        return {}
    inpaint = models["diffusion"].model.config.inpaint
    return {} if inpaint == "obs" else {"inpaint": inpaint}


def regressor_variant_settings(models: Models) -> dict[str, Any]:
    """The settings entry that names a satisfaction regressor trained on another target than
    the default classifier (``train-regressor --target value``: LTLDoG-R as its reference
    builds it, a regression of the continuous satisfaction value, guided by its value with the
    early stop), so a report never pools its episodes with the classifier's: ``regressor:
    value``; ``{}`` for the classifier or a method without a regressor (records as before)."""
    if "regressor" not in models:
        return {}
    target = models["regressor"].model.config.target
    return {} if target == "classifier" else {"regressor": target}


def step_limit_setting(max_steps: int, default_steps: int) -> dict[str, Any]:
    """The settings entry that names a step limit longer than the env's own (``plan
    --max-steps`` / ``--max-options`` above what the planner resolves without them): more
    time is another episode budget, so its rows are an extra row with their own label
    (``max_steps``), never pooled with or printed beside the default budget's. A shorter
    limit (a quick check) only handicaps the method and is recorded as absent, like the
    default."""
    return {"max_steps": int(max_steps)} if max_steps > default_steps else {}


@dataclass(frozen=True)
class PlanSettings:
    """What ``doppler plan``'s flags set (the same names, the same defaults)."""

    method: str = "doppler"
    mode: str = "planning"
    starts: int = DEFAULT_STARTS
    starts_seed: int = 0
    tasks: int | None = None
    split: str | None = None
    m: int = 4
    zeta: float = 1.0
    critic_value: str = "q1"
    option_select: str = "critic"
    open_loop_steps: str = "plan"
    guide_scale: float | None = None  # None: the method's own (ltldog-s 10, ltldog-r 50)
    replan_every: int | None = None
    max_options: int | None = None
    max_steps: int | None = None
    episode_limit: int | None = None
    batch: int = 64
    seed: int = 0
    device: str = "cpu"
    precision: str = DEFAULT_PRECISION
    sampling_steps: int | None = None  # None: all T steps of the model (the exact path)

    def check(self) -> None:
        """The numbers a flag may take (InputError naming the flag)."""
        if self.mode not in PLAN_MODES:
            raise InputError(f"--mode {self.mode}: the plan stage has one mode, planning "
                             "(`doppler rollout` runs the closed loop)")
        check_finite("--zeta", self.zeta, low=0.0)  # a diversity weight: 0 = none
        if self.guide_scale is not None:
            check_finite("--guide-scale", self.guide_scale, low=0.0)
        check_seed("--seed", self.seed)
        if self.precision not in PRECISIONS:
            raise InputError(f"--precision {self.precision}: expected one of "
                             f"{', '.join(PRECISIONS)}")
        check_seed("--starts-seed", self.starts_seed)
        for name, value in (("--starts", self.starts), ("--samples", self.m),
                            ("--batch", self.batch), ("--tasks", self.tasks),
                            ("--replan-every", self.replan_every),
                            ("--max-options", self.max_options),
                            ("--max-steps", self.max_steps),
                            ("--episode-limit", self.episode_limit),
                            ("--sampling-steps", self.sampling_steps)):
            if value is not None and int(value) < 1:
                raise InputError(f"{name} must be >= 1, got {value}")


def task_stem(path: str) -> str:
    """The task-id prefix of a task file: its name without ``.txt`` (``stdin`` for ``-``)."""
    if path == "-":
        return "stdin"
    name = Path(path).name
    return name[:-4] if name.endswith(".txt") else Path(name).stem


def model_paths(models_dir: str | os.PathLike[str], method: str) -> list[Path]:
    """The model files ``method`` reads from the run folder (inputs an output must not be)."""
    from .methods import MODEL_ROLES, get_method

    return [Path(models_dir) / MODEL_ROLES[r].filename for r in get_method(method).requires
            if r in MODEL_ROLES]


@dataclass
class PlanJob:
    """Checked episodes, ready to plan. ``counts`` tallies the verdicts of the records
    yielded so far; close the job (or use it as a context manager) to free its env."""

    env_id: str
    env: Any
    method_name: str
    method: Any
    models: Any
    config: Any
    settings: dict[str, Any]
    planner: dict[str, Any]
    specs: list[Any]
    meta: dict[str, tuple[str, int]]
    n_tasks: int
    mode: str
    provenance: dict[str, Any]
    counts: dict[str, int] = field(default_factory=lambda: {"satisfied": 0, "violated": 0})

    @property
    def total(self) -> int:
        """Episodes to plan: tasks x starts."""
        return len(self.specs)

    @property
    def k(self) -> int:
        """Steps per option (the method's horizon - 1)."""
        return int(self.method.horizon(self.models)) - 1

    def records(self) -> Iterator[dict[str, Any]]:
        """Plan every episode; one plan record per (task, start), in task-file order."""
        from doppler_cli.envs.registry import make

        from .planner import run_episodes
        from .records import plan_record

        props = self.env.region_spec.propositions
        for result in run_episodes(self.specs, method=self.method, models=self.models,
                                   config=self.config, mode="planning",
                                   make_env=lambda: make(self.env_id),
                                   act_dim=self.env.act_dim):
            task_split, j = self.meta[result.spec.key]
            self.counts[result.verdict] = self.counts.get(result.verdict, 0) + 1
            yield plan_record(result, env_id=self.env_id, method=self.method_name,
                              models=self.models.files, planner=self.planner,
                              split=task_split, start_index=j, propositions=props,
                              mode=self.mode)

    def close(self) -> None:
        self.env.close()

    def __enter__(self) -> PlanJob:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def prepare_plan(task_files: Sequence[str], env_id: str, models_dir: str | os.PathLike[str],
                 settings: PlanSettings = PlanSettings()) -> PlanJob:
    """Check the input and build the episodes of every task of ``task_files`` ('-': stdin)
    from ``settings.starts`` seeded starts each; InputError (nothing planned) on bad input.
    ``settings.device``: cpu, cuda or auto (torch's threads are the caller's to set)."""
    from doppler_cli.artifacts import make_provenance
    from doppler_cli.envs.registry import make
    from doppler_cli.runtime import resolve_device

    from .baselines.diffuser import open_loop_steps_setting
    from .methods import OptionMethod, get_method, load_models
    from .planner import EpisodeSpec, PlannerConfig
    from .records import split_of
    from .starts import start_state

    s = settings
    s.check()
    files = list(task_files)
    if files.count("-") > 1:
        raise InputError("--ltl-file - (stdin) given more than once")
    env = make(env_id)  # unknown env -> InputError listing the known ones
    try:
        props = env.region_spec.propositions
        tasks_by_file = []
        for path in files:
            tasks = load_tasks(path, props)  # a proposition the env lacks -> file:line:col
            tasks_by_file.append((path, tasks[:s.tasks] if s.tasks else tasks))
        dev = resolve_device(s.device).type
        meth = get_method(s.method)
        if s.critic_value != "q1" and not isinstance(meth, OptionMethod):
            raise InputError(f"--critic-value {s.critic_value}: method '{s.method}' does not "
                             "rank options by the critic (doppler and doppler-iid do)")
        if s.option_select != "critic" and not isinstance(meth, OptionMethod):
            raise InputError(f"--option-select {s.option_select}: method '{s.method}' does "
                             "not choose among options (doppler, doppler-iid and q-guidance "
                             "do)")
        guide_key = meth.guide_scale_setting
        if s.guide_scale is not None and guide_key is None:
            raise InputError(f"--guide-scale: method '{s.method}' has no LTL guidance scale "
                             "(ltldog-s and ltldog-r do)")
        models = load_models(models_dir, meth.requires, env_id=env_id, device=dev)
        check_propositions(props, models)
        # K <= T of the loaded model(s); None when absent or all T (recorded as absent)
        n_sampling = sampling_steps_setting(s.sampling_steps, models)
        k = meth.horizon(models) - 1
        try:
            config = PlannerConfig(m=s.m, zeta=s.zeta, replan_every=s.replan_every,
                                   max_options=s.max_options, max_steps=s.max_steps,
                                   episode_limit=s.episode_limit, batch=s.batch
                                   ).resolve(k, env.max_episode_steps, meth.open_loop,
                                             option_budget=env.option_budget,
                                             step_budget=env.step_budget)
        except ValueError as exc:
            raise InputError(str(exc)) from None
        default_steps = PlannerConfig(replan_every=s.replan_every).resolve(
            k, env.max_episode_steps, meth.open_loop, option_budget=env.option_budget,
            step_budget=env.step_budget).max_steps
        method_settings = meth.settings(s.m, s.zeta)
        if s.critic_value != "q1":  # absent = q1, so default records are as they always were
            method_settings["value"] = s.critic_value
        if s.option_select != "critic":  # likewise absent = critic
            method_settings["select"] = s.option_select
        if s.precision != DEFAULT_PRECISION:  # likewise absent = float32 (the exact path)
            method_settings["precision"] = s.precision
        if n_sampling is not None:  # likewise absent = all T steps (the exact path)
            method_settings["sampling_steps"] = n_sampling
        # --open-loop-steps: absent = plan (baselines.diffuser); InputError for a replanner
        method_settings.update(open_loop_steps_setting(meth, s.open_loop_steps))
        if s.guide_scale is not None:  # the method's own scale is recorded either way
            method_settings[guide_key] = float(s.guide_scale)
        method_settings.update(critic_variant_settings(models))
        method_settings.update(option_model_variant_settings(models))
        method_settings.update(regressor_variant_settings(models))
        method_settings.update(step_limit_setting(config.max_steps, default_steps))

        specs: list[EpisodeSpec] = []
        meta: dict[str, tuple[str, int]] = {}
        for path, tasks in tasks_by_file:
            stem = task_stem(path)
            task_split = s.split or split_of(stem)
            for task in tasks:
                task_id = f"{stem}:{task.line}"
                for j in range(s.starts):
                    key = f"{task_id}#{j}"
                    if key in meta:
                        raise InputError(f"task {task_id} appears twice (the same file given "
                                         "twice?)", path=path)
                    meta[key] = (task_split, j)
                    specs.append(EpisodeSpec(
                        key=key, task=task_id, formula=task.formula,
                        start=start_state(env, task.formula, j, s.starts_seed), seed=s.seed,
                        settings=method_settings))
        planner = {k_: v for k_, v in config.to_dict().items()
                   if k_ not in ("perturb", "control_noise")}
        planner["starts_seed"] = s.starts_seed
        run_config = {"env": env_id, "method": s.method, "mode": s.mode,
                      "settings": method_settings, "planner": planner, "starts": s.starts,
                      "tasks": s.tasks, "split": s.split, "models": models.files,
                      "device": dev}
        provenance = make_provenance(
            argv=None, seed=s.seed, config=run_config,
            inputs=[*files, *[f["path"] for f in models.files.values()]])
    except BaseException:
        env.close()
        raise
    return PlanJob(env_id=env_id, env=env, method_name=s.method, method=meth, models=models,
                   config=config, settings=method_settings, planner=planner, specs=specs, meta=meta,
                   n_tasks=sum(len(t) for _, t in tasks_by_file), mode=s.mode,
                   provenance=provenance)


def plan_tasks(task_files: Sequence[str], env_id: str, models_dir: str | os.PathLike[str],
               settings: PlanSettings = PlanSettings()) -> Iterator[dict[str, Any]]:
    """The plan records of every task of ``task_files`` (see :func:`prepare_plan`)."""
    with prepare_plan(task_files, env_id, models_dir, settings) as job:
        yield from job.records()
