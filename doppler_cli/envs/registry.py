"""Env ids -> factories. Domain modules are imported lazily so `doppler --help` stays fast
and a PushT user does not need MuJoCo's GL libraries loaded."""

from __future__ import annotations

import importlib
from collections.abc import Callable
from typing import Any

import numpy as np

from doppler_cli.envs.base import Collector, Env
from doppler_cli.errors import InputError

# id -> (module, env class name, kwargs)
_ENVS: dict[str, tuple[str, str, dict[str, Any]]] = {
    "maze2d-medium": ("doppler_cli.envs.maze2d", "Maze2dEnv", {"layout": "medium"}),
    "maze2d-large": ("doppler_cli.envs.maze2d", "Maze2dEnv", {"layout": "large"}),
    "pusht": ("doppler_cli.envs.pusht", "PushTEnv", {}),
    "quadruped-lab": ("doppler_cli.envs.quadruped", "QuadrupedEnv", {"room": "lab"}),
    "quadruped-office": ("doppler_cli.envs.quadruped", "QuadrupedEnv", {"room": "office"}),
}


def known_ids() -> list[str]:
    """Registered env ids."""
    return list(_ENVS)


def _entry(env_id: str) -> tuple[str, str, dict[str, Any]]:
    if env_id not in _ENVS:
        raise InputError(f"unknown env '{env_id}' (known: {', '.join(_ENVS)})")
    return _ENVS[env_id]


def make(env_id: str, **kwargs: Any) -> Env:
    """Build an env by id; an unknown id is an InputError listing the known ones."""
    module, cls, defaults = _entry(env_id)
    mod = importlib.import_module(module)
    return getattr(mod, cls)(**{**defaults, **kwargs})


def make_collector(env_id: str, **kwargs: Any) -> Collector:
    """The env's scripted non-expert collector (each domain module defines ``make_collector``)."""
    module, _, defaults = _entry(env_id)
    mod = importlib.import_module(module)
    return mod.make_collector(**{**defaults, **kwargs})


# Envs whose task also wants a manipulation finished (PushT's push). The module defines
# ``task_reward(obs)`` (vectorized, values in [0, 1], 1 = finished) and ``TASK_REWARD_WEIGHT``
# (the critic's default w). The one table that says which envs have a task reward: the critic's
# combined reward, the rollout score and the planner's success test all ask it.
_TASK_REWARDS: dict[str, str] = {"pusht": "doppler_cli.envs.pusht"}


def task_reward(env_id: str) -> Callable[[np.ndarray], np.ndarray] | None:
    """The env's task reward R(obs) (vectorized over rows), or None when it has none."""
    name = _TASK_REWARDS.get(env_id)
    return None if name is None else importlib.import_module(name).task_reward


def task_reward_weight(env_id: str) -> float:
    """The default w of the critic's combined reward: the env's ``TASK_REWARD_WEIGHT``, 0
    without a task reward."""
    name = _TASK_REWARDS.get(env_id)
    return 0.0 if name is None else float(importlib.import_module(name).TASK_REWARD_WEIGHT)
