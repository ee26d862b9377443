"""Quadruped: collisions, the velocity loop, the gait, the layouts and labeler, state, collector.

Geometric expectations (penetration, region membership, layout intent) are computed here from
the room's boxes and circles with the test's own arithmetic, not the module's helpers.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from doppler_cli.envs import registry
from doppler_cli.envs.base import Schematic
from doppler_cli.envs.quadruped import (
    ACCEL_LIMIT,
    DT,
    QuadrupedEnv,
    make_collector,
    room_grid,
)
from doppler_cli.envs.quadruped_collector import QuadrupedWaypointCollector
from doppler_cli.envs.quadruped_gait import FOOT_RADIUS, NEUTRAL_ANGLES
from doppler_cli.envs.quadruped_grid import rectangle_overlaps
from doppler_cli.envs.quadruped_scene import FOOTPRINT_HALF
from doppler_cli.errors import InputError

ROOMS = ["lab", "office"]
# The paper's propositions per room, and the tasks' (target, must-avoid-before) legs.
PROPS = {"lab": ["table", "screen", "kitchen", "door"],
         "office": ["door", "corridor", "table", "seat"]}
TASK_LEGS = {"lab": [("screen", "table"), ("door", "kitchen")],
             "office": [("corridor", "door"), ("seat", "table")]}
TOL = 0.02  # allowed contact penetration (m): MuJoCo contacts are soft


@pytest.fixture(scope="module", params=ROOMS)
def env(request) -> QuadrupedEnv:
    e = QuadrupedEnv(request.param)
    yield e
    e.close()


def _footprint_points(obs: np.ndarray, n: int = 12) -> np.ndarray:
    """Points on the boundary of the robot's collision rectangle, in world coordinates."""
    hx, hy = FOOTPRINT_HALF
    t = np.linspace(-1, 1, n)
    local = np.concatenate([np.stack([t * hx, np.full(n, hy)], 1),
                            np.stack([t * hx, np.full(n, -hy)], 1),
                            np.stack([np.full(n, hx), t * hy], 1),
                            np.stack([np.full(n, -hx), t * hy], 1)])
    c, s = math.cos(obs[2]), math.sin(obs[2])
    return obs[:2] + local @ np.array([[c, s], [-s, c]])


def _penetration(points: np.ndarray, boxes) -> float:
    """Deepest a point lies inside any box (0 when all are outside)."""
    worst = 0.0
    for cx, cy, hx, hy in boxes:
        depth = np.minimum(hx - np.abs(points[:, 0] - cx), hy - np.abs(points[:, 1] - cy))
        worst = max(worst, float(depth.max()))
    return worst


def _run(env: QuadrupedEnv, action, steps: int) -> tuple[np.ndarray, list[bool]]:
    obs, contacts = [], []
    for _ in range(steps):
        o, _, _, _, info = env.step(action)
        obs.append(o)
        contacts.append(info["contact"])
    return np.array(obs), contacts


# ------------------------------------------------------------------------------- collisions


def test_cannot_walk_through_the_lab_table():
    env = QuadrupedEnv("lab")
    table = next(it for it in env.room.items if it.name == "lab_table")
    (cx, cy), (_, hy) = table.center, table.half
    south_face = cy - hy
    # Facing the table's south face, full speed ahead for 5 s.
    env.reset(options={"position": [cx, south_face - 1.0, math.pi / 2]})
    obs, contacts = _run(env, [1.0, 0.0, 0.0], 100)
    assert any(contacts) and env.base_contacts() > 0
    gap = south_face - obs[:, 1]  # base centre to the face
    assert gap.min() >= FOOTPRINT_HALF[0] - TOL
    assert abs(obs[-1, 3]) < 0.05 and abs(obs[-1, 4]) < 0.05  # held there, not sliding on
    # Sideways (vy) into it as well.
    env.reset(options={"position": [cx, south_face - 1.0, 0.0]})
    obs, contacts = _run(env, [0.0, 0.5, 0.0], 100)
    assert any(contacts)
    assert (south_face - obs[:, 1]).min() >= FOOTPRINT_HALF[1] - TOL


