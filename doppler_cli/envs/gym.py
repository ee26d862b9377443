"""The project's envs as Gymnasium environments: ``gymnasium.make("doppler/PushT-v0")``.

:class:`GymEnv` wraps a :class:`doppler_cli.envs.base.Env` (built by ``registry.make``) in a
``gymnasium.Env``: Box observation and action spaces, ``reset(seed=, options=)``,
``render_mode="rgb_array"``, and the region labels in every ``info``. The project's own stages
keep the direct ``Env`` API; this adapter is for other people's code (RL libraries, Minari,
``gymnasium.utils.env_checker.check_env``).

Ids (namespace ``doppler``), one per registry id (:data:`GYM_IDS`): ``Maze2dMedium-v0``,
``Maze2dLarge-v0``, ``PushT-v0``, ``QuadrupedLab-v0``, ``QuadrupedOffice-v0``. Gymnasium 1.x has
no plugin entry points (the ``gymnasium.envs`` entry-point group of gym 0.2x and gymnasium 0.x
was removed in 1.0), so registration happens when this module is imported, which gymnasium
does itself for an id with a module prefix::

    gymnasium.make("doppler_cli.envs.gym:doppler/PushT-v0")
    # or: import doppler_cli.envs.gym; gymnasium.make("doppler/PushT-v0")

Extra keyword arguments of ``gymnasium.make`` go to the env's constructor (e.g.
``render_size=128`` for PushT, ``render_height=`` for Maze2d, ``render_size=(h, w)`` and
``max_episode_steps=`` for the quadruped).

Semantics:

- ``reset(seed=s)`` seeds the wrapped env with ``s`` (``Env.reset(seed=s)``), so the gym env and
  the direct API start the same episode from the same seed; ``reset()`` continues the wrapped
  env's generator. ``options`` are the wrapped env's (``sim_state``, ``position``, ...).
- ``info["labels"]``: the truth assignment of the regions at the returned observation, uint8
  (P,) in the order of ``env.unwrapped.propositions`` (a dataset's label row, ``Env.label``).
  The wrapped env's own info (PushT's coverage, the quadruped's contact) is kept.
- Observation spaces bound what the env's definition bounds (positions by the scene, angles,
  Maze2d's clipped velocities); the quadruped's velocities have no definitional bound (inf).
  Action spaces are the env's native command ranges (PushT: target positions in pixels).
- Episodes end as the wrapped env says (its own step limit truncates).
"""

from __future__ import annotations

import math
from typing import Any

import gymnasium
import numpy as np
from gymnasium import spaces

from doppler_cli.envs.base import Env
from doppler_cli.envs.registry import make

__all__ = ["GYM_IDS", "GymEnv", "register_envs"]

NAMESPACE = "doppler"
# gymnasium id (without namespace) -> registry id
GYM_IDS: dict[str, str] = {
    "Maze2dMedium-v0": "maze2d-medium",
    "Maze2dLarge-v0": "maze2d-large",
    "PushT-v0": "pusht",
    "QuadrupedLab-v0": "quadruped-lab",
    "QuadrupedOffice-v0": "quadruped-office",
}
# Control rate (Hz) per domain, the rate at which rendered frames are real time.
RENDER_FPS = {"maze2d": 100, "pusht": 10, "quadruped": 20}


def _observation_bounds(env: Env) -> tuple[np.ndarray, np.ndarray]:
    """(low, high) of the env's observations, from its definition (module docstring)."""
    x0, x1, y0, y1 = env.schematic().bounds
    domain = env.env_id.split("-", 1)[0]
    inf = math.inf
    if domain == "maze2d":  # (x, y, vx, vy); velocities clipped to +-VEL_LIMIT every step
        from doppler_cli.envs.maze2d import VEL_LIMIT

        low, high = [x0, y0, -VEL_LIMIT, -VEL_LIMIT], [x1, y1, VEL_LIMIT, VEL_LIMIT]
    elif domain == "pusht":  # (agent x, y, block x, y, angle mod 2 pi) in the workspace
        low, high = [x0, y0, x0, y0, 0.0], [x1, y1, x1, y1, 2 * math.pi]
    elif domain == "quadruped":  # (x, y, yaw in (-pi, pi], world vx, vy, yaw rate)
        low, high = [x0, y0, -math.pi, -inf, -inf, -inf], [x1, y1, math.pi, inf, inf, inf]
    else:  # a domain added later: unbounded until it says otherwise
        low, high = [-inf] * env.obs_dim, [inf] * env.obs_dim
    return np.asarray(low, np.float64), np.asarray(high, np.float64)


class GymEnv(gymnasium.Env):
    """A ``gymnasium.Env`` over one of the project's envs (see the module docstring)."""

    metadata: dict[str, Any] = {"render_modes": ["rgb_array"], "render_fps": 20}

    def __init__(self, env_id: str, render_mode: str | None = None, **kwargs: Any) -> None:
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be one of {self.metadata['render_modes']} or "
                             f"None, got {render_mode!r}")
        self.env: Env = make(env_id, **kwargs)
        self.render_mode = render_mode
        domain = env_id.split("-", 1)[0]
        self.metadata = {**self.metadata, "render_fps": RENDER_FPS.get(domain, 20),
                         "doppler_env_id": env_id}
        self.propositions: list[str] = list(self.env.region_spec.propositions)
        low, high = _observation_bounds(self.env)
        self.observation_space = spaces.Box(low, high, dtype=np.float64)
        self.action_space = spaces.Box(np.asarray(self.env.action_low, np.float32),
                                       np.asarray(self.env.action_high, np.float32),
                                       dtype=np.float32)
        self._closed = False

    def _info(self, obs: np.ndarray, info: dict[str, Any]) -> dict[str, Any]:
        out = dict(info)
        out["labels"] = np.asarray(self.env.label(obs[None]), np.uint8)[0].copy()
        return out

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None
              ) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        obs, info = self.env.reset(seed=seed, options=options)
        obs = np.array(obs, dtype=np.float64)
        return obs, self._info(obs, info)

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        obs, reward, terminated, truncated, info = self.env.step(
            np.asarray(action, dtype=np.float64))
        obs = np.array(obs, dtype=np.float64)
        return obs, float(reward), bool(terminated), bool(truncated), self._info(obs, info)

    def render(self) -> np.ndarray | None:  # type: ignore[override]
        """The wrapped env's off-screen frame (H, W, 3) uint8 with ``render_mode="rgb_array"``;
        None without a render mode (gymnasium's convention)."""
        if self.render_mode != "rgb_array":
            return None
        return self.env.render()

    def close(self) -> None:
        if not self._closed:
            self._closed = True
            self.env.close()


def register_envs() -> list[str]:
    """Register the ``doppler/...`` ids with gymnasium (once; later calls change nothing);
    returns the full ids."""
    ids = []
    for name, env_id in GYM_IDS.items():
        full = f"{NAMESPACE}/{name}"
        if full not in gymnasium.registry:
            gymnasium.register(id=full, entry_point=f"{__name__}:GymEnv",
                               kwargs={"env_id": env_id})
        ids.append(full)
    return ids


register_envs()
