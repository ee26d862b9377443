"""Quadruped navigation (``quadruped-lab``, ``quadruped-office``): a Go2-sized robot in MuJoCo.

Control model (what a Unitree Go2's high-level interface offers, kept tractable):
- the action is a body-frame velocity command (vx, vy, yaw rate), clipped to
  |vx| <= 1.0 m/s, |vy| <= 0.5 m/s, |yaw rate| <= 1.5 rad/s, applied at 20 Hz (dt 0.05 s,
  5 physics substeps of 0.01 s);
- optional actuation noise: ``control_noise`` * limit * N(0, 1) per component per step, drawn
  from the env's seeded generator (``reset(seed=...)``);
- the command goes through the robot's velocity loop, modelled as a first-order lag
  (tau 0.15 s) with per-axis acceleration limits (2.0 m/s^2, 1.5 m/s^2, 4.0 rad/s^2), updated
  every substep; the filtered command is rotated into the world frame and tracked by stiff,
  force-limited velocity actuators on a planar base (slide x, slide y, hinge yaw) at a fixed
  trunk height;
- the base carries a collision box covering the legs' footprint (0.64 m x 0.34 m) that collides
  with the walls and every piece of furniture, so the robot cannot walk through them;
- the twelve leg joints are set kinematically each step from a trot gait whose phase advances
  with the filtered command (see ``quadruped_gait``): a video shows a walking robot.

Observation (float, 6-D): (x, y, yaw, vx, vy, yaw rate) with *world-frame* linear velocities
(so positions integrate velocities directly, which suits the diffusion planner) and yaw wrapped
to (-pi, pi].

Simulator state (float64, ``env.state_dim`` = 50 values, parts in ``env.state_layout``):
MuJoCo's time, qpos (15), qvel (15) and solver warm start (15), then the filtered command (3)
and the gait phase (1). Restoring it reproduces a run bit for bit. The actuation-noise generator
is *not* part of it: it is seeded by ``reset``.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from functools import lru_cache
from typing import Any

import numpy as np

from doppler_cli.envs.base import Collector, Env, Schematic
from doppler_cli.envs.quadruped_gait import (
    BASE_Z,
    JOINT_NAMES,
    NEUTRAL_ANGLES,
    TrotParams,
    joint_angles,
    phase_rate_scalar,
)
from doppler_cli.envs.quadruped_grid import OccupancyGrid, box_distance, rectangle_overlaps
from doppler_cli.envs.quadruped_scene import (
    CLEARANCE,
    FOOTPRINT_HALF,
    ROOMS,
    WALL_THICKNESS,
    Room,
    make_room,
    region_rgba,
    scene_xml,
)
from doppler_cli.errors import InputError

DT = 0.05
SUBSTEPS = 5
TIMESTEP = DT / SUBSTEPS
TAU = 0.15
ACCEL_LIMIT = (2.0, 1.5, 4.0)
ACTION_HIGH = np.array([1.0, 0.5, 1.5])
OBS_NAMES = ("x", "y", "yaw", "vx", "vy", "yaw_rate")
ACTION_NAMES = ("vx_body", "vy_body", "yaw_rate")
GRID_RES = 0.1
RGB = tuple[int, int, int]
# Tracking controller gains (1/s): position and heading errors against the planned next state.
# Kept well under 1/tau so the lagged velocity loop does not oscillate.
KP_POS = 2.0
KP_YAW = 3.0
_SETTLE = 1e-4  # the velocity loop's settling band (m/s, rad/s)


def wrap_angle(a: float | np.ndarray) -> Any:
    """Wrap to (-pi, pi]."""
    return np.pi - np.mod(np.pi - np.asarray(a), 2 * np.pi) if isinstance(a, np.ndarray) else \
        math.pi - (math.pi - a) % (2 * math.pi)


@lru_cache(maxsize=4)
def room_grid(room: str) -> OccupancyGrid:
    """The room's occupancy grid, inflated by the robot footprint (shared, read-only)."""
    r = make_room(room)
    grid = OccupancyGrid(r.bounds, r.obstacle_boxes(), CLEARANCE, GRID_RES)
    grid.keep_largest_component()
    return grid