@pytest.mark.parametrize("room", ROOMS)
def test_never_penetrates_anything_while_driving_into_it(room):
    env = QuadrupedEnv(room)
    boxes = env.room.obstacle_boxes()
    rng = np.random.default_rng(3)
    n_contact = 0
    for k in range(4):
        env.reset(seed=k)
        # Full speed with a slow turn: the robot sweeps along walls and furniture.
        a = np.array([1.0, rng.uniform(-0.5, 0.5), rng.uniform(-0.6, 0.6)])
        for _ in range(120):
            o, _, _, _, info = env.step(a)
            n_contact += info["contact"]
            assert _penetration(_footprint_points(o), boxes) <= TOL
    assert n_contact > 50  # it did hit things


# --------------------------------------------------------------------------- velocity loop


def test_velocity_step_response_has_lag_and_respects_accel_limits():
    env = QuadrupedEnv("lab")
    env.reset(options={"position": [2.0, 4.0, 0.0]})
    obs, _ = _run(env, [1.0, 0.0, 0.0], 30)
    vx = obs[:, 3]  # world-frame vx; the robot faces +x
    assert vx[0] < 0.15  # lagged, not instantaneous
    dv = np.diff(np.concatenate([[0.0], vx]))
    assert dv.max() <= ACCEL_LIMIT[0] * DT + 0.01
    assert np.all(dv >= -1e-6)  # no overshoot on the way up
    assert vx[int(1.0 / DT)] > 0.95  # within a second
    assert vx.max() <= 1.0 + 1e-3
    # Braking is limited too, and the robot comes to rest exactly.
    obs, _ = _run(env, [0.0, 0.0, 0.0], 60)
    dv = np.diff(np.concatenate([[vx[-1]], obs[:, 3]]))
    assert dv.min() >= -ACCEL_LIMIT[0] * DT - 0.01
    assert np.abs(obs[-1, 3:]).max() < 1e-6
    # Yaw rate: the same shape with its own limit.
    obs, _ = _run(env, [0.0, 0.0, 1.5], 30)
    dw = np.diff(np.concatenate([[0.0], obs[:, 5]]))
    assert obs[0, 5] < 0.5 and dw.max() <= ACCEL_LIMIT[2] * DT + 0.02
    assert obs[-1, 5] == pytest.approx(1.5, abs=0.02)


def test_body_frame_commands():
    env = QuadrupedEnv("lab")
    env.reset(options={"position": [4.0, 4.2, math.pi / 2]})  # facing +y
    obs, _ = _run(env, [0.6, 0.0, 0.0], 20)
    assert obs[-1, 4] == pytest.approx(0.6, abs=0.02) and abs(obs[-1, 3]) < 0.02
    obs, _ = _run(env, [0.0, 0.4, 0.0], 30)  # body +y = world -x when facing +y
    assert obs[-1, 3] == pytest.approx(-0.4, abs=0.02) and abs(obs[-1, 4]) < 0.02


def test_actuation_noise_is_seeded():
    def trace(noise: float, seed: int) -> np.ndarray:
        env = QuadrupedEnv("office", control_noise=noise)
        env.reset(seed=seed, options={"position": [4.0, 2.6, 0.0]})
        return _run(env, [0.5, 0.0, 0.0], 25)[0]

    a, b, c, clean = trace(0.2, 1), trace(0.2, 1), trace(0.2, 2), trace(0.0, 1)
    assert np.array_equal(a, b)
    assert not np.allclose(a, c)
    assert not np.allclose(a, clean)
    assert np.abs(a[:, 4]).max() > 0.005  # noise shows up sideways too


# ------------------------------------------------------------------------------------ gait


