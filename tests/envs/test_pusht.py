"""PushT: geometry against independent computations, physics, labeler, state, collector."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from doppler_cli.envs import pusht_geometry as geom
from doppler_cli.envs import registry
from doppler_cli.envs.base import Schematic
from doppler_cli.envs.pusht import PushTEnv, make_collector
from doppler_cli.envs.regions import RegionSpec

GOAL = (256.0, 256.0, math.pi / 4)
# The paper's regions, written out again so the labeler is checked against the brief, not itself.
CENTERS = np.array([(260, 255), (305, 200), (280, 330), (160, 320)], dtype=float)
RADII = np.array([20, 25, 30, 25], dtype=float)


@pytest.fixture
def env() -> PushTEnv:
    return PushTEnv()


def _inside_t(xy: np.ndarray, pose: tuple[float, float, float]) -> np.ndarray:
    """Independent point-in-T: undo the pose, test DP's two local rectangles."""
    d = xy - np.array(pose[:2])
    c, s = math.cos(pose[2]), math.sin(pose[2])
    u = c * d[:, 0] + s * d[:, 1]
    v = -s * d[:, 0] + c * d[:, 1]
    bar = (np.abs(u) <= 60) & (v >= 0) & (v <= 30)
    stem = (np.abs(u) <= 15) & (v >= 30) & (v <= 120)
    return bar | stem


def _raster_coverage(pose: tuple[float, float, float], step: float = 0.5) -> float:
    """Coverage estimated on a grid of cell centres over the goal T's bounding box."""
    g = np.arange(256 - 130, 256 + 130, step) + step / 2
    xx, yy = np.meshgrid(g, g)
    pts = np.stack([xx.ravel(), yy.ravel()], axis=1)
    in_goal = _inside_t(pts, GOAL)
    both = in_goal & _inside_t(pts, pose)
    return float(both.sum() / in_goal.sum())


# ------------------------------------------------------------------------------- geometry
def test_tee_is_dps_add_tee():
    bar, stem = geom.pieces((0.0, 0.0, 0.0))
    assert geom.polygon_area(bar) == pytest.approx(120 * 30)
    assert geom.polygon_area(stem) == pytest.approx(30 * 90)
    assert geom.AREA == pytest.approx(6300)
    # Bar and stem share an edge but no area, so summing piece pairs needs no correction.
    assert geom.polygon_area(geom.clip_convex(bar, stem)) == pytest.approx(0.0, abs=1e-9)
    assert geom.polygon_area([tuple(p) for p in geom.OUTLINE]) == pytest.approx(6300)


def test_coverage_is_one_on_the_goal(env: PushTEnv):
    env.reset(options={"state": [450, 450, *GOAL]})
    assert env.coverage() >= 0.999
    _, reward, terminated, _, info = env.step(np.array([450.0, 450.0]))
    assert info["coverage"] >= 0.999 and reward == 1.0 and terminated


def test_coverage_falls_with_translation_and_rotation():
    for direction in (0.0, 1.0, 2.5, 4.0):
        u = np.array([math.cos(direction), math.sin(direction)])
        covs = [geom.coverage((256 + d * u[0], 256 + d * u[1], GOAL[2]), GOAL)
                for d in (0, 10, 30, 60)]
        assert covs[0] >= 0.999
        assert all(a > b for a, b in zip(covs, covs[1:], strict=False)), covs
        assert geom.coverage((256 + 300 * u[0], 256 + 300 * u[1], GOAL[2]), GOAL) == 0.0
    # Turning about the T's origin (its junction): monotone up to about half a radian; past
    # that the non-convex T starts to overlap itself again (raster-checked below).
    for sign in (1, -1):
        covs = [geom.coverage((256, 256, GOAL[2] + sign * a), GOAL)
                for a in (0, 0.05, 0.1, 0.2, 0.35, 0.5)]
        assert all(a > b for a, b in zip(covs, covs[1:], strict=False)), covs
        assert geom.coverage((256, 256, GOAL[2] + sign * math.pi), GOAL) < covs[-1]


def test_coverage_of_a_shift_along_the_bar_is_exact():
    # Shifted by d < 30 along the bar: overlap = (120 - d) * 30 + (30 - d) * 90.
    ux, uy = math.cos(GOAL[2]), math.sin(GOAL[2])
    for d in (0.0, 5.0, 17.5, 29.0):
        cov = geom.coverage((256 + d * ux, 256 + d * uy, GOAL[2]), GOAL)
        assert cov == pytest.approx(((120 - d) * 30 + (30 - d) * 90) / 6300, abs=1e-9)


