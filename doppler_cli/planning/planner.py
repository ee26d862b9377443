"""The receding-horizon planner (DESIGN §6.4), batched across many episodes at once.

At state s with formula φ a method (:mod:`.methods`) returns a trajectory to follow (DOPPLER:
the critic's best of M diffusion options); the planner executes it step by step, labels each
state reached, progresses φ on it, replans every ``replan_every`` steps (default k, the whole
option) and at once after a perturbation, and stops when φ becomes ``true`` or ``false`` or at
the step limit (default: the paper's 50 options x k steps). An episode still open at the limit
is judged by ``verdict(φ, final=True)`` (pending Until obligations fail).

An option method returns its M candidates with their values; the setting ``select``
(``plan --option-select``, absent = ``critic``: the method's own argmax) may have the planner
choose among them by the candidates' own imagined labels instead (:mod:`.selection`).

An open-loop method (``Method.open_loop``: Diffuser, LTLDoG) decides once per episode: its
plan is executed row by row to its end, where the episode stops and is judged, and it is NOT
replaced after a perturbation (the tracking controller heads back to the plan's next state
from wherever the robot was carried): plan once, as the paper runs these baselines. With the
setting ``open_loop_steps = "limit"`` (``plan --open-loop-steps limit``, the LTLDoG / Diffuser
reference's execution) a rollout does not stop at the plan's end: the controller holds the
last waypoint (:func:`hold_target`) until the env's episode limit, and the episode is judged
on everything executed; planning mode still judges the plan as sampled.

Two worlds, one loop:

* ``mode="planning"``: no simulator. The next state is the option's own predicted next state,
  so options chain on the model's predicted end states (the paper's "planning" column).
* ``mode="rollout"``: closed loop in the simulator. Each step applies ``env.track(obs,
  planned next obs)`` (or the planned action, for methods that say so), plus optional
  actuation noise, and the kidnapped-robot perturbation of :mod:`.perturb` may move the robot.

Label convention (the critic's, ``learn.transitions``): a pair (s, φ) always means "φ has
already been progressed by L(s)". So φ is progressed on L(s_0) once when an episode starts, and
after that on the label of every state reached (rows 1, 2, ...), each state exactly once;
a teleport's landing state counts like any other reached state.

Batching: every episode of a chunk advances on the same clock, and at each step the episodes
that need a decision are decided together -- ONE sampler call for (n states x M options) and
ONE critic call. Every random draw of an episode comes from that episode's own generators,
seeded by its key and seed: the sampler's noise (one torch generator per episode, handed to
the sampler as one generator per start), actuation noise and perturbations. So an episode's
result is a function of the episode, the models and the settings, not of which episodes
share its batch: ``--batch`` changes speed, not results (up to floating-point differences
of batched network kernels), and re-running any subset (``rollout --resume``, a shard) gives
the same episodes.
"""

from __future__ import annotations

import zlib
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
import torch

from doppler_cli.envs.base import Env
from doppler_cli.ltl import Formula, assignments_for, progress, verdict
from doppler_cli.models.sampling import (
    DEFAULT_PRECISION,
    check_precision,
    precision,
    sampling_steps,
)

from .baselines.diffuser import OPEN_LOOP_STEPS
from .methods import Decision, Method, Models
from .perturb import PerturbConfig, PerturbEvent, perturb, perturb_rng, schedule
from .selection import SELECTIONS, select_by_progress

__all__ = [
    "MODES",
    "EpisodeResult",
    "EpisodeSpec",
    "PlannerConfig",
    "end_state",
    "hold_target",
    "run_chunk",
    "run_episodes",
]

MODES = ("planning", "rollout")
DEFAULT_MAX_OPTIONS = 50  # Env.option_budget's default; the paper states no limit
_NOISE_TAG = 0xC0DE
_SAMPLING_TAG = 0x5A3D
# Obs names (``Env.spec()["obs"]``) that are velocities: zero in the held last waypoint.
VELOCITY_NAMES = ("vx", "vy", "yaw_rate")