def test_legs_trot_while_walking_and_are_still_standing():
    import mujoco

    env = QuadrupedEnv("lab")
    env.reset(options={"position": [2.0, 4.2, 0.0]})
    feet = [mujoco.mj_name2id(env.model, mujoco.mjtObj.mjOBJ_GEOM, f"{leg}_foot")
            for leg in ("FL", "FR", "RL", "RR")]
    _run(env, [0.8, 0.0, 0.0], 20)
    q, z = [], []
    for _ in range(60):
        env.step([0.8, 0.0, 0.0])
        mujoco.mj_kinematics(env.model, env.data)
        q.append(env.data.qpos[3:].copy())
        z.append(env.data.geom_xpos[feet, 2].copy())
    q = np.array(q)  # (T, 12): FL, FR, RL, RR x (hip, thigh, calf)
    z = np.array(z) - FOOT_RADIUS  # foot clearance above the floor
    thigh = q[:, [1, 4, 7, 10]]
    calf = q[:, [2, 5, 8, 11]]
    assert thigh.std(axis=0).min() > 0.1 and calf.std(axis=0).min() > 0.05
    # Periodic: the front-left thigh crosses its mean several times in 3 s.
    x = thigh[:, 0] - thigh[:, 0].mean()
    assert np.sum(np.sign(x[1:]) != np.sign(x[:-1])) >= 8
    # Diagonal pairs in phase, neighbours in anti-phase.
    for j in (thigh, calf):
        assert np.corrcoef(j[:, 0], j[:, 3])[0, 1] > 0.95  # FL ~ RR
        assert np.corrcoef(j[:, 1], j[:, 2])[0, 1] > 0.95  # FR ~ RL
    assert np.corrcoef(thigh[:, 0], thigh[:, 1])[0, 1] < -0.5  # FL vs FR
    # Feet: stance feet stand on the floor, swing feet lift, diagonal pairs lift together and
    # the two front feet never leave the floor at once.
    assert np.abs(z.min(axis=0)).max() < 2e-3
    lifted = z > 0.01
    assert z.max() > 0.05 and 0.3 < lifted.mean() < 0.7
    assert np.array_equal(lifted[:, 0], lifted[:, 3]) and np.array_equal(lifted[:, 1],
                                                                          lifted[:, 2])
    assert not np.any(lifted[:, 0] & lifted[:, 1])
    # Stop: after the velocity loop settles the legs are still, in the neutral stance.
    _run(env, [0.0, 0.0, 0.0], 40)
    q0 = env.data.qpos[3:].copy()
    _run(env, [0.0, 0.0, 0.0], 10)
    assert np.array_equal(env.data.qpos[3:], q0)
    np.testing.assert_allclose(q0, NEUTRAL_ANGLES, atol=1e-6)
    # Turning in place steps too.
    q = []
    for _ in range(30):
        env.step([0.0, 0.0, 1.2])
        q.append(env.data.qpos[3:].copy())
    assert np.array(q)[10:, 1].std() > 0.02


# ---------------------------------------------------------------------- layouts and labels


@pytest.mark.parametrize("room", ROOMS)
def test_labeler_marks_exactly_the_circles(room):
    env = QuadrupedEnv(room)
    assert env.region_spec.propositions == PROPS[room]
    rng = np.random.default_rng(0)
    pts = rng.uniform((0, 0), (8, 6), size=(4000, 2))
    # Half the samples near the region boundaries, where an off-by-radius would show.
    centers = np.array([r.center for r in env.region_spec.regions])
    near = centers[rng.integers(0, 4, 2000)] + rng.normal(0, 0.4, (2000, 2))
    pts = np.concatenate([pts, near])
    obs = np.concatenate([pts, rng.normal(size=(len(pts), 4))], axis=1)
    labels = env.label(obs)
    assert labels.dtype == np.uint8 and labels.shape == (len(pts), 4)
    for j, r in enumerate(env.region_spec.regions):
        assert r.kind == "circle" and 0.4 <= r.radius <= 0.6
        inside = (pts[:, 0] - r.center[0]) ** 2 + (pts[:, 1] - r.center[1]) ** 2 <= r.radius**2
        assert np.array_equal(labels[:, j].astype(bool), inside)
        assert inside.sum() > 100
    assert labels.sum(axis=1).max() <= 1  # disjoint


