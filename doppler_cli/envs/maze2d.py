"""Maze2d (maze2d-medium, maze2d-large): D4RL's MuJoCo point mass in a maze, and its collector.

Public API:

- ``Maze2dEnv(layout="medium"|"large", render_height=480)``: the ``base.Env`` contract.
  obs = (x, y, vx, vy) float64 = (qpos, qvel); action = 2-D force command in [-1, 1].
  Extra helpers: ``is_free(xy)``, ``wall_distance(xy)``, ``cells`` (free cells, D4RL order),
  ``goal`` (D4RL's 'G' cell, the sparse-reward target), ``model``/``data`` (MuJoCo).
  ``reset(options=...)`` accepts ``sim_state`` (exact), ``position`` (at rest) or ``cell``
  (D4RL's ``reset_to_location``: cell + U(-0.1, 0.1), velocity N(0, 0.1)).
- ``Maze2dWaypointCollector`` / ``make_collector(layout=..., **settings)``: D4RL's maze2d data
  collection (Q-iteration waypoints to random goal cells, PD control, Gaussian action noise).

Physics as D4RL's ``point_maze`` builds it (maze_model.py): sphere radius 0.1 on slide joints x
and y with damping 1, motors gear 100 with ctrlrange +-1, timestep 0.01, Euler, 20 solver
iterations, frictionless (condim 1) contacts with margin 0.002, frame_skip 1, velocity clipped
to +-5. Coordinates exactly as D4RL: see ``maze2d_layouts`` (obs (x, y) = slide qpos, the
particle body at world (1.2, 1.2), wall cell (i, j) a box at world (i + 1, j + 1)).

Deliberate differences from D4RL, none of which changes a trajectory of positions:
- the ground plane does not collide with the sphere (in D4RL it touches it, but the contact
  normal is z, which no joint moves, so it never exerts anything; skipping it saves time);
- solver warm-start is off, so a step depends only on (qpos, qvel, ctrl) and
  ``set_sim_state`` replays bit-exactly (D4RL's warm-start makes replays differ at ~1e-12);
- velocity is clipped after the step as well as before (D4RL clips only before), so observed
  velocities are always within +-5; the state each step starts from is the same as D4RL's;
- rendering only: light floor checker aligned with the cells, dark walls, a black point, and
  the regions drawn as translucent non-colliding sites (walls hide their parts inside walls),
  coloured by index or, with ``render(roles=...)``, by role as ``draw_schematic`` colours them.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numpy as np

from doppler_cli.envs import maze2d_layouts as L
from doppler_cli.envs.base import Collector, Env, Schematic
from doppler_cli.envs.regions import RegionSpec, boxes
from doppler_cli.errors import InputError

RADIUS = 0.1
TIMESTEP = 0.01
DAMPING = 1.0
GEAR = 100.0
CTRL_LIMIT = 1.0
VEL_LIMIT = 5.0
FRAME_SKIP = 1
GOAL_RADIUS = 0.5  # D4RL's sparse reward: 1 within 0.5 of the goal
PROPOSITIONS = [f"p{k}" for k in range(6)]

# Rendering: regions sit just above the floor, under the walls' tops and the particle.
_REGION_Z = -0.095
_REGION_ALPHA = 0.6  # the index-coloured region sites' opacity over the lit floor
# What the headlight (ambient .4 + diffuse .8, from the camera's position) multiplies an
# upward-facing surface's colour by in the top camera: from 1.20 at the mazes' edges to 1.26
# right under the camera on the region sites; the middle keeps every region within ~6 levels.
_LIGHT_GAIN = 1.23


def _import_mujoco() -> Any:
    from doppler_cli.envs.rendering import import_mujoco

    return import_mujoco()


def _region_spec(layout: str) -> RegionSpec:
    return boxes(PROPOSITIONS, L.REGION_CENTERS[layout], L.REGION_HALF[layout])


def _rgba(rgb: tuple[int, int, int], a: float) -> str:
    return " ".join(f"{c / 255:.4f}" for c in rgb) + f" {a}"


def build_xml(layout_str: str, region_spec: RegionSpec, *, height: int, width: int) -> str:
    """MJCF of D4RL's point maze (physics identical), plus a top-down camera and region sites."""
    from doppler_cli.envs.schematic import REGION_PALETTE

    walls = L.parse_layout(layout_str)
    n, m = walls.shape
    # The maze spans world [0.5, n + 0.5] x [0.5, m + 0.5]; the orthographic camera's fovy is
    # the vertical extent in length units, and the image aspect ratio gives the horizontal one.
    cx, cy = (n + 1) / 2.0, (m + 1) / 2.0
    wall_geoms = "\n".join(
        f'    <geom name="wall_{i}_{j}" type="box" material="wall" conaffinity="1" '
        f'pos="{i + L.WALL_OFFSET} {j + L.WALL_OFFSET} 0" size="0.5 0.5 0.2"/>'
        for i, j in L.wall_cells(layout_str)
    )
    sites = "\n".join(
        f'    <site name="region_{r.name}" type="box" '
        f'pos="{r.center[0] + L.PARTICLE_OFFSET} {r.center[1] + L.PARTICLE_OFFSET} {_REGION_Z}" '
        f'size="{r.half[0] if r.half else r.radius} {r.half[1] if r.half else r.radius} 0.005" '
        f'rgba="{_rgba(REGION_PALETTE[k % len(REGION_PALETTE)], _REGION_ALPHA)}"/>'
        for k, r in enumerate(region_spec.regions)
    )
    return f"""<mujoco model="point_maze">
  <compiler inertiafromgeom="true" angle="radian"/>
  <option timestep="{TIMESTEP}" gravity="0 0 0" iterations="20" integrator="Euler">
    <flag warmstart="disable"/>
  </option>
  <default>
    <joint damping="{DAMPING}" limited="false"/>
    <geom friction=".5 .1 .1" density="1000" margin="0.002" condim="1" contype="2"
          conaffinity="1"/>
  </default>
  <asset>
    <!-- Light floor, dark walls, like the schematic, so the region colours read the same in
         both halves of a composed video frame (D4RL: dark blue floor, brown walls). -->
    <texture type="2d" name="groundplane" builtin="checker" rgb1="0.86 0.87 0.89"
             rgb2="0.78 0.80 0.83" width="100" height="100"/>
    <material name="groundplane" texture="groundplane" texrepeat="40 40"/>
    <material name="wall" rgba="0.22 0.23 0.26 1"/>
  </asset>
  <visual>
    <headlight ambient=".4 .4 .4" diffuse=".8 .8 .8" specular="0.1 0.1 0.1"/>
    <map znear=".01"/>
    <!-- no multisampling: off-screen frames in software GL are much cheaper without it; the
         top-down view is axis-aligned, so only the point's outline loses antialiasing -->
    <quality offsamples="0"/>
    <global offwidth="{max(width, 640)}" offheight="{max(height, 480)}"/>
  </visual>
  <worldbody>
    <!-- checker squares of one unit with edges on the cell edges (k + 0.5) -->
    <geom name="ground" type="plane" size="40 40 0.25" pos="0.5 0.5 -0.1" contype="0"
          conaffinity="0" material="groundplane"/>
    <camera name="top" pos="{cx} {cy} 5" xyaxes="0 1 0 -1 0 0" projection="orthographic"
            fovy="{n}"/>
    <body name="particle" pos="{L.PARTICLE_OFFSET} {L.PARTICLE_OFFSET} 0">
      <geom name="particle_geom" type="sphere" size="{RADIUS}" rgba="0.05 0.05 0.05 1"
            contype="1"/>
      <joint name="ball_x" type="slide" pos="0 0 0" axis="1 0 0"/>
      <joint name="ball_y" type="slide" pos="0 0 0" axis="0 1 0"/>
    </body>
{wall_geoms}
{sites}
  </worldbody>
  <actuator>
    <motor joint="ball_x" ctrlrange="-{CTRL_LIMIT} {CTRL_LIMIT}" ctrllimited="true"
           gear="{GEAR}"/>
    <motor joint="ball_y" ctrlrange="-{CTRL_LIMIT} {CTRL_LIMIT}" ctrllimited="true"
           gear="{GEAR}"/>
  </actuator>
</mujoco>
"""