def test_coverage_matches_a_raster_estimate():
    rng = np.random.default_rng(0)
    poses = [(256.0, 256.0, GOAL[2] + 1.0), (256.0, 256.0, GOAL[2] + 0.5)]
    poses += [(256 + rng.uniform(-50, 50), 256 + rng.uniform(-50, 50), rng.uniform(-np.pi, np.pi))
              for _ in range(12)]
    covs = []
    for pose in poses:
        covs.append(geom.coverage(pose, GOAL))
        assert covs[-1] == pytest.approx(_raster_coverage(pose), abs=0.01)
    assert max(covs[2:]) > 0.3  # the random poses include substantial overlaps


def test_distance_to_t_agrees_with_point_in_t():
    rng = np.random.default_rng(1)
    pose = (200.0, 300.0, 1.1)
    pts = rng.uniform(100, 400, size=(4000, 2))
    assert np.array_equal(geom.inside_t(pts, pose), _inside_t(pts, pose))


# -------------------------------------------------------------------------------- physics
def test_agent_pushes_the_block(env: PushTEnv):
    # Block upright (angle 0: bar at y 250..280, stem below it), agent above, driven down.
    env.reset(options={"state": [256, 150, 256, 250, 0.0]})
    contacts = 0
    for _ in range(25):
        obs, _, _, _, info = env.step(np.array([256.0, 330.0]))
        contacts += info["n_contacts"]
    assert contacts > 0
    assert obs[3] > 250 + 40  # pushed along +y
    assert abs(obs[2] - 256) < 1.0  # a centred push does not slide it sideways
    assert min(obs[4], 2 * math.pi - obs[4]) < 0.05  # nor turn it


def test_block_rests_without_contact(env: PushTEnv):
    env.reset(options={"state": [60, 60, 300, 300, 0.3]})
    before = env.get_sim_state()
    for _ in range(10):
        env.step(np.array([60.0, 80.0]))
    after = env.get_sim_state()
    assert np.array_equal(before[4:], after[4:])


def test_agent_cannot_leave_the_workspace(env: PushTEnv):
    env.reset(options={"state": [256, 256, 450, 100, 0.0]})
    for target in ([-500.0, 256.0], [256.0, 900.0], [2000.0, -2000.0], [600.0, 600.0]):
        for _ in range(15):
            obs, *_ = env.step(np.array(target))
            assert 0.0 <= obs[0] <= 512.0 and 0.0 <= obs[1] <= 512.0


def test_pd_reaches_the_target(env: PushTEnv):
    env.reset(options={"state": [100, 100, 400, 400, 0.0]})
    for _ in range(15):
        obs, *_ = env.step(np.array([200.0, 150.0]))
    assert np.allclose(obs[:2], [200.0, 150.0], atol=0.5)


# -------------------------------------------------------------------------------- labeler
def test_regions_are_the_papers_and_disjoint(env: PushTEnv):
    spec = env.region_spec
    assert spec.propositions == ["p0", "p1", "p2", "p3"] and spec.position_dims == (0, 1)
    for r, c, rad in zip(spec.regions, CENTERS, RADII, strict=True):
        assert r.kind == "circle" and r.center == tuple(c) and r.radius == rad
    for i in range(4):
        for j in range(i + 1, 4):
            assert np.linalg.norm(CENTERS[i] - CENTERS[j]) > RADII[i] + RADII[j]
    RegionSpec.from_dict(spec.to_dict())  # the validator's own overlap check agrees


def test_labeler_marks_exactly_the_agent_in_circles(env: PushTEnv):
    rng = np.random.default_rng(2)
    # Points near each circle (many straddle the boundary) plus uniform ones.
    near = CENTERS[rng.integers(0, 4, 3000)] + rng.normal(0, 25, (3000, 2))
    xy = np.concatenate([near, rng.uniform(0, 512, (1000, 2))])
    obs = np.concatenate([xy, rng.uniform(0, 512, (len(xy), 2)), rng.uniform(0, 6, (len(xy), 1))],
                         axis=1)
    want = (np.linalg.norm(xy[:, None, :] - CENTERS[None], axis=2) <= RADII[None]).astype(np.uint8)
    got = env.label(obs)
    assert got.dtype == np.uint8 and got.shape == (len(xy), 4)
    assert np.array_equal(got, want)
    assert want.sum() > 500 and want.sum(1).max() == 1
    # The block's position (obs dims 2, 3) does not count.
    assert env.label(np.array([[10.0, 10.0, 260.0, 255.0, 0.0]])).sum() == 0