@pytest.mark.parametrize("room", ROOMS)
def test_regions_are_free_next_to_their_furniture_and_mutually_reachable(room):
    env = QuadrupedEnv(room)
    grid = room_grid(room)
    regs = env.region_spec.regions
    boxes = env.room.obstacle_boxes()
    for r in regs:
        c = np.array(r.center)
        d = min(math.hypot(max(abs(c[0] - bx) - hx, 0), max(abs(c[1] - by) - hy, 0))
                for bx, by, hx, hy in boxes)
        assert d >= math.hypot(*FOOTPRINT_HALF) + 0.03, r.name  # the robot fits there
        assert d <= 0.8, r.name  # and it is next to something (its furniture / door)
        assert grid.free[grid.cell(c)]
    for a in regs:
        for b in regs:
            if a is not b:
                assert grid.path(a.center, b.center) is not None, (a.name, b.name)


@pytest.mark.parametrize("room", ROOMS)
def test_paper_task_is_satisfiable_and_violable(room):
    """Each leg 'reach T without passing A' has an avoiding path; the task's own second leg's
    shortest path passes A (so a careless plan fails)."""
    env = QuadrupedEnv(room)
    grid = room_grid(room)
    regs = {r.name: r for r in env.region_spec.regions}
    (t1, a1), (t2, a2) = TASK_LEGS[room]
    for start in [r.center for r in env.region_spec.regions if r.name not in (t1, a1)]:
        assert grid.path(start, regs[t1].center, avoid=[(regs[a1].center, 0.52)]) is not None
    avoiding = grid.path(regs[t1].center, regs[t2].center, avoid=[(regs[a2].center, 0.52)])
    assert avoiding is not None
    shortest = grid.path(regs[t1].center, regs[t2].center)
    c = np.array(regs[a2].center)
    assert np.min(np.hypot(*(shortest - c).T)) <= regs[a2].radius


def test_free_space_sampling_and_teleport(env):
    rng = np.random.default_rng(5)
    pts = np.array([env.sample_free_position(rng) for _ in range(200)])
    again = np.array([env.sample_free_position(np.random.default_rng(5)) for _ in range(1)])
    np.testing.assert_array_equal(pts[0], again[0])
    boxes = env.room.obstacle_boxes()
    for p in pts:
        # The footprint at any yaw stays clear of every box.
        for yaw in np.linspace(0, np.pi, 7):
            assert _penetration(_footprint_points(np.array([p[0], p[1], yaw])), boxes) == 0.0
    assert pts[:, 0].min() < 2 and pts[:, 0].max() > 6  # spread over the room
    env.reset(seed=0)
    env.step([0.5, 0, 0.5])
    yaw = env._obs()[2]
    obs = env.teleport(pts[0])
    assert obs[:2] == pytest.approx(pts[0]) and obs[2] == pytest.approx(yaw)
    assert np.all(obs[3:] == 0) and np.all(env.cmd == 0)
    obs = env.teleport([pts[1][0], pts[1][1], 1.0])
    assert obs[2] == pytest.approx(1.0)


@pytest.mark.parametrize(("center", "yaw", "expected"), [
    ((0.0, 0.0), 0.0, True),             # on the box
    ((1.5, 0.0), 0.0, False),            # 1.0 + 0.32 < 1.5: clear along x
    ((1.25, 0.0), 0.0, True),            # 1.0 + 0.32 > 1.25
    ((1.25, 0.0), math.pi / 2, False),   # turned: only 0.17 reaches back
    ((1.2, 1.2), math.pi / 4, True),     # the long axis points into the box's corner
    ((1.2, 1.2), -math.pi / 4, False),   # across the corner: the short side faces it
])
def test_rectangle_overlap_matches_a_dense_sample_of_the_rectangle(center, yaw, expected):
    box = [(0.0, 0.0, 1.0, 1.0)]
    hx, hy = FOOTPRINT_HALF
    a, b = np.meshgrid(np.linspace(-hx, hx, 65), np.linspace(-hy, hy, 35))
    c, s = math.cos(yaw), math.sin(yaw)
    x, y = center[0] + a * c - b * s, center[1] + a * s + b * c
    sampled = bool(np.any((np.abs(x) < 1.0) & (np.abs(y) < 1.0)))
    assert sampled is expected
    assert rectangle_overlaps(center, FOOTPRINT_HALF, yaw, box) is expected