class Maze2dEnv(Env):
    """D4RL maze2d as a ``base.Env``; see the module docstring."""

    obs_dim = 4
    act_dim = 2

    def __init__(self, layout: str = "medium", render_height: int = 480) -> None:
        mujoco = _import_mujoco()
        if layout not in L.LAYOUTS:
            raise InputError(f"unknown maze2d layout '{layout}' (known: {', '.join(L.LAYOUTS)})")
        self.layout = layout
        self.layout_str = L.LAYOUTS[layout]
        self.env_id = f"maze2d-{layout}"
        self.max_episode_steps = L.MAX_EPISODE_STEPS[layout]
        self.action_low = np.full(2, -CTRL_LIMIT, dtype=np.float32)
        self.action_high = np.full(2, CTRL_LIMIT, dtype=np.float32)
        self.region_spec = _region_spec(layout)
        self.walls = L.parse_layout(self.layout_str)
        self.cells = L.free_cells(self.layout_str)
        g = L.goal_cell(self.layout_str)
        self.goal = np.asarray(g if g is not None else self.cells[0], dtype=np.float64)
        self._wall_boxes = L.wall_boxes_obs(self.layout_str)

        n, m = self.walls.shape
        self._render_h = int(render_height)
        self._render_w = int(round(render_height * m / n))
        self.model = mujoco.MjModel.from_xml_string(
            build_xml(self.layout_str, self.region_spec, height=self._render_h,
                      width=self._render_w)
        )
        self.data = mujoco.MjData(self.model)
        self._mj = mujoco
        self._renderer: Any = None
        self._region_sites = [mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_SITE,
                                                f"region_{r.name}")
                              for r in self.region_spec.regions]
        # The XML's index colours, restored exactly for roles=None.
        self._index_rgba = self.model.site_rgba[self._region_sites].copy()
        self._rng = np.random.default_rng()
        self._t = 0
        mujoco.mj_forward(self.model, self.data)

    # -- state -----------------------------------------------------------------------------
    def _obs(self) -> np.ndarray:
        return np.concatenate([self.data.qpos, self.data.qvel])

    def _put(self, qpos: np.ndarray, qvel: np.ndarray) -> np.ndarray:
        d = self.data
        d.qpos[:] = qpos
        d.qvel[:] = qvel
        d.time = 0.0
        self._mj.mj_forward(self.model, d)
        return self._obs()

    def get_sim_state(self) -> np.ndarray:
        """[qpos (2), qvel (2)] float64: all the state there is (warm-start is off)."""
        return self._obs()

    def set_sim_state(self, state: np.ndarray) -> np.ndarray:
        s = np.asarray(state, dtype=np.float64).reshape(-1)
        if s.shape != (4,) or not np.all(np.isfinite(s)):
            raise ValueError(f"maze2d sim state must be 4 finite numbers, got {s.shape}")
        return self._put(s[:2], s[2:])

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """D4RL's reset_model (random free cell + U(-0.1, 0.1), velocity N(0, 0.1)), or start
        from ``options['sim_state']``, ``options['position']`` (at rest) or ``options['cell']``."""
        if seed is not None:
            self._rng = np.random.default_rng(seed)
        self._t = 0
        opts = options or {}
        if opts.get("sim_state") is not None:
            obs = self.set_sim_state(opts["sim_state"])
        elif opts.get("position") is not None:
            obs = self.teleport(opts["position"])
        else:
            if opts.get("cell") is not None:
                cell = np.asarray(opts["cell"], dtype=np.float64).reshape(2)
            else:
                cell = np.asarray(self.cells[self._rng.integers(len(self.cells))], np.float64)
            qpos = cell + self._rng.uniform(-0.1, 0.1, size=2)
            qvel = self._rng.normal(0.0, 0.1, size=2)
            obs = self._put(qpos, qvel)
        return obs, {}

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        a = np.asarray(action, dtype=np.float64).reshape(-1)
        if a.shape != (2,) or not (math.isfinite(a[0]) and math.isfinite(a[1])):
            raise ValueError(f"maze2d action must be 2 finite numbers, got {action!r}")
        d = self.data
        qv = d.qvel
        # D4RL clips the velocity before simulating; we also clip after (see module doc).
        if abs(qv[0]) > VEL_LIMIT or abs(qv[1]) > VEL_LIMIT:
            np.clip(qv, -VEL_LIMIT, VEL_LIMIT, out=qv)
        np.clip(a, -CTRL_LIMIT, CTRL_LIMIT, out=d.ctrl)
        self._mj.mj_step(self.model, d, FRAME_SKIP)
        if abs(qv[0]) > VEL_LIMIT or abs(qv[1]) > VEL_LIMIT:
            np.clip(qv, -VEL_LIMIT, VEL_LIMIT, out=qv)
        obs = self._obs()
        self._t += 1
        dx, dy = obs[0] - self.goal[0], obs[1] - self.goal[1]
        reward = 1.0 if dx * dx + dy * dy <= GOAL_RADIUS * GOAL_RADIUS else 0.0
        return obs, reward, False, self._t >= self.max_episode_steps, {}

    # -- control and geometry ----------------------------------------------------------------
    def track(self, obs: np.ndarray, target: np.ndarray) -> np.ndarray:
        """Diffuser's maze2d controller: a = (target_pos - pos) + (target_vel - vel), clipped.
        Works on single obs (4,) or batches (..., 4)."""
        o = np.asarray(obs, dtype=np.float64)
        t = np.asarray(target, dtype=np.float64)
        a = (t[..., :2] - o[..., :2]) + (t[..., 2:4] - o[..., 2:4])
        return np.clip(a, -CTRL_LIMIT, CTRL_LIMIT)

    def wall_distance(self, xy: np.ndarray) -> np.ndarray:
        """Distance (N,) from obs positions to the nearest wall (0 inside a wall)."""
        return L.wall_distance(xy, self._wall_boxes)

    def is_free(self, xy: np.ndarray, radius: float = RADIUS) -> np.ndarray:
        """Whether a point of ``radius`` at each obs position (N, 2) clears every wall."""
        return self.wall_distance(xy) >= radius

    def sample_free_position(self, rng: np.random.Generator) -> np.ndarray:
        """Uniform over a uniformly chosen free cell (its geometric square, centre (i-0.2,
        j-0.2), +-0.5), rejecting points whose 0.1-radius disc would touch a wall."""
        margin = RADIUS + 1e-3
        for _ in range(1000):
            i, j = self.cells[rng.integers(len(self.cells))]
            c = np.array([i, j], dtype=np.float64) - L.OBS_WALL_SHIFT
            xy = c + rng.uniform(-L.CELL_HALF, L.CELL_HALF, size=2)
            if self.wall_distance(xy)[0] >= margin:
                return xy
        raise RuntimeError("no free position found (maze has no free space?)")  # unreachable

    def teleport(self, position: np.ndarray) -> np.ndarray:
        """Put the point at ``position`` at rest; refuses positions that overlap a wall."""
        p = np.asarray(position, dtype=np.float64).reshape(-1)[:2]
        if not np.all(np.isfinite(p)) or not bool(self.is_free(p, RADIUS - 1e-9)[0]):
            raise ValueError(f"position {p.tolist()} is not collision-free in {self.env_id}")
        return self._put(p, np.zeros(2))

    # -- description -------------------------------------------------------------------------
    def schematic(self) -> Schematic:
        """Walls in obs coordinates (wall cell (i, j) -> centre (i-0.2, j-0.2), half 0.5),
        bounds (xmin, xmax, ymin, ymax), x drawn downwards like D4RL's picture of a layout."""
        return Schematic(
            bounds=L.obs_bounds(self.layout_str),
            walls=[(float(cx), float(cy), float(hx), float(hy))
                   for cx, cy, hx, hy in self._wall_boxes],
            regions=self.region_spec,
            x_down=True,
        )

    def spec(self) -> dict[str, Any]:
        return {
            "id": self.env_id,
            "domain": "maze2d",
            "layout": self.layout,
            "layout_string": self.layout_str,
            "obs": ["x", "y", "vx", "vy"],
            "action": ["fx", "fy"],
            "obs_dim": self.obs_dim,
            "act_dim": self.act_dim,
            "action_low": self.action_low.tolist(),
            "action_high": self.action_high.tolist(),
            "max_episode_steps": self.max_episode_steps,
            "physics": {
                "engine": f"mujoco {self._mj.__version__}",
                "radius": RADIUS, "timestep": TIMESTEP, "frame_skip": FRAME_SKIP,
                "damping": DAMPING, "gear": GEAR, "ctrlrange": [-CTRL_LIMIT, CTRL_LIMIT],
                "velocity_clip": VEL_LIMIT, "integrator": "Euler", "iterations": 20,
                "warmstart": False, "contact_margin": 0.002, "condim": 1,
            },
            "coordinates": {
                "obs_to_world_offset": L.PARTICLE_OFFSET,
                "wall_cell_world": "(i + 1, j + 1), half 0.5",
                "wall_cell_obs_center": "(i - 0.2, j - 0.2), half 0.5",
            },
            "bounds": list(L.obs_bounds(self.layout_str)),
            "goal": self.goal.tolist(),
            "reward": {"type": "sparse", "radius": GOAL_RADIUS},
            "sim_state": ["qpos_x", "qpos_y", "qvel_x", "qvel_y"],
            "regions": self.region_spec.to_dict(),
        }

    # -- rendering ---------------------------------------------------------------------------
    def region_rgba(self, roles: Mapping[str, str] | None = None) -> np.ndarray:
        """The region sites' MuJoCo rgba (P, 4) for ``roles``: the role colours
        ``schematic.region_colors`` gives, made to show as ``draw_schematic`` fills them
        (``schematic.lit_fill_rgba`` at the headlight's gain: the translucent index-coloured
        sites, brightened by the light, come out far more saturated than the schematic's pastel
        fill); ``None`` gives the XML's translucent index colours exactly."""
        from doppler_cli.envs.schematic import lit_fill_rgba, region_colors

        if roles is None:
            return self._index_rgba.copy()
        return np.array([lit_fill_rgba(c, _LIGHT_GAIN)
                         for c in region_colors(self.region_spec, roles)], dtype=np.float32)

    def render(self, *, roles: Mapping[str, str] | None = None) -> np.ndarray:
        """Top-down orthographic frame of the whole maze (RGB uint8), regions labelled.

        The regions take the colours ``draw_schematic`` gives them for the same ``roles``
        (``schematic.region_colors``); ``None`` colours them by index. Only the sites' rgba
        (visual, collision-free) changes: the simulation state is untouched."""
        from doppler_cli.envs.schematic import put_label

        self.model.site_rgba[self._region_sites] = self.region_rgba(roles)
        img = self._render_camera()
        # Orthographic camera: world -> pixel is affine. Row grows with world x from the top
        # edge x = 0.5, column with world y from y = 0.5.
        ppu = self._render_h / self.walls.shape[0]
        for r in self.region_spec.regions:
            wx, wy = r.center[0] + L.PARTICLE_OFFSET, r.center[1] + L.PARTICLE_OFFSET
            put_label(img, r.name, ((wy - 0.5) * ppu, (wx - 0.5) * ppu), scale=0.45)
        return img

    def _render_camera(self) -> np.ndarray:
        """The top camera's frame as the model's rgba stand now (no labels, no repainting)."""
        from doppler_cli.envs.rendering import make_renderer

        if self._renderer is None:
            self._renderer = make_renderer(self.model, height=self._render_h,
                                           width=self._render_w)
        self._renderer.update_scene(self.data, camera="top")
        return np.array(self._renderer.render(), copy=True)

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None