@dataclass(frozen=True)
class PlannerConfig:
    """Planner settings. ``replan_every`` None means k (the whole option); ``max_steps`` None
    means the env's step budget if it has one and ``max_options`` is None, else
    ``max_options x replan_every`` (``max_options`` None: the env's option budget);
    ``episode_limit`` None means the env's D4RL limit (the second verdict reported).
    ``batch`` is the number of episodes advanced together."""

    m: int = 4
    zeta: float = 1.0
    replan_every: int | None = None
    max_options: int | None = None
    max_steps: int | None = None
    episode_limit: int | None = None
    batch: int = 64
    control_noise: float = 0.0
    perturb: PerturbConfig | None = None

    def resolve(self, k: int, episode_limit: int, open_loop: bool = False, *,
                option_budget: int = DEFAULT_MAX_OPTIONS, step_budget: int | None = None
                ) -> PlannerConfig:
        """Fill in the defaults for options of k steps and the env's limits
        (``Env.max_episode_steps``, ``option_budget``, ``step_budget``); ValueError for
        impossible values."""
        every = k if self.replan_every is None else int(self.replan_every)
        if not 1 <= every <= k:
            raise ValueError(f"replan-every must be in 1..{k} (an option has k = {k} steps), "
                             f"got {every}")
        if open_loop:
            every = k
        options = option_budget if self.max_options is None else int(self.max_options)
        if self.max_steps is not None:
            max_steps = self.max_steps
        elif self.max_options is None and step_budget is not None:
            max_steps = step_budget
        else:
            max_steps = options * every
        if max_steps < 1:
            raise ValueError(f"the step limit must be >= 1, got {max_steps}")
        if self.m < 1:
            raise ValueError(f"M (options per decision) must be >= 1, got {self.m}")
        if self.batch < 1:
            raise ValueError(f"batch must be >= 1, got {self.batch}")
        if self.control_noise < 0:
            raise ValueError("control noise must be >= 0")
        return replace(self, replan_every=every, max_options=options, max_steps=int(max_steps),
                       episode_limit=int(self.episode_limit or episode_limit))

    def to_dict(self) -> dict[str, Any]:
        return {"m": self.m, "zeta": self.zeta, "replan_every": self.replan_every,
                "max_options": self.max_options, "max_steps": self.max_steps,
                "episode_limit": self.episode_limit, "batch": self.batch,
                "control_noise": self.control_noise,
                "perturb": self.perturb.to_dict() if self.perturb is not None else None}


@dataclass(frozen=True)
class EpisodeSpec:
    """One (task, start) to run: ``key`` is unique within a run (``task#start``)."""

    key: str
    task: str
    formula: Formula
    start: np.ndarray
    seed: int
    settings: dict[str, Any] = field(default_factory=dict)


@dataclass
class EpisodeResult:
    """What happened. Rows 0..n are the states s_0..s_n (n = ``steps``); ``action[t]`` took
    row t to row t+1 (zeros on a teleport and on the last row); ``labels`` are the truth
    assignments the verdict was judged by (row 0 included); ``perturbed[t]`` marks a teleport
    from row t. ``end`` is φ's value when the episode stopped (``true``/``false``, or ``open``
    at a limit) and ``verdict`` the final judgment; ``*_limit`` are the same at the env's D4RL
    episode limit."""

    spec: EpisodeSpec
    obs: np.ndarray
    action: np.ndarray
    labels: np.ndarray
    perturbed: np.ndarray
    sim_state: np.ndarray | None
    end: str
    verdict: str
    steps: int
    final_formula: str
    end_limit: str
    verdict_limit: str
    steps_limit: int
    decision_steps: list[int]
    scores: list[float]
    perturbations: list[PerturbEvent]

    @property
    def replans(self) -> int:
        """Decisions made (the first plan included)."""
        return len(self.decision_steps)


def end_state(formula: Formula) -> str:
    """``true``, ``false`` or ``open``."""
    v = verdict(formula)
    return {"satisfied": "true", "violated": "false"}.get(v, "open")


def velocity_dims(env: Env) -> tuple[int, ...]:
    """The obs dims of ``env`` that are velocities (by the names of ``env.spec()["obs"]``:
    maze2d's vx, vy; the quadruped's vx, vy, yaw_rate; PushT's obs has none)."""
    names = env.spec().get("obs") or []
    return tuple(j for j, name in enumerate(names) if name in VELOCITY_NAMES)


def hold_target(last_row: np.ndarray, act_dim: int, vel_dims: Sequence[int]) -> np.ndarray:
    """The plan row the controller tracks after an open-loop plan's end: its last row with the
    obs velocities zeroed (the last planned position at rest: Diffuser's and LTLDoG's maze2d
    scripts set ``next_waypoint[2:] = 0``) and the action zeroed."""
    row = np.array(last_row, dtype=np.float64, copy=True)
    row[:act_dim] = 0.0
    row[[act_dim + j for j in vel_dims]] = 0.0
    return row