@pytest.mark.parametrize("where", [
    "past the north wall", "in the wall", "on a piece of furniture", "against a wall",
])
def test_teleport_refuses_a_pose_the_robot_cannot_stand_on(env, where):
    x0, x1, y0, y1 = env.room.bounds
    item = env.room.items[0]
    xy = {"past the north wall": (0.5 * (x0 + x1), y1 + 0.6),
          "in the wall": (0.5 * (x0 + x1), y1 + 0.05),
          "on a piece of furniture": item.center,
          "against a wall": (x0 + 0.1, 0.5 * (y0 + y1))}[where]
    env.reset(seed=0)
    before = env.get_sim_state()
    with pytest.raises(ValueError, match="not free"):
        env.teleport(np.array(xy))
    np.testing.assert_array_equal(env.get_sim_state(), before)


# ------------------------------------------------------------------------------ tracking


def test_track_follows_a_planned_trajectory():
    env = QuadrupedEnv("lab")
    obs, _ = env.reset(options={"position": [1.3, 3.9, 0.0]})
    # A reference ramping up to 0.7 m/s along +x, then bending 45 degrees to the left (what a
    # planner's states look like), laid through free space.
    ref = [np.array([1.3, 3.9, 0.0, 0.0, 0.0, 0.0])]
    for t in range(1, 90):
        x, y, yaw = ref[-1][:3]
        w = 0.6 if 40 <= t < 40 + int((np.pi / 4) / 0.6 / DT) else 0.0
        v = min(0.7, 0.05 * t)
        yaw2 = yaw + w * DT
        ref.append(np.array([x + v * math.cos(yaw2) * DT, y + v * math.sin(yaw2) * DT, yaw2,
                             v * math.cos(yaw2), v * math.sin(yaw2), w]))
    assert env.is_free(np.array(ref)[:, :2]).all()
    err = []
    for t in range(1, len(ref)):
        a = env.track(obs, ref[t])
        assert np.all(a <= env.action_high) and np.all(a >= env.action_low)
        obs, *_ = env.step(a)
        err.append(np.hypot(*(obs[:2] - ref[t][:2])))
    assert max(err) < 0.12 and np.mean(err[-20:]) < 0.05
    # Position-only targets: step toward them, facing the motion.
    a = env.track(np.array([0, 0, 0, 0, 0, 0.0]), np.array([0.0, 1.0]))
    assert a[2] > 0 and a[1] > 0


# --------------------------------------------------------------------------------- state


def test_sim_state_round_trip_and_replay(env):
    env.reset(seed=1)
    rng = np.random.default_rng(2)
    acts = rng.uniform(env.action_low, env.action_high, size=(60, 3))
    for a in acts[:25]:
        env.step(a)
    s = env.get_sim_state()
    assert s.dtype == np.float64 and s.shape == (env.state_dim,)
    o1 = [env.step(a)[0] for a in acts[25:]]
    s_end = env.get_sim_state()
    obs = env.set_sim_state(s)
    np.testing.assert_array_equal(env.get_sim_state(), s)
    o2 = [env.step(a)[0] for a in acts[25:]]
    np.testing.assert_array_equal(np.array(o1), np.array(o2))
    np.testing.assert_array_equal(env.get_sim_state(), s_end)
    # A fresh env restored from the state continues identically.
    other = QuadrupedEnv(env.room_name)
    np.testing.assert_array_equal(other.set_sim_state(s), obs)
    o3 = [other.step(a)[0] for a in acts[25:]]
    np.testing.assert_array_equal(np.array(o1), np.array(o3))
    lay = env.state_layout
    assert lay["gait_phase"][1] == env.state_dim
    with pytest.raises(InputError):
        env.set_sim_state(s[:-1])


def test_reset_options(env):
    o1, _ = env.reset(seed=7)
    o2, _ = env.reset(seed=7)
    np.testing.assert_array_equal(o1, o2)
    o, _ = env.reset(options={"position": [3.0, 4.0, 0.5]})
    assert o[:3] == pytest.approx([3.0, 4.0, 0.5]) and np.all(o[3:] == 0)
    env.step([1, 0, 0])
    s = env.get_sim_state()
    o, _ = env.reset(options={"sim_state": s})
    np.testing.assert_array_equal(env.get_sim_state(), s)


# ------------------------------------------------------------------------------ collector


