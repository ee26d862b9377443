"""The quadruped's scripted non-expert collector: noisy waypoint navigation between random free
points of a room (``doppler collect --env quadruped-lab|quadruped-office``; DESIGN §5.5)."""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from doppler_cli.envs.base import Collector, Env
from doppler_cli.envs.quadruped import DT, QuadrupedEnv, wrap_angle
from doppler_cli.envs.quadruped_grid import OccupancyGrid
from doppler_cli.envs.quadruped_scene import ROOMS
from doppler_cli.errors import InputError


@dataclass
class QuadrupedWaypointCollector(Collector):
    """Noisy waypoint navigation between random free points (the non-expert data source).

    Each episode starts at a random free pose (with probability ``region_start_prob`` inside
    one of the four key locations), picks a goal (with probability ``region_goal_prob`` a point
    inside a key location, else any free point; at least ``min_goal_distance`` away) and
    follows the grid's geodesic path to it with the env's tracking controller: the target is a
    point ``lookahead`` metres along the path, approached at a per-episode cruise speed, slower
    while the heading is off. Temporally
    correlated (Ornstein-Uhlenbeck) noise of ``noise`` x the action limits is added to every
    command; where noise has pushed the robot into the grid's inflated margin it is steered
    back toward free space at ``recover_speed``. The episode ends on arrival (within
    ``goal_tolerance``), after ``stuck_steps`` steps without progress, or at ``max_steps``.
    """

    room: str = "lab"
    noise: float = 0.25
    noise_corr: float = 0.9
    speed_range: tuple[float, float] = (0.4, 1.0)
    goal_tolerance: float = 0.25
    lookahead: float = 0.5
    region_goal_prob: float = 0.5
    region_start_prob: float = 0.25
    min_goal_distance: float = 1.5
    stuck_steps: int = 60
    recover_speed: float = 0.3
    name: str = field(default="waypoint", init=False)

    def settings(self) -> dict[str, Any]:
        d = asdict(self)
        d["speed_range"] = list(self.speed_range)
        return d

    @staticmethod
    def _in_region(env: QuadrupedEnv, rng: np.random.Generator) -> np.ndarray:
        """A free point in the inner part of a random key location (every region equally
        likely, however much of it is free; its centre is free by construction)."""
        reg = env.region_spec.regions[int(rng.integers(len(env.region_spec.regions)))]
        for _ in range(20):
            r = 0.6 * (reg.radius or 0.5) * math.sqrt(rng.random())
            th = rng.uniform(-np.pi, np.pi)
            g = np.array([reg.center[0] + r * math.cos(th), reg.center[1] + r * math.sin(th)])
            if env.is_free(g)[0] and env.grid.free[env.grid.cell(g)]:
                return g
        return np.array(reg.center, dtype=np.float64)

    def _sample_start(self, env: QuadrupedEnv, rng: np.random.Generator) -> np.ndarray:
        # Starting inside key locations too gives the data ways *out* of them (a task's
        # second leg starts where its first ended).
        if rng.random() < self.region_start_prob:
            return self._in_region(env, rng)
        return env.sample_free_position(rng)

    def _sample_goal(self, env: QuadrupedEnv, rng: np.random.Generator,
                     start: np.ndarray) -> np.ndarray:
        for _ in range(100):
            g = self._in_region(env, rng) if rng.random() < self.region_goal_prob else \
                env.sample_free_position(rng)
            if np.hypot(*(g - start)) >= self.min_goal_distance:
                return g
        return env.sample_free_position(rng)

    def _aim(self, grid: OccupancyGrid, toward: np.ndarray, p: np.ndarray,
             goal: np.ndarray) -> np.ndarray:
        """The point ``lookahead`` metres down the geodesic path from ``p`` (or the goal)."""
        if np.hypot(*(goal - p)) <= self.lookahead:
            return goal
        ci, cj = grid.nearest_free(p)
        c = ci * grid.ny + cj
        pts = grid.centers.reshape(-1, 2)
        for _ in range(int(self.lookahead / grid.res * 1.5) + 1):
            n = int(toward[c])
            if n < 0:
                return goal
            c = n
            if np.hypot(*(pts[c] - p)) >= self.lookahead:
                break
        return pts[c]

    def episode(self, env: Env, rng: np.random.Generator, max_steps: int) -> dict[str, np.ndarray]:
        assert isinstance(env, QuadrupedEnv), "the quadruped collector drives a QuadrupedEnv"
        grid = env.grid
        start = self._sample_start(env, rng)
        yaw0 = float(rng.uniform(-np.pi, np.pi))
        obs, _ = env.reset(seed=int(rng.integers(2**31 - 1)),
                           options={"position": [start[0], start[1], yaw0]})
        goal = self._sample_goal(env, rng, start)
        dist, toward = grid.distance_field(goal)
        speed = float(rng.uniform(*self.speed_range)) * float(env.action_high[0])
        sigma = self.noise * env.action_high
        rho = self.noise_corr
        noise = sigma * rng.standard_normal(3)
        obs_l, act_l, st_l = [], [], []
        best, since = np.inf, 0
        for _ in range(max_steps):
            p = obs[:2]
            to_goal = float(np.hypot(*(goal - p)))
            if to_goal < self.goal_tolerance:
                break
            aim = self._aim(grid, toward, p, goal)
            u = aim - p
            n_u = float(np.hypot(*u))
            u = u / n_u if n_u > 1e-9 else np.zeros(2)
            heading = math.atan2(u[1], u[0]) if n_u > 1e-9 else float(obs[2])
            cos_err = math.cos(wrap_angle(heading - float(obs[2])))
            v = speed * max(0.15, cos_err)
            v = min(v, 1.2 * to_goal + 0.1)  # slow down on the approach
            vel = u * v
            cell = grid.cell(p)
            if not grid.free[cell]:
                # Drifted (noise, cut corner) into the inflated margin: steer back toward free
                # space, or a corner of the footprint can wedge against furniture.
                back = grid.center(grid.nearest_free(p)) - p
                vel = vel + self.recover_speed * back / max(float(np.hypot(*back)), 1e-9)
            target = np.array([p[0] + vel[0] * DT, p[1] + vel[1] * DT, heading,
                               vel[0], vel[1], 0.0])
            noise = rho * noise + math.sqrt(1 - rho**2) * sigma * rng.standard_normal(3)
            a = np.clip(env.track(obs, target) + noise, env.action_low, env.action_high)
            obs_l.append(obs)
            act_l.append(a)
            st_l.append(env.get_sim_state())
            obs, *_ = env.step(a)
            # Progress along the geodesic: give up when stuck (e.g. wedged by noise).
            here = float(dist[grid.nearest_free(obs[:2])])
            if here < best - 0.05:
                best, since = here, 0
            else:
                since += 1
                if since >= self.stuck_steps:
                    break
        return {
            "obs": np.asarray(obs_l, dtype=np.float32).reshape(-1, env.obs_dim),
            "action": np.asarray(act_l, dtype=np.float32).reshape(-1, env.act_dim),
            "sim_state": np.asarray(st_l, dtype=np.float64).reshape(-1, env.state_dim),
        }


def make_collector(room: str = "lab", **settings: Any) -> QuadrupedWaypointCollector:
    """The quadruped's scripted non-expert collector (registry entry point)."""
    if room not in ROOMS:
        raise InputError(f"unknown quadruped room '{room}' (known: {', '.join(ROOMS)})")
    if "speed_range" in settings:
        settings["speed_range"] = tuple(settings["speed_range"])
    try:
        return QuadrupedWaypointCollector(room=room, **settings)
    except TypeError as e:
        raise InputError(f"quadruped collector: {e}") from e