# ---------------------------------------------------------------------------------- state
def _drive(env: PushTEnv, n: int, seed: int) -> list[np.ndarray]:
    """Actions that keep hitting the block (toward it, with noise)."""
    rng = np.random.default_rng(seed)
    acts = []
    for _ in range(n):
        obs = env._obs()
        a = obs[2:4] + rng.normal(0, 20, 2)
        acts.append(a)
        env.step(a)
    return acts


def test_sim_state_round_trip_and_replay(env: PushTEnv):
    env.reset(seed=4)
    _drive(env, 10, seed=0)
    saved = env.get_sim_state()
    assert saved.dtype == np.float64 and saved.shape == (10,)
    acts = _drive(env, 40, seed=1)
    traj_a = [env.get_sim_state()]
    obs_after = env._obs()
    env.set_sim_state(saved)
    assert np.array_equal(env.get_sim_state(), saved)
    contacts = 0
    for a in acts:
        _, _, _, _, info = env.step(a)
        contacts += info["n_contacts"]
    traj_b = [env.get_sim_state()]
    assert contacts > 0  # the replay exercised contacts
    assert np.array_equal(traj_a[0], traj_b[0])
    assert np.array_equal(obs_after, env._obs())
    # A fresh env restored from the same state replays identically too.
    other = PushTEnv()
    other.reset(options={"sim_state": saved})
    for a in acts:
        other.step(a)
    assert np.array_equal(other.get_sim_state(), traj_a[0])


def test_reset_seeds_are_deterministic(env: PushTEnv):
    a, _ = env.reset(seed=11)
    b, _ = env.reset(seed=11)
    c, _ = env.reset(seed=12)
    assert np.array_equal(a, b) and not np.array_equal(a, c)
    other = PushTEnv()
    assert np.array_equal(other.reset(seed=11)[0], a)


def test_random_resets_are_valid(env: PushTEnv):
    for seed in range(40):
        obs, info = env.reset(seed=seed)
        assert obs.shape == (5,) and 0 <= obs[4] < 2 * math.pi
        assert 50 <= obs[0] <= 450 and 50 <= obs[1] <= 450
        assert 100 <= obs[2] <= 400 and 100 <= obs[3] <= 400
        pose = tuple(env.block_pose())
        assert geom.distance_to_t(obs[None, :2], pose)[0] > 15  # agent clear of the block
        pts = geom.outline(pose)
        assert pts.min() > 7 and pts.max() < 504  # block inside the walls
        assert 0.0 <= info["coverage"] <= 1.0


def test_reset_options(env: PushTEnv):
    obs, _ = env.reset(seed=0, options={"position": [100.0, 400.0]})
    assert np.array_equal(obs[:2], [100.0, 400.0])
    obs, _ = env.reset(options={"state": [10, 20, 300, 310, 0.5]})
    assert np.allclose(obs, [10, 20, 300, 310, 0.5])
    s = env.get_sim_state()
    s[2:4] = [5.0, -3.0]
    env.reset(options={"sim_state": s})
    assert np.array_equal(env.get_sim_state(), s)


def test_teleport_moves_the_block(env: PushTEnv):
    env.reset(options={"state": [100, 100, 300, 300, 0.7]})
    env.step(np.array([120.0, 100.0]))
    agent = env.get_sim_state()[:4]
    obs = env.teleport(np.array([250.0, 350.0]))
    s = env.get_sim_state()
    assert np.array_equal(s[4:6], [250.0, 350.0]) and s[6] == pytest.approx(0.7)
    assert np.array_equal(s[7:], [0, 0, 0]) and np.array_equal(s[:4], agent)
    assert np.array_equal(obs[2:4], [250.0, 350.0])
    # Onto the agent: the block lands at the nearest spot clear of it.
    obs = env.teleport(obs[:2])
    assert geom.distance_to_t(obs[None, :2], tuple(env.block_pose()))[0] > 15
    rng = np.random.default_rng(0)
    for _ in range(20):
        p = env.sample_free_position(rng)
        assert np.array_equal(env.teleport(p)[2:4], p)  # free positions need no adjustment
    # The agent can be carried too, and never into the block.
    obs = env.teleport_agent(obs[2:4])
    assert geom.distance_to_t(obs[None, :2], tuple(env.block_pose()))[0] > 15
    assert np.array_equal(env.get_sim_state()[2:4], [0, 0])