class Maze2dWaypointCollector(Collector):
    """D4RL's maze2d data collection (scripts/generation/generate_maze2d_datasets.py with
    ``--noisy``, and pointmaze/waypoint_controller.py):

    - a goal cell is drawn uniformly from the free cells (D4RL's ``set_target``);
    - Q-iteration on the grid (50 iterations, discount 0.99) gives the greedy cell path from
      the gridified position (``round``) to the goal; every waypoint but the goal is jittered
      by -U(0, 0.2) per axis; the controller moves to the next waypoint when within
      ``solve_thresh`` of it and the last displacement is under 0.1 per step;
    - action = p_gain * (waypoint - pos) + d_gain * vel, clipped to +-1, plus N(0, noise^2),
      clipped again;
    - an episode ends once the point is within ``goal_radius`` of the goal cell (D4RL switches
      goals only when within 0.1 and nearly at rest; this collector cuts at 0.5, DESIGN §5.3),
      or at max_steps.

    With ``chain=True`` (the default) an episode starts where the previous one on the same env
    ended, so consecutive episodes form D4RL's continuous stream; the first episode, and every
    one with ``chain=False``, starts from a fresh ``env.reset`` seeded from ``rng``. Goals already
    reached at the start are redrawn so no episode is empty. Everything random is drawn from the
    ``rng`` passed in, so a seed fixes the data. The grid policy is cached per goal cell.

    Applied actions are rounded to float32 first, so the dataset's float32 actions replay the
    recorded states bit-exactly from ``sim_state``.
    """

    name = "maze2d-waypoint"

    def __init__(
        self,
        layout: str = "medium",
        *,
        p_gain: float = 10.0,
        d_gain: float = -1.0,
        action_noise: float = 0.5,
        goal_radius: float = 0.5,
        solve_thresh: float = 0.1,
        vel_thresh: float = 0.1,
        chain: bool = True,
    ) -> None:
        if layout not in L.LAYOUTS:
            raise InputError(f"unknown maze2d layout '{layout}' (known: {', '.join(L.LAYOUTS)})")
        self.layout = layout
        self.layout_str = L.LAYOUTS[layout]
        self.p_gain = float(p_gain)
        self.d_gain = float(d_gain)
        self.action_noise = float(action_noise)
        self.goal_radius = float(goal_radius)
        self.solve_thresh = float(solve_thresh)
        self.vel_thresh = float(vel_thresh)
        self.chain = bool(chain)
        self._walls = L.parse_layout(self.layout_str)
        self._cells = L.free_cells(self.layout_str)
        self._last: tuple[int, np.ndarray] | None = None  # (id(env), final sim state)
        self.last_goal: tuple[int, int] | None = None  # goal cell of the latest episode
        self.last_reached: bool = False  # whether the latest episode ended at its goal

    def settings(self) -> dict[str, Any]:
        return {
            "layout": self.layout, "p_gain": self.p_gain, "d_gain": self.d_gain,
            "action_noise": self.action_noise, "goal_radius": self.goal_radius,
            "solve_thresh": self.solve_thresh, "vel_thresh": self.vel_thresh,
            "chain": self.chain, "q_iteration": {"iterations": 50, "discount": 0.99},
            "waypoint_jitter": 0.2,
        }

    def _waypoints(self, pos: tuple[float, float], goal: tuple[int, int],
                   rng: np.random.Generator) -> list[tuple[float, float]]:
        """D4RL's ``_new_target``: roll the greedy grid policy out from the gridified start."""
        n, m = self._walls.shape
        succ = L.greedy_next_state(self.layout_str, goal)
        start = (min(max(int(round(pos[0])), 0), n - 1), min(max(int(round(pos[1])), 0), m - 1))
        s, g = L.state_index(start, n), L.state_index(goal, n)
        cells: list[tuple[int, int]] = []
        for _ in range(100):
            s = succ[s]
            cells.append(L.index_cell(s, n))
            if s == g:
                break
        jitter = rng.uniform(size=(len(cells), 2)) * 0.2
        wps = [(float(c[0] - jitter[k, 0]), float(c[1] - jitter[k, 1])) for k, c in
               enumerate(cells)]
        if L.state_index(cells[-1], n) == g:
            wps[-1] = (float(goal[0]), float(goal[1]))  # the goal itself is not jittered
        return wps

    def episode(self, env: Env, rng: np.random.Generator, max_steps: int) -> dict[str, np.ndarray]:
        if not isinstance(env, Maze2dEnv) or env.layout != self.layout:
            raise ValueError(f"collector for maze2d-{self.layout} got env "
                             f"{getattr(env, 'env_id', type(env).__name__)}")
        max_steps = int(max_steps)
        if max_steps < 1:
            raise ValueError("max_steps must be at least 1")
        if self.chain and self._last is not None and self._last[0] == id(env):
            env.reset(options={"sim_state": self._last[1]})
        else:
            env.reset(seed=int(rng.integers(0, 2**63 - 1)))

        mj, model, d = env._mj, env.model, env.data
        qpos, qvel, ctrl = d.qpos, d.qvel, d.ctrl
        x, y = float(qpos[0]), float(qpos[1])
        r2 = self.goal_radius * self.goal_radius
        for _ in range(1000):
            gi, gj = self._cells[rng.integers(len(self._cells))]
            if (x - gi) ** 2 + (y - gj) ** 2 > r2:
                break
        gx, gy = float(gi), float(gj)
        wps = self._waypoints((x, y), (gi, gj), rng)
        n_wp = len(wps)
        wp_idx = 0
        px, py = float(round(x)), float(round(y))  # D4RL: prev location = gridified start
        noise = rng.normal(0.0, self.action_noise, size=(max_steps, 2)) if self.action_noise \
            else np.zeros((max_steps, 2))
        noise_l = noise.tolist()

        states = np.empty((max_steps, 4))
        acts = np.empty((max_steps, 2), dtype=np.float32)
        kp, kd = self.p_gain, self.d_gain
        solve, vth = self.solve_thresh, self.vel_thresh
        f32 = np.float32
        hypot = math.hypot
        reached = False
        t = 0
        while t < max_steps:
            st = states[t]
            st[0:2] = qpos
            st[2:4] = qvel
            x, y, vx, vy = st.tolist()
            if t and (x - gx) * (x - gx) + (y - gy) * (y - gy) <= r2:
                reached = True
                break
            vel_norm = hypot(px - x, py - y)
            not_solved = hypot(x - gx, y - gy) >= solve or vel_norm >= vth
            if not_solved:
                wx, wy = wps[wp_idx]
                if hypot(x - wx, y - wy) < solve and vel_norm < vth and wp_idx < n_wp - 1:
                    wp_idx += 1
            else:
                wx, wy = gx, gy
            ax = kp * (wx - x) + kd * vx
            ay = kp * (wy - y) + kd * vy
            ax = -1.0 if ax < -1.0 else (1.0 if ax > 1.0 else ax)
            ay = -1.0 if ay < -1.0 else (1.0 if ay > 1.0 else ay)
            nx, ny = noise_l[t]
            ax += nx
            ay += ny
            ax = -1.0 if ax < -1.0 else (1.0 if ax > 1.0 else ax)
            ay = -1.0 if ay < -1.0 else (1.0 if ay > 1.0 else ay)
            # Round to float32 so the stored action is exactly the applied one.
            ax, ay = float(f32(ax)), float(f32(ay))
            acts[t, 0] = ax
            acts[t, 1] = ay
            px, py = x, y
            # Same sequence as Maze2dEnv.step: clip velocity, act, step, clip velocity.
            if vx > VEL_LIMIT or vx < -VEL_LIMIT or vy > VEL_LIMIT or vy < -VEL_LIMIT:
                np.clip(qvel, -VEL_LIMIT, VEL_LIMIT, out=qvel)
            ctrl[0] = ax
            ctrl[1] = ay
            mj.mj_step(model, d)
            v0, v1 = qvel
            if v0 > VEL_LIMIT or v0 < -VEL_LIMIT or v1 > VEL_LIMIT or v1 < -VEL_LIMIT:
                np.clip(qvel, -VEL_LIMIT, VEL_LIMIT, out=qvel)
            t += 1
        if not reached and t == max_steps:
            x, y = float(qpos[0]), float(qpos[1])
            reached = (x - gx) ** 2 + (y - gy) ** 2 <= r2
        env._t += t
        self._last = (id(env), env.get_sim_state())
        self.last_goal = (gi, gj)
        self.last_reached = reached
        return {
            "obs": states[:t].astype(np.float32),
            "action": acts[:t].copy(),
            "sim_state": states[:t].copy(),
        }


def make_collector(layout: str = "medium", **settings: Any) -> Maze2dWaypointCollector:
    """The maze2d collector (registry entry point); ``settings`` are the collector's keywords."""
    return Maze2dWaypointCollector(layout, **settings)