def _collect(room: str, seed: int, n: int, max_steps: int = 300) -> list[dict[str, np.ndarray]]:
    env = QuadrupedEnv(room)
    col = make_collector(room=room)
    rng = np.random.default_rng(seed)
    return [col.episode(env, rng, max_steps) for _ in range(n)]


@pytest.mark.parametrize("room", ROOMS)
def test_collector_contract_determinism_and_coverage(room):
    eps = _collect(room, 11, 16)
    again = _collect(room, 11, 2)
    for a, b in zip(eps[:2], again, strict=True):
        for k in ("obs", "action", "sim_state"):
            np.testing.assert_array_equal(a[k], b[k])
    env = QuadrupedEnv(room)
    visited = np.zeros(4, dtype=bool)
    for ep in eps:
        o, a, s = ep["obs"], ep["action"], ep["sim_state"]
        assert o.dtype == np.float32 and a.dtype == np.float32 and s.dtype == np.float64
        assert o.shape[1] == 6 and a.shape[1] == 3 and s.shape[1] == env.state_dim
        assert len(o) == len(a) == len(s) > 10
        assert np.all(a <= env.action_high + 1e-6) and np.all(a >= env.action_low - 1e-6)
        visited |= env.label(o).any(axis=0).astype(bool)
    assert visited.all(), visited
    # obs[t] and sim_state[t] are before action[t]: restoring sim_state[t] gives obs[t], and
    # applying action[t] from there gives obs[t + 1].
    ep = eps[0]
    for t in (0, len(ep["obs"]) // 2, len(ep["obs"]) - 2):
        np.testing.assert_array_equal(env.set_sim_state(ep["sim_state"][t]).astype(np.float32),
                                      ep["obs"][t])
        nxt = env.step(ep["action"][t].astype(np.float64))[0]
        np.testing.assert_allclose(nxt, ep["obs"][t + 1], atol=1e-5)


def test_collector_paths_keep_out_of_furniture():
    eps = _collect("office", 4, 6)
    env = QuadrupedEnv("office")
    boxes = env.room.obstacle_boxes()
    for ep in eps:
        for o in ep["obs"][::5]:
            assert _penetration(_footprint_points(o.astype(np.float64)), boxes) <= TOL


def test_collector_settings_and_registry():
    col = registry.make_collector("quadruped-office", noise=0.1, speed_range=[0.5, 0.8])
    assert isinstance(col, QuadrupedWaypointCollector)
    st = col.settings()
    assert st["room"] == "office" and st["noise"] == 0.1 and st["speed_range"] == [0.5, 0.8]
    json.dumps(st)
    with pytest.raises(InputError):
        registry.make_collector("quadruped-lab", bogus=1)
    env = registry.make("quadruped-office", control_noise=0.1)
    assert env.env_id == "quadruped-office" and env.control_noise == 0.1
    with pytest.raises(InputError):
        QuadrupedEnv("kitchen")


# -------------------------------------------------------------------------------- views


def test_spec_and_schematic(env):
    spec = env.spec()
    json.dumps(spec)
    assert spec["env_id"] == env.env_id and spec["regions"]["propositions"] == PROPS[
        env.room_name]
    assert 14.0 <= spec["robot"]["mass"] <= 16.0 and len(spec["robot"]["joints"]) == 12
    sch = env.schematic()
    assert isinstance(sch, Schematic)
    x0, x1, y0, y1 = sch.bounds
    assert x0 <= 0 and x1 >= 8 and y0 <= 0 and y1 >= 6
    # Every furniture footprint is among the drawn boxes.
    for it in env.room.items:
        assert tuple(it.box()) in {tuple(w) for w in sch.walls}


def test_render_frames(env, gl):
    env.reset(seed=0)
    s = env.get_sim_state()
    img = env.render()
    assert img.shape == (480, 640, 3) and img.dtype == np.uint8
    assert img.reshape(-1, 3).std(axis=0).min() > 10  # a scene, not a blank frame
    follow = env.render_follow()
    assert follow.shape == img.shape and not np.array_equal(follow, img)
    # Rendering never changes the simulation.
    np.testing.assert_array_equal(env.get_sim_state(), s)