class QuadrupedEnv(Env):
    """A Go2-sized quadruped navigating a furnished room (see the module docstring)."""

    obs_dim = 6
    act_dim = 3
    action_low = -ACTION_HIGH
    action_high = ACTION_HIGH
    # 100 options (3,100 steps at k = 31), not the 50 sized for Maze2d: the paper's routes are
    # 9.3 m (lab) and 13.7 m (office), ~500 and ~780 steps at top speed, and a rollout walks
    # more steps than its plan (tracking lag, turns), so at 50 most misses are still walking
    # when cut off (docs/experiments/quadruped.md, "The 50-option limit").
    option_budget = 100

    def __init__(
        self,
        room: str = "lab",
        *,
        control_noise: float = 0.0,
        max_episode_steps: int = 600,
        render_size: tuple[int, int] = (480, 640),
        show_regions: bool = True,
        tau: float = TAU,
        accel_limit: tuple[float, float, float] = ACCEL_LIMIT,
        gait: TrotParams | None = None,
    ) -> None:
        # MuJoCo is imported lazily (the registry loads domains on demand), and through
        # rendering.import_mujoco so the GL backend is settled before its first import.
        from doppler_cli.envs.rendering import import_mujoco

        mujoco = import_mujoco()

        if room not in ROOMS:
            raise InputError(f"unknown quadruped room '{room}' (known: {', '.join(ROOMS)})")
        self._mj = mujoco
        self.room_name = room
        self.room: Room = make_room(room)
        self.env_id = f"quadruped-{room}"
        self.region_spec = self.room.regions
        self.max_episode_steps = int(max_episode_steps)
        self.control_noise = float(control_noise)
        self.tau = float(tau)
        self.accel_limit = tuple(float(a) for a in accel_limit)
        self.gait = gait or TrotParams()
        self.render_size = render_size
        self.action_low = -ACTION_HIGH.copy()
        self.action_high = ACTION_HIGH.copy()
        self.grid = room_grid(room)
        self._boxes = self.room.obstacle_boxes()

        self.model = mujoco.MjModel.from_xml_string(
            scene_xml(self.room, show_regions=show_regions, timestep=TIMESTEP))
        self.data = mujoco.MjData(self.model)
        self._footprint_id = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_GEOM, "footprint")
        # The region discs (absent with show_regions=False): recoloured per frame by render().
        self._region_geoms = {
            r.name: gid for r in self.region_spec.regions
            if (gid := mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_GEOM, f"region_{r.name}"))
            >= 0}
        self._base_id = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_BODY, "base")
        self._state_sig = int(mujoco.mjtState.mjSTATE_TIME | mujoco.mjtState.mjSTATE_QPOS
                              | mujoco.mjtState.mjSTATE_QVEL | mujoco.mjtState.mjSTATE_WARMSTART)
        self._mj_state_size = mujoco.mj_stateSize(self.model, self._state_sig)
        self.state_dim = self._mj_state_size + 4
        self._alpha = 1.0 - math.exp(-TIMESTEP / self.tau)
        self._renderer = None
        self.np_random = np.random.default_rng()
        self.cmd = np.zeros(3)  # the velocity loop's filtered body-frame command
        self.phase = 0.0
        self.elapsed = 0
        self._reset_physics()

    # ------------------------------------------------------------------ state
    def _reset_physics(self) -> None:
        self._mj.mj_resetData(self.model, self.data)
        self.cmd[:] = 0.0
        self.phase = 0.0
        self.data.qpos[3:] = NEUTRAL_ANGLES

    def _obs(self) -> np.ndarray:
        q, v = self.data.qpos, self.data.qvel
        return np.array([q[0], q[1], wrap_angle(float(q[2])), v[0], v[1], v[2]])

    def get_sim_state(self) -> np.ndarray:
        s = np.empty(self.state_dim)
        self._mj.mj_getState(self.model, self.data, s[: self._mj_state_size], self._state_sig)
        s[self._mj_state_size: self._mj_state_size + 3] = self.cmd
        s[-1] = self.phase
        return s

    def set_sim_state(self, state: np.ndarray) -> np.ndarray:
        state = np.asarray(state, dtype=np.float64).ravel()
        if state.shape[0] != self.state_dim:
            raise InputError(f"{self.env_id}: sim_state has {state.shape[0]} values, "
                             f"expected {self.state_dim}")
        self._mj.mj_setState(self.model, self.data, state[: self._mj_state_size].copy(),
                             self._state_sig)
        self.cmd[:] = state[self._mj_state_size: self._mj_state_size + 3]
        self.phase = float(state[-1])
        return self._obs()

    @property
    def state_layout(self) -> dict[str, list[int]]:
        """Index ranges [start, stop) of the parts of a sim_state vector."""
        nq, nv, k = self.model.nq, self.model.nv, self._mj_state_size
        return {"time": [0, 1], "qpos": [1, 1 + nq], "qvel": [1 + nq, 1 + nq + nv],
                "qacc_warmstart": [1 + nq + nv, k], "command": [k, k + 3],
                "gait_phase": [k + 3, k + 4]}

    # ------------------------------------------------------------------ episode
    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Start an episode at rest. ``options``: ``sim_state`` (a saved state), or ``position``
        (x, y) with a random yaw / (x, y, yaw); otherwise a random free pose."""
        if seed is not None:
            self.np_random = np.random.default_rng(seed)
        self.elapsed = 0
        self._reset_physics()
        options = options or {}
        if options.get("sim_state") is not None:
            obs = self.set_sim_state(options["sim_state"])
        else:
            pos = options.get("position")
            if pos is None:
                pos = self.sample_free_position(self.np_random)
            pos = np.asarray(pos, dtype=np.float64).ravel()
            if pos.shape[0] == 2:
                pos = np.array([pos[0], pos[1], self.np_random.uniform(-np.pi, np.pi)])
            obs = self.teleport(pos)
        return obs, {}

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        """One 0.05 s control step under body-frame command ``action`` (vx, vy, yaw rate)."""
        mj, m, d = self._mj, self.model, self.data
        a = np.asarray(action, dtype=np.float64).reshape(3)
        if not np.all(np.isfinite(a)):
            raise InputError(f"{self.env_id}: non-finite action {a.tolist()}")
        if self.control_noise > 0.0:
            a = a + self.control_noise * self.action_high * self.np_random.standard_normal(3)
        a = np.clip(a, self.action_low, self.action_high)
        u0, u1, u2 = float(a[0]), float(a[1]), float(a[2])
        c0, c1, c2 = float(self.cmd[0]), float(self.cmd[1]), float(self.cmd[2])
        al = self._alpha
        l0, l1, l2 = (lim * TIMESTEP for lim in self.accel_limit)
        phase = self.phase
        contact = False
        for _ in range(SUBSTEPS):
            # Velocity loop: first-order lag toward the command, rate-limited (accel limits);
            # it snaps onto the command once within _SETTLE, so a stop ends exactly at rest
            # (and the legs are exactly still) instead of decaying forever.
            c0 = u0 if abs(u0 - c0) < _SETTLE else c0 + min(max(al * (u0 - c0), -l0), l0)
            c1 = u1 if abs(u1 - c1) < _SETTLE else c1 + min(max(al * (u1 - c1), -l1), l1)
            c2 = u2 if abs(u2 - c2) < _SETTLE else c2 + min(max(al * (u2 - c2), -l2), l2)
            phase += phase_rate_scalar(c0, c1, c2, self.gait) * TIMESTEP
            yaw = d.qpos[2]
            cy, sy = math.cos(yaw), math.sin(yaw)
            d.ctrl[:] = (cy * c0 - sy * c1, sy * c0 + cy * c1, c2)
            mj.mj_step(m, d)
            contact = contact or d.ncon > 0  # only the footprint box can touch anything
        self.cmd[:] = (c0, c1, c2)
        self.phase = phase % 1.0
        self._set_legs()
        self.elapsed += 1
        truncated = self.elapsed >= self.max_episode_steps
        return self._obs(), 0.0, False, truncated, {"contact": bool(contact)}

    def _set_legs(self) -> None:
        # Kinematic legs: positions from the gait, zero joint velocity (their motion comes from
        # the gait phase, not from integrating the leg dynamics).
        self.data.qpos[3:] = joint_angles(self.phase, self.cmd, self.gait)
        self.data.qvel[3:] = 0.0

    def teleport(self, position: np.ndarray) -> np.ndarray:
        """Put the robot at (x, y) keeping its yaw, or at (x, y, yaw); at rest, legs neutral.
        Refuses (``ValueError``) a pose the robot cannot stand on: outside the room, or with its
        collision box (at that yaw) overlapping a wall or furniture. Without this a
        perturbation's ring round the office door put the robot past the north wall."""
        p = np.asarray(position, dtype=np.float64).ravel()
        if p.shape[0] < 2 or not np.all(np.isfinite(p)):
            raise ValueError(f"position {p.tolist()} is not a finite (x, y[, yaw])")
        yaw = float(p[2]) if p.shape[0] >= 3 else float(self.data.qpos[2])
        x0, x1, y0, y1 = self.room.bounds
        if not (x0 <= p[0] <= x1 and y0 <= p[1] <= y1) or rectangle_overlaps(
                p[:2], FOOTPRINT_HALF, yaw, self._boxes):
            raise ValueError(f"position {p.tolist()} is not free in {self.env_id}")
        d = self.data
        d.qpos[0], d.qpos[1] = p[0], p[1]
        if p.shape[0] >= 3:
            d.qpos[2] = wrap_angle(float(p[2]))
        d.qvel[:] = 0.0
        d.qacc_warmstart[:] = 0.0
        self.cmd[:] = 0.0
        self._set_legs()
        self._mj.mj_kinematics(self.model, d)
        return self._obs()

    # ------------------------------------------------------------------ control & space
    def track(self, obs: np.ndarray, target: np.ndarray) -> np.ndarray:
        """Body-frame command moving from ``obs`` toward the planned next state ``target``.

        ``target`` = (x, y, yaw, vx, vy, yaw rate) (world-frame velocities, as in obs): the
        planned velocities are the feed-forward and the deviation from where the plan expects
        the robot after one step, p_target - (p + v_target dt), is corrected with gain
        ``KP_POS`` (heading likewise with ``KP_YAW``); the world-frame velocity is rotated into
        the body frame and clipped to the limits. A target of (x, y) or (x, y, yaw) only is
        reached in one step (its implied velocity is the feed-forward); (x, y) keeps the yaw
        pointing along the motion.
        """
        o = np.asarray(obs, dtype=np.float64).ravel()
        t = np.asarray(target, dtype=np.float64).ravel()
        x, y, yaw = o[0], o[1], o[2]
        dpx, dpy = t[0] - x, t[1] - y
        if t.shape[0] >= 6:
            yaw_t, vtx, vty, wt = t[2], t[3], t[4], t[5]
        else:
            vtx, vty = dpx / DT, dpy / DT
            if t.shape[0] >= 3:
                yaw_t = t[2]
            else:
                yaw_t = math.atan2(dpy, dpx) if math.hypot(dpx, dpy) > 1e-3 else yaw
            wt = wrap_angle(float(yaw_t - yaw)) / DT
        vwx = vtx + KP_POS * (dpx - vtx * DT)
        vwy = vty + KP_POS * (dpy - vty * DT)
        w = wt + KP_YAW * wrap_angle(float(yaw_t - yaw - wt * DT))
        c, s = math.cos(yaw), math.sin(yaw)
        cmd = np.array([c * vwx + s * vwy, -s * vwx + c * vwy, w])
        return np.clip(cmd, self.action_low, self.action_high)

    def is_free(self, xy: np.ndarray, clearance: float = CLEARANCE) -> np.ndarray:
        """Whether positions (N, 2) keep ``clearance`` from every wall and furniture box."""
        return box_distance(np.asarray(xy).reshape(-1, 2), self._boxes) >= clearance

    def sample_free_position(self, rng: np.random.Generator) -> np.ndarray:
        """A uniform random (x, y) where the robot's footprint, at any yaw, clears everything
        by a margin (and that the occupancy grid can plan from)."""
        x0, x1, y0, y1 = self.room.bounds
        while True:
            cand = rng.uniform((x0, y0), (x1, y1), size=(32, 2))
            ok = self.is_free(cand)
            for k in np.flatnonzero(ok):
                if self.grid.free[self.grid.cell(cand[k])]:
                    return cand[k].copy()

    def base_contacts(self) -> int:
        """Number of contacts of the robot's collision box now."""
        d = self.data
        if d.ncon == 0:
            return 0
        g = d.contact.geom[: d.ncon]
        return int(np.sum((g[:, 0] == self._footprint_id) | (g[:, 1] == self._footprint_id)))

    # ------------------------------------------------------------------ views
    def _forward(self) -> None:
        # mj_forward refreshes positions for drawing; keep the warm start so that rendering
        # never changes what the next step computes.
        ws = self.data.qacc_warmstart.copy()
        self._mj.mj_forward(self.model, self.data)
        self.data.qacc_warmstart[:] = ws

    def region_colors(self, roles: Mapping[str, str] | None = None) -> dict[str, RGB]:
        """Each region's colour (RGB 0-255) exactly as ``schematic.draw_schematic`` picks it:
        by role (``ROLE_COLORS``; a proposition not named is "neutral") when ``roles`` is
        given, else by region index (``REGION_PALETTE``): ``schematic.region_colors``."""
        from doppler_cli.envs.schematic import region_colors

        return {r.name: c for r, c in zip(self.region_spec.regions,
                                          region_colors(self.region_spec, roles), strict=True)}

    def _paint_regions(self, roles: Mapping[str, str] | None) -> None:
        # Visual only (the discs collide with nothing): the sim state is not touched.
        for name, rgb in self.region_colors(roles).items():
            gid = self._region_geoms.get(name)
            if gid is not None:
                self.model.geom_rgba[gid] = region_rgba(rgb)

    def render(self, camera: str = "overview", *,
               roles: Mapping[str, str] | None = None) -> np.ndarray:
        """An off-screen RGB frame (H, W, 3) uint8: ``overview`` (elevated view of the whole
        room) or ``follow`` (a close camera tracking the robot). The region discs take the
        colours the schematic gives them (``region_colors``): pass the same ``roles`` as to
        ``draw_schematic`` (e.g. a video's roles of the step) for the same colours there."""
        self._paint_regions(roles)
        return self._render_camera(camera)

    def _render_camera(self, camera: str) -> np.ndarray:
        from doppler_cli.envs.rendering import make_renderer

        mj = self._mj
        if self._renderer is None:
            h, w = self.render_size
            self._renderer = make_renderer(self.model, height=h, width=w)
        self._forward()
        cam = mj.MjvCamera()
        cam.type = mj.mjtCamera.mjCAMERA_FREE
        if camera == "overview":
            x0, x1, y0, y1 = self.room.bounds
            cam.lookat[:] = ((x0 + x1) / 2, (y0 + y1) / 2 - 0.25, 0.0)
            cam.distance, cam.elevation, cam.azimuth = 9.0, -67.0, 90.0
        elif camera == "follow":
            cam.lookat[:] = (self.data.qpos[0], self.data.qpos[1], 0.2)
            cam.distance, cam.elevation, cam.azimuth = 2.0, -45.0, 75.0
        else:
            raise InputError(f"unknown camera '{camera}' (overview, follow)")
        self._renderer.update_scene(self.data, camera=cam)
        return self._renderer.render().copy()

    def render_follow(self, *, roles: Mapping[str, str] | None = None) -> np.ndarray:
        """A frame from the camera that follows the robot."""
        return self.render(camera="follow", roles=roles)

    def schematic(self) -> Schematic:
        t = WALL_THICKNESS
        x0, x1, y0, y1 = self.room.bounds
        return Schematic(bounds=(x0 - t, x1 + t, y0 - t, y1 + t),
                         walls=[tuple(b) for b in self._boxes], regions=self.region_spec)

    def spec(self) -> dict[str, Any]:
        return {
            "env_id": self.env_id,
            "obs": list(OBS_NAMES),
            "obs_frame": "world-frame linear velocities; yaw wrapped to (-pi, pi]",
            "action": list(ACTION_NAMES),
            "action_frame": "body frame",
            "action_low": self.action_low.tolist(),
            "action_high": self.action_high.tolist(),
            "dt": DT,
            "substeps": SUBSTEPS,
            "timestep": TIMESTEP,
            "velocity_loop": {"tau": self.tau, "accel_limit": list(self.accel_limit)},
            "control_noise": self.control_noise,
            "max_episode_steps": self.max_episode_steps,
            "robot": {"model": "Go2-sized, 12 kinematic leg joints, planar base",
                      "mass": float(self.model.body_subtreemass[self._base_id]),
                      "base_height": BASE_Z, "footprint_half": list(FOOTPRINT_HALF),
                      "clearance": CLEARANCE, "joints": list(JOINT_NAMES),
                      "gait": {"kind": "trot", **self.gait.to_dict()}},
            "tracking": {"kp_pos": KP_POS, "kp_yaw": KP_YAW},
            "layout": self.room.layout_dict(),
            "regions": self.region_spec.to_dict(),
            "state_layout": self.state_layout,
        }

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None


def make_collector(room: str = "lab", **settings: Any) -> Collector:
    """The quadruped's scripted non-expert collector (registry entry point; the collector
    lives in :mod:`.quadruped_collector`, which builds on this env)."""
    from doppler_cli.envs.quadruped_collector import make_collector as make

    return make(room, **settings)
