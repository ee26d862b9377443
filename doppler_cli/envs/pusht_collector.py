"""Scripted non-expert PushT data: noisy pushing toward the goal pose mixed with wandering.

Each episode is a sequence of segments; a segment pushes with probability ``mix`` and wanders
otherwise, so one episode holds both skills and the options learned from the data include
pushing the T and moving the agent to, through or around the regions.

- **Pushing** repeats approach-and-push cycles. A cycle scores contact points along the T's
  outline by how much a frictionless push there would reduce the pose error (position of the
  centre of gravity, and angle as arc length), draws one with a softmax (so it is often not
  the best), walks the agent around the block to a stand-off point outside that contact,
  closes in, and pushes along the contact normal for a few steps. Targets carry Gaussian
  noise, speeds and the tracking gain are drawn per episode, and the push direction is
  jittered: the data improves the coverage on average without being expert.
- **Wandering** walks through random waypoints (uniform over the table, or with probability
  ``region_bias`` inside one of the regions, so every region gets visited); with probability
  ``careful`` a wandering segment walks around the block, otherwise it barges through.

A frictionless point push at c along unit d moves the block's centre of gravity along d and
turns it at l / rho^2 radians per unit, l = cross(c - cog, d), rho^2 = moment / mass; the
normal impulse that keeps the contact closed scales both by 1 / (1 + l^2 / rho^2). That is the
model the contact scores use.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from doppler_cli.envs import pusht_geometry as geom
from doppler_cli.envs.base import Collector

if TYPE_CHECKING:
    from doppler_cli.envs.pusht import PushTEnv

_R = 15.0  # agent radius (pusht.AGENT_RADIUS; not imported to keep the import graph acyclic)
_WS = 512.0
_RHO2 = 3000.0  # moment / mass of the block (pusht's DP-compatible moment with mass 1)
_ARC = 100.0  # px per radian when weighing angle error against position error
_CONTACTS, _NORMALS = geom.surface_samples(spacing=8.0)
_ORBIT = geom.RADIUS_FROM_COG + _R + 10.0  # circle around the cog the agent walks on


def _wrap(a: float) -> float:
    return (a + math.pi) % (2 * math.pi) - math.pi


def _rot(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s], [s, c]])


@dataclass
class _Push:
    """State of one pushing segment."""

    cycles_left: int
    phase: str = "choose"  # choose -> standoff -> close -> push
    contact: int = -1
    phase_steps: int = 0
    push_len: float = 0.0  # px still to push in this cycle
    jitter: float = 0.0


@dataclass
class _Wander:
    """State of one wandering segment."""

    waypoints: list[np.ndarray] = field(default_factory=list)
    steps_on_wp: int = 0
    careful: bool = False  # walk around the block instead of through it


class PushTCollector(Collector):
    """Scripted non-expert collector for ``PushTEnv`` (settings are stored with the data).

    ``mix``: probability that a segment pushes (else it wanders); ``noise``: std (px) of the
    Gaussian noise on every target; ``region_bias``: probability that a wandering waypoint lies
    in a region; ``careful``: probability that a wandering segment walks around the block
    rather than through it; ``temperature``: softmax temperature (px of progress) of the contact
    choice; ``max_steps``: the episode length when ``episode`` is not given one.
    """

    name = "pusht-scripted"

    def __init__(self, mix: float = 0.7, noise: float = 2.0, region_bias: float = 0.35,
                 careful: float = 0.5, temperature: float = 1.0, max_steps: int = 300) -> None:
        if not 0.0 <= mix <= 1.0:
            raise ValueError("mix must be in [0, 1]")
        for key, v in (("region_bias", region_bias), ("careful", careful)):
            if not 0.0 <= v <= 1.0:
                raise ValueError(f"{key} must be in [0, 1]")
        if noise < 0 or temperature <= 0 or max_steps < 1:
            raise ValueError("noise must be >= 0, temperature > 0 and max_steps >= 1")
        self.mix = float(mix)
        self.noise = float(noise)
        self.region_bias = float(region_bias)
        self.careful = float(careful)
        self.temperature = float(temperature)
        self.max_steps = int(max_steps)

    def settings(self) -> dict[str, Any]:
        return {"mix": self.mix, "noise": self.noise,
                "region_bias": self.region_bias, "careful": self.careful,
                "temperature": self.temperature,
                "max_steps": self.max_steps}

    # ------------------------------------------------------------------ episode
    def episode(self, env: PushTEnv, rng: np.random.Generator,  # type: ignore[override]
                max_steps: int | None = None) -> dict[str, np.ndarray]:
        """One episode from a fresh random reset, until success or ``max_steps``."""
        n = self.max_steps if max_steps is None else int(max_steps)
        obs, _ = env.reset(seed=int(rng.integers(2**31 - 1)))
        # Per-episode "skill": tracking gain and speeds, so episodes differ in style.
        # The PD agent trails a target that leads it by L px at 5 L px/s (k_p / k_v = 5 /s), so
        # the leads below give walks of 100-225 px/s and pushes of 30-70 px/s.
        ep = {
            "gain": rng.uniform(0.8, 1.3),  # imperfect: under- or overshoots its waypoints
            "walk": rng.uniform(20.0, 45.0),  # lead (px) when walking
            "push": rng.uniform(6.0, 14.0),  # lead (px) when pushing
        }
        obs_l, act_l, st_l = [], [], []
        seg: _Push | _Wander | None = None
        for _ in range(n):
            if seg is None or self._done(seg):
                seg = self._new_segment(env, rng)
            target = self._act(seg, env, obs, rng, ep)
            # Step with the float32 action that is stored, so the data replays exactly.
            action = np.clip(target + rng.normal(0.0, self.noise, 2), 0.0, _WS).astype(
                np.float32)
            obs_l.append(obs)
            st_l.append(env.get_sim_state())
            act_l.append(action)
            obs, _, terminated, _, _ = env.step(action.astype(np.float64))
            if terminated:
                break
        return {
            "obs": np.asarray(obs_l, dtype=np.float32),
            "action": np.asarray(act_l, dtype=np.float32),
            "sim_state": np.asarray(st_l, dtype=np.float64),
        }

    def _new_segment(self, env: PushTEnv, rng: np.random.Generator) -> _Push | _Wander:
        if rng.random() < self.mix:
            return _Push(cycles_left=int(rng.integers(2, 7)))
        k = int(rng.integers(1, 4))
        wps = []
        regions = env.region_spec.regions
        for _ in range(k):
            if rng.random() < self.region_bias:
                r = regions[int(rng.integers(len(regions)))]
                rad = r.radius * 0.6 * math.sqrt(rng.random())
                phi = rng.uniform(0, 2 * math.pi)
                wps.append(np.array(r.center) + rad * np.array([math.cos(phi), math.sin(phi)]))
            else:
                wps.append(rng.uniform(30.0, _WS - 30.0, size=2))
        return _Wander(waypoints=wps, careful=bool(rng.random() < self.careful))

    @staticmethod
    def _done(seg: _Push | _Wander) -> bool:
        if isinstance(seg, _Wander):
            return not seg.waypoints
        return seg.cycles_left <= 0

    def _act(self, seg: _Push | _Wander, env: PushTEnv, obs: np.ndarray,
             rng: np.random.Generator, ep: dict[str, float]) -> np.ndarray:
        agent = np.asarray(obs[:2], dtype=np.float64)
        if isinstance(seg, _Wander):
            return self._wander(seg, agent, env.block_pose(), ep)
        return self._push(seg, env, agent, rng, ep)

    # ------------------------------------------------------------------ wandering
    @staticmethod
    def _wander(seg: _Wander, agent: np.ndarray, pose: np.ndarray,
                ep: dict[str, float]) -> np.ndarray:
        wp = seg.waypoints[0]
        seg.steps_on_wp += 1
        if np.linalg.norm(wp - agent) < 8.0 or seg.steps_on_wp > 80:
            seg.waypoints.pop(0)
            seg.steps_on_wp = 0
        if seg.careful:
            return _navigate(agent, wp, pose, geom.cog_world(pose), ep["walk"], ep["gain"])
        return agent + _limit(ep["gain"] * (wp - agent), ep["walk"])

    # ------------------------------------------------------------------ pushing
    def _push(self, seg: _Push, env: PushTEnv, agent: np.ndarray, rng: np.random.Generator,
              ep: dict[str, float]) -> np.ndarray:
        pose = env.block_pose()
        rot = _rot(float(pose[2]))
        cog = geom.cog_world(pose)
        if seg.phase == "choose":
            seg.contact, progress = self._choose_contact(env, pose, agent, rng)
            seg.phase, seg.phase_steps = "standoff", 0
            seg.jitter = float(rng.normal(0.0, 0.15))
            # Push about as far as the model says helps, with a random factor.
            seg.push_len = float(np.clip(progress * rng.uniform(0.5, 1.2), 6.0, 120.0))
            if seg.contact < 0:  # nothing reachable (block jammed in a corner): move on
                seg.cycles_left = 0
                return agent
        c = rot @ _CONTACTS[seg.contact] + pose[:2]
        nrm = rot @ _NORMALS[seg.contact]
        pre = c + nrm * (_R + 4.0)
        standoff = c + nrm * (_R + 22.0)
        seg.phase_steps += 1
        if seg.phase in ("standoff", "close") and np.linalg.norm(agent - pre) < 6.0:
            seg.phase = "close"  # already there (e.g. the last push ended here)

        if seg.phase == "standoff":
            if np.linalg.norm(agent - standoff) < 10.0 or np.linalg.norm(agent - pre) < 6.0:
                seg.phase, seg.phase_steps = "close", 0
            elif seg.phase_steps > 60:
                return self._end_cycle(seg, agent)
            else:
                return _navigate(agent, standoff, pose, cog, ep["walk"], ep["gain"])
        if seg.phase == "close":
            if np.linalg.norm(agent - pre) < 6.0 or seg.phase_steps > 15:
                seg.phase, seg.phase_steps = "push", 0
            else:
                return agent + _limit(ep["gain"] * (pre - agent), ep["push"] * 1.5)
        # push: along the inward normal, jittered, slower as the error shrinks
        err = _pose_error(pose, env.goal_pose)
        speed = float(np.clip(0.5 * err, 1.5, ep["push"]))
        d = _rot(seg.jitter) @ (-nrm)
        seg.push_len -= speed
        lost = geom.distance_to_t(agent[None], pose)[0] > _R + 10.0
        if seg.push_len <= 0 or lost or seg.phase_steps > 40:
            return self._end_cycle(seg, agent + d * speed)
        return agent + d * speed

    @staticmethod
    def _end_cycle(seg: _Push, target: np.ndarray) -> np.ndarray:
        seg.cycles_left -= 1
        seg.phase = "choose"
        return target

    def _choose_contact(self, env: PushTEnv, pose: np.ndarray, agent: np.ndarray,
                        rng: np.random.Generator) -> tuple[int, float]:
        """A contact point (index, predicted progress in px), drawn by a softmax over the
        progress a push there promises, less a little for the walk to reach it."""
        rot = _rot(float(pose[2]))
        cog = geom.cog_world(pose)
        c = _CONTACTS @ rot.T + pose[:2]
        d = -(_NORMALS @ rot.T)
        pre = c - d * (_R + 4.0)
        ok = (geom.distance_to_t(pre, pose) > _R + 1.0) & np.all(
            (pre > _R + 8.0) & (pre < _WS - _R - 8.0), axis=1)
        if not ok.any():
            return -1, 0.0
        goal = np.asarray(env.goal_pose)
        want = np.array([*(geom.cog_world(goal) - cog), _ARC * _wrap(goal[2] - pose[2])])
        r = c - cog
        lever = r[:, 0] * d[:, 1] - r[:, 1] * d[:, 0]
        motion = np.stack([d[:, 0], d[:, 1], _ARC * lever / _RHO2], axis=1)
        motion /= (1.0 + lever**2 / _RHO2)[:, None]
        # How far the pose error shrinks when pushing along this contact's motion direction.
        progress = motion @ want / (np.linalg.norm(motion, axis=1) + 1e-9)
        walk = np.linalg.norm(pre - agent, axis=1)
        score = np.where(ok, progress - 0.05 * walk, -np.inf)
        z = (score - score[ok].max()) / max(self.temperature, 1e-6)
        p = np.where(ok, np.exp(z), 0.0)
        i = int(rng.choice(len(p), p=p / p.sum()))
        return i, float(progress[i])


def _limit(v: np.ndarray, n: float) -> np.ndarray:
    norm = float(np.linalg.norm(v))
    return v if norm <= n else v * (n / norm)


def _pose_error(pose: np.ndarray, goal: np.ndarray) -> float:
    dp = geom.cog_world(goal) - geom.cog_world(pose)
    return float(math.hypot(dp[0], dp[1], _ARC * _wrap(float(goal[2] - pose[2]))))


def _navigate(agent: np.ndarray, goal: np.ndarray, pose: np.ndarray, cog: np.ndarray,
              speed: float, gain: float) -> np.ndarray:
    """Next target toward ``goal`` that walks around the block rather than through it."""
    seg = goal - agent
    ts = np.linspace(0.0, 1.0, 9)[:, None]
    if geom.distance_to_t(agent + ts * seg, pose).min() > _R + 3.0:
        return agent + _limit(gain * seg, speed)
    rel = agent - cog
    dist = float(np.linalg.norm(rel))
    if dist < _ORBIT - 3.0:  # inside the orbit: step straight away from the block
        out = rel / max(dist, 1e-6)
        return agent + out * min(speed, _ORBIT - dist)
    phi = math.atan2(rel[1], rel[0])
    want = math.atan2(goal[1] - cog[1], goal[0] - cog[0])
    dphi = _wrap(want - phi)
    phi += math.copysign(min(abs(dphi), speed / _ORBIT), dphi)
    return cog + _ORBIT * np.array([math.cos(phi), math.sin(phi)])