def test_track_lands_the_agent_on_the_planned_position(env: PushTEnv):
    # The PD loop of DP's PushT moves the agent part of the way to its target; track must ask
    # for the target that ends the step exactly on the planned row, whatever the agent's speed.
    env.reset(options={"sim_state": np.array([200.0, 100.0, 40.0, -25.0, 300, 300, 0, 0, 0, 0])})
    obs = env.step(np.array([210.0, 95.0]))[0]  # moving now, away from the block
    assert np.linalg.norm(env.get_sim_state()[2:4]) > 1.0
    for goal in ([214.0, 97.0], [209.0, 104.0], [209.0, 104.0]):
        a = env.track(obs, np.array([*goal, 1, 2, 3]))
        obs = env.step(a)[0]
        np.testing.assert_allclose(obs[:2], goal, atol=1e-6)
    # Asking for the planned position itself would fall short of it from rest.
    env.reset(options={"state": np.array([200.0, 100.0, 300, 300, 0])})
    short = env.step(np.array([210.0, 100.0]))[0][0]
    assert 202.0 < short < 204.0  # 30 % of the way (PD_STEP)
    # Targets beyond the workspace are clipped to it.
    assert np.array_equal(env.track(obs, np.array([-50.0, 900.0])), [0.0, 512.0])


# ------------------------------------------------------------------------------ collector
def test_collector_contract_and_determinism(env: PushTEnv):
    col = make_collector(max_steps=120)
    a = col.episode(env, np.random.default_rng(3), 120)
    b = col.episode(env, np.random.default_rng(3), 120)
    c = col.episode(env, np.random.default_rng(4), 120)
    for k in ("obs", "action", "sim_state"):
        assert np.array_equal(a[k], b[k])
    assert not np.array_equal(a["obs"], c["obs"])
    t = len(a["obs"])
    assert a["obs"].shape == (t, 5) and a["obs"].dtype == np.float32
    assert a["action"].shape == (t, 2) and a["action"].dtype == np.float32
    assert a["sim_state"].shape == (t, 10) and a["sim_state"].dtype == np.float64
    assert a["action"].min() >= 0 and a["action"].max() <= 512
    # obs[t] and sim_state[t] are before action[t]: replaying the actions from sim_state[0]
    # reproduces every later state exactly.
    env.set_sim_state(a["sim_state"][0])
    for i in range(t):
        assert np.array_equal(env._obs().astype(np.float32), a["obs"][i])
        assert np.array_equal(env.get_sim_state(), a["sim_state"][i])
        env.step(a["action"][i])
    assert json.dumps(col.settings())


def test_wandering_visits_every_region(env: PushTEnv):
    col = make_collector(mix=0.0)
    rng = np.random.default_rng(0)
    seen = np.zeros(4, dtype=bool)
    for _ in range(4):
        seen |= env.label(col.episode(env, rng, 300)["obs"]).any(axis=0).astype(bool)
    assert seen.all()


def test_pushing_beats_a_random_policy(env: PushTEnv):
    col = make_collector(mix=1.0)
    rng = np.random.default_rng(5)
    pushed, random_ = [], []
    for _ in range(6):
        ep = col.episode(env, rng, 200)
        covs = [geom.coverage(s[[4, 5, 6]], GOAL) for s in ep["sim_state"]]
        pushed.append(max(covs))
        env.reset(options={"sim_state": ep["sim_state"][0]})
        best = env.coverage()
        for _ in range(200):
            best = max(best, env.step(rng.uniform(0, 512, 2))[4]["coverage"])
        random_.append(best)
    assert np.mean(pushed) > np.mean(random_) + 0.2, (pushed, random_)


def test_collector_settings_are_validated():
    with pytest.raises(ValueError):
        make_collector(mix=1.5)
    assert make_collector(mix=0.25).settings()["mix"] == 0.25


# -------------------------------------------------------------------------- views, spec
def test_render_is_dps_y_down_view(env: PushTEnv):
    env.reset(options={"state": [100, 450, 380, 120, 0.0]})
    img = env.render()
    assert img.shape == (512, 512, 3) and img.dtype == np.uint8
    # Pixel (col, row) = world (x, y): the agent, the block's stem and the goal where expected.
    assert tuple(img[450, 100]) == (65, 105, 225)
    assert tuple(img[120 + 80, 380]) == (119, 136, 153)  # stem centre, below the bar on screen
    gx, gy = geom.transform(np.array([[0.0, 60.0]]), GOAL)[0]  # a point of the goal's stem
    assert tuple(img[round(gy), round(gx)]) == (144, 238, 144)
    # Regions are tinted circles: p3's centre is neither white nor a solid colour.
    px = img[320, 160].astype(int)
    assert px.min() < 250 and px.max() > 150
    small = PushTEnv(render_size=96)
    small.reset(seed=0)
    assert small.render().shape == (96, 96, 3)