def _stops(phi: Formula, obs: np.ndarray, env: Env) -> bool:
    """Whether an episode ends at ``phi`` in ``obs``: at ``false``; at ``true`` unless the env's
    task also wants a manipulation finished (an env with ``task_reward``, PushT: the episode
    runs on with φ = true until the push's reward is 1, as the critic is trained,
    ``learn.transitions``)."""
    if not phi.is_const:
        return False
    task_reward = getattr(env, "task_reward", None)
    if verdict(phi) == "violated" or task_reward is None:
        return True
    return bool(np.asarray(task_reward(np.asarray(obs)[None]))[0] >= 1.0)


def _stable_key(text: str) -> int:
    return zlib.crc32(text.encode("utf-8"))


def sampling_seed(spec: EpisodeSpec) -> int:
    """The seed of an episode's sampling noise: a function of its key and seed only."""
    seq = np.random.SeedSequence([_SAMPLING_TAG, int(spec.seed), _stable_key(spec.key)])
    return int(seq.generate_state(1, dtype=np.uint64)[0] >> np.uint64(1))


class _Live:
    """Mutable state of one running episode."""

    __slots__ = ("spec", "obs", "rows", "actions", "labels", "perturbed", "sims", "phi",
                 "plan", "cursor", "since", "decisions", "scores", "events", "schedule",
                 "rng", "gen", "phi_limit", "steps_limit", "done")

    def __init__(self, spec: EpisodeSpec, obs: np.ndarray, sim: np.ndarray | None,
                 label: np.ndarray, phi: Formula, rng: np.random.Generator,
                 gen: torch.Generator, perturb_steps: list[int]) -> None:
        self.spec = spec
        self.obs = obs
        self.rows = [obs]
        self.actions: list[np.ndarray] = []
        self.labels = [label]
        self.perturbed: list[int] = []
        self.sims = [sim] if sim is not None else None
        self.phi = phi
        self.plan: np.ndarray | None = None
        self.cursor = 0
        self.since = 0
        self.decisions: list[int] = []
        self.scores: list[float] = []
        self.events: list[PerturbEvent] = []
        self.schedule = set(perturb_steps)
        self.rng = rng
        self.gen = gen
        self.phi_limit: Formula | None = None
        self.steps_limit = 0
        self.done = False


