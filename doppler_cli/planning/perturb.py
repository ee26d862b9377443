"""The kidnapped-robot perturbation (``rollout --perturb``), seeded and recorded.

At random steps of an episode the robot (PushT: the block, whatever ``Env.teleport`` carries)
is carried to another free pose, at rest. With probability ``near`` the new pose lies close to
a region the *current* formula must avoid -- a proposition ``p`` with ``prog(φ, {p}) = false``
-- just outside it (between ``ring[0]`` and ``ring[1]`` region half-sizes from its edge), which
is the paper's hard case: a plan made before the move would often run straight into the
region, so only a planner that replans from where the robot now is keeps the task. Otherwise
(or when φ avoids nothing now) the pose is uniform over the free space. A new pose is never
inside a region: that would decide the task by the perturbation itself, not by the planner.

Everything is drawn from the episode's own generator (:func:`perturb_rng`, keyed by the rollout
seed and the episode key), so the same seed perturbs the same episode the same way whatever the
batch, shard or resume. Each move is recorded as a :class:`PerturbEvent`.

PushT carries the block, not the labelled agent (the env's ``teleport_dims`` names the obs
dims a teleport moves, default the region spec's position dims): the regions are the agent's,
so "near an avoided region" and "never inside a region" do not apply to the block; it goes to
a uniform free pose (DP's reset range, clear of the agent and the walls, its angle kept), which
undoes the push made so far. Its events record the block's (x, y) before and after.
"""

from __future__ import annotations

import zlib
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from doppler_cli.envs.base import Env
from doppler_cli.envs.regions import Region
from doppler_cli.ltl import FALSE, Formula, progress

__all__ = ["PerturbConfig", "PerturbEvent", "avoided", "moved_dims", "perturb", "perturb_rng",
           "schedule"]

_TAG = 0x4B1D
_TRIES = 200


@dataclass(frozen=True)
class PerturbConfig:
    """How an episode is perturbed: ``count`` moves at distinct steps drawn uniformly from
    ``window`` = (first, last) step (default: from step 10 to half the env's episode limit,
    where the robot is usually under way), near an avoided region with probability ``near``."""

    count: int = 1
    window: tuple[int, int] | None = None
    near: float = 0.5
    ring: tuple[float, float] = (0.2, 1.0)

    def __post_init__(self) -> None:
        if self.count < 0:
            raise ValueError("perturbation count must be >= 0")
        if not 0.0 <= self.near <= 1.0:
            raise ValueError("near must be a probability in [0, 1]")
        if self.window is not None and not 1 <= self.window[0] <= self.window[1]:
            raise ValueError(f"perturbation window {self.window} must be 1 <= first <= last")

    def resolved_window(self, episode_limit: int) -> tuple[int, int]:
        if self.window is not None:
            return (int(self.window[0]), int(self.window[1]))
        last = max(10, episode_limit // 2)
        return (min(10, last), last)

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["window"] = list(self.window) if self.window is not None else None
        d["ring"] = list(self.ring)
        return d


@dataclass(frozen=True)
class PerturbEvent:
    """One move: the transition from row ``step`` to row ``step + 1`` was the teleport."""

    step: int
    source: tuple[float, ...]
    target: tuple[float, ...]
    near: str | None
    formula: str

    def to_dict(self) -> dict[str, Any]:
        return {"step": self.step, "from": list(self.source), "to": list(self.target),
                "near": self.near, "formula": self.formula}


def perturb_rng(seed: int, key: str) -> np.random.Generator:
    """The perturbation stream of one episode (independent of its sampling noise)."""
    return np.random.default_rng(np.random.SeedSequence(
        [_TAG, int(seed), zlib.crc32(key.encode("utf-8"))]))


def schedule(config: PerturbConfig, rng: np.random.Generator, episode_limit: int) -> list[int]:
    """The sorted, distinct steps at which an episode is perturbed."""
    lo, hi = config.resolved_window(episode_limit)
    n = min(config.count, hi - lo + 1)
    if n <= 0:
        return []
    return sorted(int(s) for s in rng.choice(np.arange(lo, hi + 1), size=n, replace=False))


def avoided(formula: Formula, propositions: list[str]) -> list[str]:
    """Propositions that would make ``formula`` false if they held now."""
    return [p for p in propositions if progress(formula, frozenset((p,))) is FALSE]


def _extent(region: Region) -> float:
    return float(max(region.half)) if region.kind == "box" else float(region.radius)  # type: ignore[arg-type]


def _near_candidate(region: Region, ring: tuple[float, float], rng: np.random.Generator
                    ) -> np.ndarray | None:
    """A position outside ``region`` whose distance to its edge is in the ring, or None."""
    size = _extent(region)
    dmin, dmax = ring[0] * size, ring[1] * size
    reach = size + dmax
    for _ in range(20):
        p = np.asarray(region.center) + rng.uniform(-reach, reach, size=2)
        margin = float(region.signed_margin(p[None])[0])  # negative outside
        if -dmax <= margin <= -dmin:
            return p
    return None


def perturb(env: Env, obs: np.ndarray, formula: Formula, config: PerturbConfig,
            rng: np.random.Generator, step: int) -> tuple[np.ndarray, PerturbEvent]:
    """Carry the robot, now at ``obs`` with ``formula`` left to satisfy, to a new pose (module
    docstring); returns the new obs and the event."""
    spec = env.region_spec
    state0 = env.get_sim_state()
    dims = moved_dims(env)
    labelled = dims == tuple(spec.position_dims)  # the teleport moves what is labelled
    source = tuple(float(obs[d]) for d in dims)
    targets = avoided(formula, spec.propositions) if labelled else []
    near: str | None = None
    if targets and rng.random() < config.near:
        name = targets[int(rng.integers(len(targets)))]
        region = spec.regions[spec.propositions.index(name)]
        for _ in range(_TRIES):
            cand = _near_candidate(region, config.ring, rng)
            if cand is None:
                continue
            new = _try_teleport(env, cand)
            if new is not None:
                near = name
                return new, _event(step, source, new, dims, near, formula)
    for _ in range(_TRIES):
        new = _try_teleport(env, env.sample_free_position(rng), check_labels=labelled)
        if new is not None:
            return new, _event(step, source, new, dims, None, formula)
    # No free pose outside the regions (cannot happen in the shipped scenes): stay put.
    back = env.set_sim_state(state0)
    return back, _event(step, source, back, dims, None, formula)


def moved_dims(env: Env) -> tuple[int, ...]:
    """The obs dims a teleport moves: ``env.teleport_dims`` (PushT: the block's x, y), else
    the region spec's position dims (the robot)."""
    return tuple(int(d) for d in getattr(env, "teleport_dims", env.region_spec.position_dims))


def _try_teleport(env: Env, position: np.ndarray, check_labels: bool = True
                  ) -> np.ndarray | None:
    """Teleport if the pose is free and (``check_labels``) outside every region; None (env
    unchanged in the sense that the caller tries again) otherwise."""
    try:
        obs = env.teleport(position)
    except ValueError:
        return None
    if check_labels and env.label(obs[None])[0].any():
        return None
    return obs


def _event(step: int, source: tuple[float, ...], obs: np.ndarray, dims: tuple[int, ...],
           near: str | None, formula: Formula) -> PerturbEvent:
    target = tuple(float(obs[d]) for d in dims)
    return PerturbEvent(step=step, source=source, target=target, near=near, formula=str(formula))