def test_schematic_and_spec(env: PushTEnv):
    env.reset(seed=1)
    sch = env.schematic()
    assert isinstance(sch, Schematic)
    assert sch.bounds == (0.0, 512.0, 0.0, 512.0) and sch.walls == []
    assert sch.regions == env.region_spec
    names = [p[0] for p in sch.polygons]
    assert names == ["goal", "block"]
    assert np.allclose(sch.polygons[0][1], geom.outline(GOAL))
    assert np.allclose(sch.polygons[1][1], geom.outline(tuple(env.block_pose())))
    spec = env.spec()
    json.dumps(spec)
    assert spec["env_id"] == "pusht" and spec["goal_pose"] == list(GOAL)
    assert spec["sim_hz"] == 100 and spec["control_hz"] == 10


def test_registry_builds_pusht():
    env = registry.make("pusht")
    assert isinstance(env, PushTEnv) and env.obs_dim == 5 and env.act_dim == 2
    assert env.max_episode_steps == 300
    assert registry.make_collector("pusht", mix=0.5).settings()["mix"] == 0.5


def test_perturbation_carries_the_block_even_with_the_agent_in_a_region():
    """``rollout --perturb`` on PushT moves the block (``teleport_dims``) to a free pose and
    records the block's positions; the agent, here inside p0, stays where it is."""
    from doppler_cli.envs.pusht import PushTEnv
    from doppler_cli.ltl import parse
    from doppler_cli.planning.perturb import PerturbConfig, moved_dims, perturb

    env = PushTEnv()
    env.reset(options={"state": [260.0, 255.0, 150.0, 120.0, 1.0]})  # agent inside p0
    obs = env._obs()
    assert env.label(obs[None])[0, 0] == 1 and moved_dims(env) == (2, 3)
    runs = []
    for _ in range(2):
        env.reset(options={"state": [260.0, 255.0, 150.0, 120.0, 1.0]})
        new, event = perturb(env, obs, parse("~p1 U p2", ["p0", "p1", "p2", "p3"]),
                             PerturbConfig(near=1.0), np.random.default_rng(7), 5)
        runs.append((new, event))
    new, event = runs[0]
    np.testing.assert_array_equal(new[:2], obs[:2])  # the agent did not move
    assert not np.allclose(new[2:4], obs[2:4])  # the block did
    assert new[4] == pytest.approx(obs[4])  # at its angle
    assert event.source == (150.0, 120.0) and event.target == tuple(new[2:4])
    assert event.near is None  # the regions are the agent's: no "near" for the block
    np.testing.assert_array_equal(runs[1][0], new)  # seeded


# ------------------------------------------------------------- views agree with the state
# The T's area centroid in the block frame, from DP's two rectangles (bar 120 x 30 at y 0..30,
# stem 30 x 90 at y 30..120); not geom.COG, which is DP's mean of the two pieces' centroids.
_AREA_CENTROID = (0.0, (3600.0 * 15.0 + 2700.0 * 75.0) / 6300.0)
_BLOCK_RGB = (119, 136, 153)


def _colour_centroid(img: np.ndarray, rgb, tol: int = 6) -> tuple[np.ndarray, int]:
    """Mean (col, row) of the pixels within ``tol`` of ``rgb``, and their count."""
    mask = np.abs(img.astype(np.int16) - np.asarray(rgb, np.int16)).max(axis=2) <= tol
    rows, cols = np.nonzero(mask)
    return np.array([cols.mean(), rows.mean()]) if len(rows) else np.full(2, np.nan), len(rows)


def _block_centroid_world(obs: np.ndarray) -> np.ndarray:
    return geom.transform(np.array([_AREA_CENTROID]), (obs[2], obs[3], obs[4]))[0]


def _schematic_block_rgb() -> np.ndarray:
    from doppler_cli.envs.schematic import BACKGROUND, REGION_ALPHA

    # A filled schematic polygon is the colour blended into the background (see _blend).
    return (REGION_ALPHA * np.asarray(_BLOCK_RGB, float)
            + (1 - REGION_ALPHA) * np.asarray(BACKGROUND, float)).astype(np.uint8)


