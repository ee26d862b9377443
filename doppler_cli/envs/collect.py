"""The collection loop shared by every domain: run a scripted collector for a step or
episode budget and stack its episodes into the dataset layout (DESIGN §3.1).

Shards draw from independent streams spawned from the one seed, so `--shard I/N` jobs on a
cluster never repeat each other's episodes and each part is reproducible on its own.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from doppler_cli.envs.base import Env
from doppler_cli.envs.registry import make, make_collector
from doppler_cli.errors import InputError


@dataclass
class Collected:
    """Arrays in the dataset layout plus the attrs that describe how they were made."""

    arrays: dict[str, np.ndarray]
    attrs: dict[str, Any]
    episodes: list[dict[str, np.ndarray]] = field(default_factory=list, repr=False)


def shard_rng(seed: int, shard: tuple[int, int]) -> np.random.Generator:
    """The random stream of shard I of N (independent of the other shards')."""
    index, count = shard
    return np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(count, index)))


def shard_budget(total: int, shard: tuple[int, int]) -> int:
    """Shard I's share of a budget of ``total`` (the shares add up to ``total``)."""
    index, count = shard
    return total // count + (1 if index < total % count else 0)


def collect(
    env_id: str,
    *,
    steps: int | None = None,
    episodes: int | None = None,
    seed: int = 0,
    shard: tuple[int, int] = (0, 1),
    max_episode_steps: int | None = None,
    collector_settings: dict[str, Any] | None = None,
    keep_episodes: int = 0,
    on_progress: Callable[[int, int], None] | None = None,
) -> Collected:
    """Collect non-expert data with ``env_id``'s scripted collector.

    Exactly one of ``steps`` (a total step budget; the last episode is cut to fit) and
    ``episodes`` is given; both are totals over all shards, of which this call collects
    shard ``shard = (I, N)``'s share. ``keep_episodes`` keeps the first few episodes'
    arrays for video. ``on_progress(done, total)`` is called after each episode.
    """
    if (steps is None) == (episodes is None):
        raise ValueError("give exactly one of steps and episodes")
    env = make(env_id)
    collector = make_collector(env_id, **(collector_settings or {}))
    rng = shard_rng(seed, shard)
    cap = max_episode_steps or env.max_episode_steps
    budget = shard_budget(steps if steps is not None else episodes, shard)  # type: ignore[arg-type]
    if budget == 0:
        raise InputError(f"shard {shard[0]}/{shard[1]} of a budget of {steps or episodes} "
                         "has nothing to collect (more shards than the budget)")
    parts: list[dict[str, np.ndarray]] = []
    done = 0
    while done < budget:
        limit = cap if steps is None else min(cap, budget - done)
        ep = collector.episode(env, rng, limit)
        n = len(ep["action"])
        if n == 0:
            continue
        parts.append(ep)
        done += n if steps is not None else 1
        if on_progress is not None:
            on_progress(done, budget)
    env_spec = env.spec()
    env.close()
    ends = np.cumsum([len(p["action"]) for p in parts]).astype(np.int64)
    arrays = {
        "data/obs": np.concatenate([p["obs"] for p in parts]).astype(np.float32),
        "data/action": np.concatenate([p["action"] for p in parts]).astype(np.float32),
        "data/sim_state": np.concatenate([p["sim_state"] for p in parts]).astype(np.float64),
        "meta/episode_ends": ends,
    }
    attrs = {
        "env_id": env_id,
        "env_spec": env_spec,
        "collector": {
            "name": collector.name,
            **collector.settings(),
            "seed": seed,
            "shard": list(shard),
            "max_episode_steps": cap,
        },
    }
    return Collected(arrays, attrs, parts[:keep_episodes])


def episode_frames(env: Env, sim_states: np.ndarray, *, camera: bool = True,
                   draw: Callable[[Env, np.ndarray, int], np.ndarray] | None = None
                   ) -> list[np.ndarray]:
    """Re-render a stored episode from its simulator states (videos never slow collection).

    ``draw(env, sim_states, t)`` returns an extra frame (e.g. the schematic) to place beside
    the camera frame.
    """
    from doppler_cli.envs.schematic import compose

    frames = []
    for t in range(len(sim_states)):
        env.set_sim_state(sim_states[t])
        views = [env.render()] if camera else []
        if draw is not None:
            views.append(draw(env, sim_states, t))
        frames.append(compose(views) if len(views) > 1 else views[0])
    return frames