def run_chunk(
    specs: Sequence[EpisodeSpec],
    *,
    method: Method,
    models: Models,
    config: PlannerConfig,
    mode: str,
    envs: Sequence[Env],
    act_dim: int,
) -> list[EpisodeResult]:
    """Run the episodes of one chunk together; results in the order of ``specs``.

    ``envs``: in rollout mode one env per episode (each episode has its own simulator); in
    planning mode one env, used only to read the start obs and to label. ``config`` must be
    resolved (:meth:`PlannerConfig.resolve`).
    """
    if mode not in MODES:
        raise ValueError(f"mode must be one of {MODES}, got {mode!r}")
    if not specs:
        return []
    assert config.replan_every is not None and config.max_steps is not None
    assert config.episode_limit is not None
    rollout = mode == "rollout"
    if rollout and len(envs) < len(specs):
        raise ValueError(f"rollout needs one env per episode ({len(specs)}), got {len(envs)}")
    label_env = envs[0]
    spec_of_regions = label_env.region_spec
    props = spec_of_regions.propositions
    alphabet = assignments_for(props)  # regions are disjoint (envs/regions.py)
    sigma_cache: dict[bytes, frozenset[str]] = {}

    def sigma(row: np.ndarray) -> frozenset[str]:
        key = row.tobytes()
        s = sigma_cache.get(key)
        if s is None:
            s = frozenset(p for p, v in zip(props, row, strict=True) if v)
            sigma_cache[key] = s
        return s

    noise = config.control_noise
    pert = config.perturb if rollout else None
    select = str(specs[0].settings.get("select", "critic"))
    if select not in SELECTIONS:
        raise ValueError(f"option selection must be one of {SELECTIONS}, got {select!r}")
    # the sampler's denoiser precision (plan --precision; absent = float32, the exact path)
    prec = check_precision(str(specs[0].settings.get("precision", DEFAULT_PRECISION)))
    # the sampler's reverse steps (plan --sampling-steps; absent = all T, the exact path)
    n_sampling = specs[0].settings.get("sampling_steps")
    steps_of_plan = str(specs[0].settings.get("open_loop_steps", "plan"))
    if steps_of_plan not in OPEN_LOOP_STEPS:
        raise ValueError(f"open_loop_steps must be one of {OPEN_LOOP_STEPS}, got "
                         f"{steps_of_plan!r}")
    # the reference's execution: hold the last waypoint until the episode limit (rollout only)
    hold = rollout and method.open_loop and steps_of_plan == "limit"
    vel_dims = velocity_dims(label_env) if hold else ()

    live: list[_Live] = []
    starts = []
    for i, spec in enumerate(specs):
        env = envs[i] if rollout else label_env
        env.reset(options={"sim_state": spec.start})
        starts.append((env.set_sim_state(spec.start), env.get_sim_state() if rollout else None))
    first_labels = label_env.label(np.stack([o for o, _ in starts]))
    for spec, (obs, sim), lab in zip(specs, starts, first_labels, strict=True):
        rng = np.random.default_rng(np.random.SeedSequence(
            [_NOISE_TAG, int(spec.seed), _stable_key(spec.key)]))
        steps = schedule(pert, perturb_rng(spec.seed, spec.key), config.episode_limit) \
            if pert is not None else []
        gen = torch.Generator(device=models.device).manual_seed(sampling_seed(spec))
        ep = _Live(spec, np.asarray(obs, np.float64), sim, lab, progress(spec.formula,
                   sigma(lab)), rng, gen, steps)
        ep.done = _stops(ep.phi, ep.obs, label_env)
        live.append(ep)

    t = 0
    while True:
        active = [i for i, ep in enumerate(live) if not ep.done]
        if not active:
            break
        # 1. decide, for every episode that needs a new trajectory, in one batch
        # (not for one about to be carried away: its plan would be thrown away unused)
        need = [i for i in active
                if (live[i].plan is None
                    or (not method.open_loop and live[i].since >= config.replan_every))
                and not (rollout and t in live[i].schedule)]
        if need:
            states = np.stack([live[i].obs for i in need])
            phis = [live[i].phi for i in need]
            with precision(prec), sampling_steps(n_sampling):
                decision = method.decide(models, states, phis, specs[need[0]].settings,
                                         [live[i].gen for i in need])
            if select == "progress":
                decision = _by_progress(decision, phis, act_dim, config.replan_every,
                                        label_env.label, sigma, alphabet)
            for j, i in enumerate(need):
                ep = live[i]
                ep.plan = decision.plans[j]
                ep.cursor = 0
                ep.since = 0
                ep.decisions.append(t)
                ep.scores.append(float(decision.scores[j]))
        # 2. one transition per active episode
        moved: list[int] = []
        for i in active:
            ep = live[i]
            if rollout and t in ep.schedule:
                obs, event = perturb(envs[i], ep.obs, ep.phi, pert, ep.rng, t)  # type: ignore[arg-type]
                ep.events.append(event)
                ep.perturbed.append(len(ep.actions))
                action = np.zeros(act_dim)
                if not method.open_loop:
                    ep.plan = None  # replan at once from where the robot now is
            else:
                assert ep.plan is not None
                past = ep.cursor + 1 >= len(ep.plan)
                if past and not hold:
                    # An open-loop plan is used up (option plans never get here: since <= k).
                    ep.done = True
                    continue
                nxt = hold_target(ep.plan[-1], act_dim, vel_dims) if past \
                    else ep.plan[ep.cursor + 1]
                if rollout:
                    env = envs[i]
                    if method.execution == "actions":
                        action = nxt[:act_dim] if past \
                            else np.asarray(ep.plan[ep.cursor, :act_dim], np.float64)
                    else:
                        action = np.asarray(env.track(ep.obs, nxt[act_dim:]), np.float64)
                    if noise > 0:
                        action = action + ep.rng.normal(0.0, noise, size=action.shape)
                    # float32 first: the stored actions replay the stored states exactly
                    action = np.clip(action, env.action_low, env.action_high).astype(
                        np.float32).astype(np.float64)
                    obs = np.asarray(env.step(action)[0], np.float64)
                else:
                    action = np.asarray(ep.plan[ep.cursor, :act_dim], np.float64)
                    obs = np.asarray(nxt[act_dim:], np.float64)
                ep.cursor += 1
                ep.since += 1
            ep.obs = obs
            ep.rows.append(obs)
            ep.actions.append(action)
            if ep.sims is not None:
                ep.sims.append(envs[i].get_sim_state())
            moved.append(i)
        t += 1
        if not moved:
            continue
        # 3. label what was reached, progress φ, stop at true / false / the step limit
        labs = label_env.label(np.stack([live[i].obs for i in moved]))
        for i, lab in zip(moved, labs, strict=True):
            ep = live[i]
            ep.labels.append(lab)
            ep.phi = progress(ep.phi, sigma(lab))
            if t == config.episode_limit:
                ep.phi_limit = ep.phi
            if _stops(ep.phi, ep.obs, label_env) or t >= config.max_steps \
                    or (hold and t >= config.episode_limit):
                ep.done = True
    return [_finish(ep, act_dim, config.episode_limit) for ep in live]