# Starts (agent xy, block xy, angle) and a push direction: the block stays clear of the goal T,
# the regions and their labels (the schematic blends them, the camera draws labels on top).
_PUSHES = [
    ((100.0, 60.0, 100.0, 90.0, 0.3), (0.0, 1.0)),  # agent above the bar, pushing down
    ((420.0, 468.0, 420.0, 430.0, 2.8), (0.0, -1.0)),  # T upside down, pushed up
]


def _push(start, direction, n: int) -> tuple[np.ndarray, np.ndarray]:
    """obs (n + 1, 5) and sim states (n + 1, 10) of ``n`` steps pushing along ``direction``."""
    env = PushTEnv()
    obs = [env.reset(options={"state": list(start)})[0]]
    states = [env.get_sim_state()]
    for _ in range(n):
        obs.append(env.step(obs[-1][:2] + 40.0 * np.asarray(direction))[0])
        states.append(env.get_sim_state())
    return np.array(obs), np.array(states)


@pytest.mark.parametrize("start, direction", _PUSHES)
@pytest.mark.parametrize("size", [512, 200])
def test_render_and_schematic_draw_the_block_at_its_state(start, direction, size):
    """After set_sim_state (into a fresh env, whose own state is elsewhere) and after pushes,
    the camera image's and the schematic's block sit at the obs pose, which is pymunk's."""
    from doppler_cli.envs.schematic import draw_schematic, world_to_pixel

    _, states = _push(start, direction, 5)
    assert np.abs(states[-1][4:6] - states[0][4:6]).max() > 30.0  # the block moved

    env = PushTEnv(render_size=size)  # its state is the default one, not the episode's
    scale = size / 512.0
    for state in states[[0, 2, 5]]:
        obs = env.set_sim_state(state)
        body = env._block
        assert (body.position.x, body.position.y) == pytest.approx((obs[2], obs[3]), abs=1e-9)
        assert body.angle % (2 * math.pi) == pytest.approx(obs[4], abs=1e-9)
        want = _block_centroid_world(obs)

        got, n = _colour_centroid(env.render(), _BLOCK_RGB)
        assert n > 0.75 * geom.AREA * scale**2  # the whole T, not a sliver
        np.testing.assert_allclose(got, env.world_to_pixel(want)[0], atol=1.5)

        sch = env.schematic()
        block = dict((p[0], p[1]) for p in sch.polygons)["block"]
        np.testing.assert_allclose(block, geom.outline((obs[2], obs[3], obs[4])), atol=1e-9)
        got, n = _colour_centroid(draw_schematic(sch, size=size), _schematic_block_rgb(), 3)
        assert n > 0.5 * geom.AREA * scale**2  # less its 2 px outline
        np.testing.assert_allclose(got, world_to_pixel(sch, want, size)[0], atol=1.5)


def test_episode_video_panels_show_the_block_of_each_row():
    """The rollout video (evaluation.videos): in every frame the schematic (left) and the camera
    (right) both draw the block where that row's obs has it, though the env starts elsewhere
    (so the schematic must be taken per row, after that row's state is restored)."""
    from doppler_cli.envs.schematic import world_to_pixel
    from doppler_cli.evaluation.videos import episode_frames, header

    obs, sim = _push(*_PUSHES[1], 4)
    env = PushTEnv()
    size = 240
    frames = list(episode_frames(env, obs, sim, env.label(obs), np.zeros(len(obs), np.uint8),
                                 "F p0", size=size))
    assert len(frames) == len(obs)
    top = header(["x"], size).shape[0]  # always 4 lines high
    sch = env.schematic()
    for frame, o in zip(frames, obs, strict=True):
        want = _block_centroid_world(o)
        got, n = _colour_centroid(frame[top:top + size, :size], _schematic_block_rgb(), 3)
        assert n > 0.5 * geom.AREA * (size / 512.0) ** 2
        np.testing.assert_allclose(got, world_to_pixel(sch, want, size)[0], atol=2.0)
        # The camera, right of compose's 4 px gap, scaled to the frame's height.
        k = frame.shape[0] / env.render_size
        got, n = _colour_centroid(frame[:, size + 4:], _BLOCK_RGB)
        assert n > 0.75 * geom.AREA * k**2
        np.testing.assert_allclose(got, env.world_to_pixel(want)[0] * k, atol=2.0)