def _by_progress(decision: Decision, phis: list[Formula], act_dim: int, steps: int,
                 label: Callable[[np.ndarray], np.ndarray],
                 sigma: Callable[[np.ndarray], frozenset[str]],
                 alphabet: Sequence[frozenset[str]]) -> Decision:
    """The decision with each episode's option re-chosen by :func:`.select_by_progress`."""
    if decision.candidates is None or decision.values is None:
        raise ValueError("option selection 'progress' needs a method that returns its "
                         "candidate options and their values")
    pick = select_by_progress(phis, decision.candidates, decision.values, act_dim=act_dim,
                              steps=steps, label=label, sigma=sigma, alphabet=alphabet)
    return decision.choosing(pick)


def _finish(ep: _Live, act_dim: int, episode_limit: int) -> EpisodeResult:
    steps = len(ep.rows) - 1
    actions = np.zeros((steps + 1, act_dim), np.float32)
    if steps:
        actions[:steps] = np.stack(ep.actions)
    perturbed = np.zeros(steps + 1, np.uint8)
    perturbed[ep.perturbed] = 1
    phi_limit = ep.phi if ep.phi_limit is None else ep.phi_limit
    return EpisodeResult(
        spec=ep.spec,
        obs=np.stack(ep.rows).astype(np.float32),
        action=actions,
        labels=np.stack(ep.labels).astype(np.uint8),
        perturbed=perturbed,
        sim_state=np.stack(ep.sims).astype(np.float64) if ep.sims is not None else None,
        end=end_state(ep.phi),
        verdict=verdict(ep.phi, final=True),
        steps=steps,
        final_formula=str(ep.phi),
        end_limit=end_state(phi_limit),
        verdict_limit=verdict(phi_limit, final=True),
        steps_limit=min(steps, episode_limit),
        decision_steps=list(ep.decisions),
        scores=list(ep.scores),
        perturbations=list(ep.events),
    )


def run_episodes(
    specs: Iterable[EpisodeSpec],
    *,
    method: Method,
    models: Models,
    config: PlannerConfig,
    mode: str,
    make_env: Callable[[], Env],
    act_dim: int,
    on_chunk: Callable[[int, list[EpisodeResult]], None] | None = None,
    resume: Callable[[int, list[EpisodeSpec]], list[EpisodeResult] | None] | None = None,
) -> Iterator[EpisodeResult]:
    """Run ``specs`` chunk by chunk (``config.batch`` episodes each), yielding results in order.

    Envs are built once and reused across chunks. ``resume(index, specs)`` may return the
    stored results of a chunk finished earlier (``rollout --resume``), which are yielded
    instead of running it; ``on_chunk(index, results)`` is called after each chunk that ran
    (checkpoints).
    Specs are consumed lazily, one chunk at a time, so a pipe feeds the planner as it comes.
    """
    envs: list[Env] = []
    try:
        batch: list[EpisodeSpec] = []
        index = 0
        for spec in specs:
            batch.append(spec)
            if len(batch) == config.batch:
                yield from _run_one(batch, index, method, models, config, mode, make_env, envs,
                                    act_dim, on_chunk, resume)
                batch, index = [], index + 1
        if batch:
            yield from _run_one(batch, index, method, models, config, mode, make_env, envs,
                                act_dim, on_chunk, resume)
    finally:
        for env in envs:
            env.close()


def _run_one(batch: list[EpisodeSpec], index: int, method: Method, models: Models,
             config: PlannerConfig, mode: str, make_env: Callable[[], Env], envs: list[Env],
             act_dim: int, on_chunk: Callable[[int, list[EpisodeResult]], None] | None,
             resume: Callable[[int, list[EpisodeSpec]], list[EpisodeResult] | None] | None
             ) -> Iterator[EpisodeResult]:
    if resume is not None:
        stored = resume(index, batch)
        if stored is not None:
            yield from stored
            return
    want = len(batch) if mode == "rollout" else 1
    while len(envs) < want:
        envs.append(make_env())
    results = run_chunk(batch, method=method, models=models, config=config, mode=mode,
                        envs=envs, act_dim=act_dim)
    if on_chunk is not None:
        on_chunk(index, results)
    yield from results
