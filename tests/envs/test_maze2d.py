"""Maze2d against D4RL's geometry: layouts, walls, resets, state, labels, collector, render.

Expected values are computed here from the D4RL layout strings and DESIGN §5.3's region list,
independently of the module's own geometry helpers.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from doppler_cli.envs.maze2d import Maze2dEnv, make_collector
from doppler_cli.envs.regions import RegionSpec

# D4RL maze_model.py, row by row.
D4RL_ROWS = {
    "medium": ["########", "#OO##OO#", "#OO#OOO#", "##OOO###", "#OO#OOO#", "#O#OO#O#",
               "#OOO#OG#", "########"],
    "large": ["############", "#OOOO#OOOOO#", "#O##O#O#O#O#", "#OOOOOO#OOO#", "#O####O###O#",
              "#OO#O#OOOOO#", "##O#O#O#O###", "#OO#OOO#OGO#", "############"],
}
REGIONS = {
    "medium": ([(1.95, 1.15), (2.65, 3.15), (1.95, 4.45), (3.45, 1.95), (4.15, 3.65),
                (3.65, 4.45)], 0.25),
    "large": ([(3, 2), (2, 4), (2, 6), (6, 6), (5, 7), (5, 9)], 0.5),
}
LAYOUTS = ["medium", "large"]


def walls_of(layout: str) -> list[tuple[int, int]]:
    return [(i, j) for i, row in enumerate(D4RL_ROWS[layout]) for j, c in enumerate(row)
            if c == "#"]


def free_of(layout: str) -> list[tuple[int, int]]:
    return [(i, j) for i, row in enumerate(D4RL_ROWS[layout]) for j, c in enumerate(row)
            if c != "#"]


def dist_to_walls(xy: np.ndarray, layout: str) -> np.ndarray:
    """Distance from obs positions to the nearest wall square [i-0.7, i+0.3] x [j-0.7, j+0.3]."""
    xy = np.atleast_2d(xy)
    lo = np.array(walls_of(layout), float) - 0.7
    hi = lo + 1.0
    d = np.maximum(np.maximum(lo[None] - xy[:, None], xy[:, None] - hi[None]), 0.0)
    return np.sqrt((d**2).sum(-1)).min(1)


@pytest.fixture(scope="module", params=LAYOUTS)
def env(request):
    e = Maze2dEnv(request.param)
    yield e
    e.close()


def test_layout_strings_are_d4rl(env):
    assert env.layout_str.split("\\") == D4RL_ROWS[env.layout]
    assert env.max_episode_steps == {"medium": 600, "large": 800}[env.layout]


def test_model_walls_match_layout(env):
    import mujoco

    m = env.model
    boxes = [g for g in range(m.ngeom) if m.geom_type[g] == mujoco.mjtGeom.mjGEOM_BOX]
    got = sorted((round(float(m.geom_pos[g][0]), 9), round(float(m.geom_pos[g][1]), 9))
                 for g in boxes)
    want = sorted((float(i + 1), float(j + 1)) for i, j in walls_of(env.layout))
    assert got == want
    for g in boxes:
        np.testing.assert_allclose(m.geom_size[g][:2], [0.5, 0.5])
        assert m.geom_bodyid[g] == 0  # static


def test_physics_constants(env):
    import mujoco

    m = env.model
    assert m.opt.timestep == 0.01
    np.testing.assert_allclose(m.dof_damping, [1.0, 1.0])
    np.testing.assert_allclose(m.actuator_gear[:, 0], [100.0, 100.0])
    np.testing.assert_allclose(m.actuator_ctrlrange, [[-1, 1], [-1, 1]])
    body = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "particle")
    np.testing.assert_allclose(m.body_pos[body], [1.2, 1.2, 0.0])
    sphere = [g for g in range(m.ngeom) if m.geom_type[g] == mujoco.mjtGeom.mjGEOM_SPHERE]
    assert len(sphere) == 1 and m.geom_size[sphere[0]][0] == pytest.approx(0.1)
    assert list(m.jnt_type) == [mujoco.mjtJoint.mjJNT_SLIDE] * 2
    np.testing.assert_allclose(m.jnt_axis, [[1, 0, 0], [0, 1, 0]])


def test_point_never_enters_walls(env):
    rng = np.random.default_rng(0)
    obs, _ = env.reset(seed=1)
    xs = []
    a = np.zeros(2)
    for t in range(20_000):
        if t % 25 == 0:  # hold bang-bang actions long enough to reach high speed
            a = rng.choice([-1.0, 1.0], size=2)
        obs, *_ = env.step(a)
        xs.append(obs.copy())
    xs = np.array(xs)
    d = dist_to_walls(xs[:, :2], env.layout)
    # A step at the top speed (5) moves 0.05 and the contact only acts once the sphere touches
    # (margin 0.002), so, as in D4RL, the sphere can dent a wall by up to about one step's travel
    # before the soft constraint pushes it back; its centre stays well outside every wall.
    assert d.min() >= 0.1 - 0.06, d.min()
    assert d.min() < 0.11  # the run really pushed into walls
    assert np.abs(xs[:, 2:]).max() <= 5.0  # velocity clip
    assert np.abs(xs[:, 2:]).max() > 2.0


def test_reset_at_free_cells(env):
    cells = np.array(free_of(env.layout), float)
    for seed in range(50):
        obs, _ = env.reset(seed=seed)
        err = np.abs(cells - obs[:2]).max(1)
        assert err.min() <= 0.1 + 1e-12
        assert np.abs(obs[2:]).max() < 0.6  # N(0, 0.1)
    for i, j in free_of(env.layout)[:5]:
        obs, _ = env.reset(options={"cell": (i, j)})
        assert np.abs(obs[:2] - (i, j)).max() <= 0.1
    obs, _ = env.reset(options={"position": (1.0, 1.0)})
    np.testing.assert_array_equal(obs, [1.0, 1.0, 0.0, 0.0])


def test_seeded_reset_is_deterministic(env):
    a, _ = env.reset(seed=7)
    b, _ = env.reset(seed=7)
    np.testing.assert_array_equal(a, b)


def test_sim_state_round_trip_replays(env):
    rng = np.random.default_rng(3)
    env.reset(seed=3)
    actions = rng.uniform(-1, 1, size=(300, 2))
    for a in actions[:100]:
        env.step(a)
    s = env.get_sim_state()
    assert s.dtype == np.float64 and s.shape == (4,)
    first = np.array([env.step(a)[0] for a in actions[100:]])
    back = env.set_sim_state(s)
    np.testing.assert_array_equal(back, s)
    np.testing.assert_array_equal(env.get_sim_state(), s)
    again = np.array([env.step(a)[0] for a in actions[100:]])
    np.testing.assert_array_equal(first, again)


def test_labeler_marks_exactly_the_region_states(env):
    centers, half = REGIONS[env.layout]
    rng = np.random.default_rng(0)
    b = env.schematic().bounds
    xy = np.column_stack([rng.uniform(b[0], b[1], 20_000), rng.uniform(b[2], b[3], 20_000)])
    # plus points just inside and just outside every edge
    edge = []
    for cx, cy in centers:
        for s in (-1, 1):
            for eps in (-1e-6, 1e-6):
                edge += [(cx + s * (half + eps), cy), (cx, cy + s * (half + eps))]
    xy = np.vstack([xy, np.array(edge)])
    obs = np.column_stack([xy, rng.normal(size=(len(xy), 2))])
    want = np.stack([(np.abs(xy[:, 0] - cx) <= half) & (np.abs(xy[:, 1] - cy) <= half)
                     for cx, cy in centers], 1).astype(np.uint8)
    got = env.label(obs)
    assert got.dtype == np.uint8 and got.shape == (len(xy), 6)
    np.testing.assert_array_equal(got, want)
    assert env.region_spec.propositions == [f"p{k}" for k in range(6)]
    assert want.sum(1).max() == 1  # disjoint, and the sample hits regions
    RegionSpec.from_dict(env.region_spec.to_dict())  # validates disjointness
    if env.layout == "large":
        # DESIGN §5.3's large squares p3 (6, 6) and p4 (5, 7) touch at the corner (5.5, 6.5), which
        # lies inside wall cell (6, 7), so no reachable state is labelled twice (touching is
        # allowed by RegionSpec); every other pair is strictly apart.
        for a in range(6):
            for b in range(a + 1, 6):
                (ax, ay), (bx, by) = centers[a], centers[b]
                gap = max(abs(ax - bx), abs(ay - by)) - 2 * half
                if (a, b) == (3, 4):
                    assert gap == 0 and dist_to_walls(np.array([5.5, 6.5]), "large")[0] == 0
                else:
                    assert gap > 0


def test_region_centres_in_free_cells(env):
    centers, half = REGIONS[env.layout]
    rows = D4RL_ROWS[env.layout]
    for cx, cy in centers:
        i, j = int(np.floor(cx + 0.7)), int(np.floor(cy + 0.7))  # geometric cell
        assert rows[i][j] != "#"
        assert dist_to_walls(np.array([cx, cy]), env.layout)[0] > 0.1
        if env.layout == "medium":  # medium squares lie entirely in free space
            corners = np.array([[cx + sx * half, cy + sy * half] for sx in (-1, 1)
                                for sy in (-1, 1)])
            assert dist_to_walls(corners, env.layout).min() > 0


def test_track_is_diffusers_controller(env):
    obs = np.array([1.0, 2.0, 0.5, -0.5])
    target = np.array([1.2, 1.9, 0.0, 0.0])
    np.testing.assert_allclose(env.track(obs, target), [0.2 - 0.5, -0.1 + 0.5])
    np.testing.assert_allclose(env.track(obs, obs + 10), [1.0, 1.0])
    batch = env.track(np.tile(obs, (3, 1)), np.tile(target, (3, 1)))
    assert batch.shape == (3, 2)


def test_sample_free_position_and_teleport(env):
    rng = np.random.default_rng(0)
    pts = np.array([env.sample_free_position(rng) for _ in range(3000)])
    assert dist_to_walls(pts, env.layout).min() >= 0.1
    cells = {(int(np.floor(x + 0.7)), int(np.floor(y + 0.7))) for x, y in pts}
    assert cells == set(free_of(env.layout))
    obs = env.teleport(pts[0])
    np.testing.assert_array_equal(obs, [pts[0][0], pts[0][1], 0.0, 0.0])
    wall = np.array(walls_of(env.layout)[0], float) - 0.2
    with pytest.raises(ValueError):
        env.teleport(wall)


def test_reward_and_termination(env):
    g = np.array({"medium": (6, 6), "large": (7, 9)}[env.layout], float)
    env.reset(options={"position": g + (0.1, -0.3)})
    _, r, term, trunc, _ = env.step(np.zeros(2))
    assert r == 1.0 and not term and not trunc
    env.reset(options={"position": g - 0.4})
    _, r, *_ = env.step(np.zeros(2))
    assert r == 0.0
    env.reset(seed=0)
    for _ in range(env.max_episode_steps - 1):
        *_, term, trunc, _ = env.step(np.zeros(2))
        assert not term and not trunc
    *_, term, trunc, _ = env.step(np.zeros(2))
    assert trunc and not term


def test_schematic_and_spec(env):
    sch = env.schematic()
    assert sch.x_down
    want = sorted((i - 0.2, j - 0.2) for i, j in walls_of(env.layout))
    got = sorted((round(cx, 9), round(cy, 9)) for cx, cy, hx, hy in sch.walls)
    np.testing.assert_allclose(got, want)
    assert all(hx == 0.5 and hy == 0.5 for *_, hx, hy in sch.walls)
    n, m = len(D4RL_ROWS[env.layout]), len(D4RL_ROWS[env.layout][0])
    np.testing.assert_allclose(sch.bounds, (-0.7, n - 0.7, -0.7, m - 0.7))
    spec = json.loads(json.dumps(env.spec()))
    assert spec["layout_string"] == env.layout_str
    assert spec["physics"]["gear"] == 100.0


def test_collector_deterministic_and_contract(env):
    def run(seed):
        col = make_collector(layout=env.layout)
        rng = np.random.default_rng(seed)
        return col, [(col.episode(env, rng, env.max_episode_steps), col.last_goal,
                      col.last_reached) for _ in range(6)]

    _, a = run(5)
    col, b = run(5)
    _, c = run(6)
    for (ea, ga, _), (eb, gb, _) in zip(a, b, strict=True):
        assert ga == gb
        for k in ("obs", "action", "sim_state"):
            np.testing.assert_array_equal(ea[k], eb[k])
    assert any(len(x[0]["obs"]) != len(y[0]["obs"]) or not np.array_equal(x[0]["obs"], y[0]["obs"])
               for x, y in zip(a, c, strict=True))
    free = set(free_of(env.layout))
    for ep, goal, reached in b:
        t = len(ep["obs"])
        assert ep["obs"].shape == (t, 4) and ep["obs"].dtype == np.float32
        assert ep["action"].shape == (t, 2) and ep["action"].dtype == np.float32
        assert ep["sim_state"].shape == (t, 4) and ep["sim_state"].dtype == np.float64
        assert np.abs(ep["action"]).max() <= 1.0
        np.testing.assert_array_equal(ep["obs"], ep["sim_state"].astype(np.float32))
        assert goal in free and reached
        # Replaying the stored actions from the first stored state reproduces every stored
        # state (obs[t] is BEFORE action[t]), and the episode ends at its goal: the state after
        # the last action is within 0.5 of the goal cell, and no earlier one was.
        env.set_sim_state(ep["sim_state"][0])
        states = [env.get_sim_state()]
        for act in ep["action"]:
            states.append(env.step(act)[0])
        states = np.array(states)
        np.testing.assert_array_equal(states[:-1], ep["sim_state"])
        d = np.linalg.norm(states[:, :2] - np.array(goal, float), axis=1)
        assert d[-1] <= 0.5 and (d[1:-1] > 0.5).all()
    assert col.settings()["action_noise"] == 0.5
    json.dumps(col.settings())


def test_collector_respects_max_steps(env):
    col = make_collector(layout=env.layout, chain=False)
    ep = col.episode(env, np.random.default_rng(0), 7)
    assert len(ep["obs"]) <= 7
    with pytest.raises(ValueError):
        make_collector(layout="medium" if env.layout == "large" else "large").episode(
            env, np.random.default_rng(0), 10)


def test_render_shows_walls_and_floor(env, gl):
    env.teleport(np.array(free_of(env.layout)[-1], float) - 0.2)  # the point, out of the way
    img = env.render()
    n, m = len(D4RL_ROWS[env.layout]), len(D4RL_ROWS[env.layout][0])
    assert img.dtype == np.uint8 and img.ndim == 3 and img.shape[2] == 3
    assert img.shape[1] * n == img.shape[0] * m  # whole maze, square cells
    ppu = img.shape[0] / n

    def px(i, j):  # centre of cell (i, j): world (i + 1, j + 1), image edge at world 0.5
        return img[int((i + 0.5) * ppu), int((j + 0.5) * ppu)].astype(int)

    wall = px(0, 0)
    floor_cells = [c for c in free_of(env.layout)[:-1]
                   if all(np.hypot(c[0] - 0.2 - x, c[1] - 0.2 - y) > 0.8
                          for x, y in REGIONS[env.layout][0])]
    floor = px(*floor_cells[0])
    assert np.abs(wall - floor).sum() > 150
    for i, j in walls_of(env.layout):  # every wall cell looks like a wall, not like floor
        assert np.abs(px(i, j) - wall).sum() < np.abs(px(i, j) - floor).sum()
    for i, j in floor_cells:
        assert np.abs(px(i, j) - floor).sum() < np.abs(px(i, j) - wall).sum()
    assert img.std() > 20


def test_grid_policy_follows_shortest_free_paths(env):
    """D4RL's Q-iteration waypoints: from every free cell to every goal cell the greedy path
    steps between 4-adjacent free cells and is as short as a BFS (computed here) says."""
    from collections import deque

    from doppler_cli.envs.maze2d_layouts import greedy_next_state

    rows = D4RL_ROWS[env.layout]
    n = len(rows)
    free = set(free_of(env.layout))

    def bfs(goal):
        dist, q = {goal: 0}, deque([goal])
        while q:
            i, j = q.popleft()
            for c in ((i + 1, j), (i - 1, j), (i, j + 1), (i, j - 1)):
                if c in free and c not in dist:
                    dist[c] = dist[(i, j)] + 1
                    q.append(c)
        return dist

    for goal in free:
        succ = greedy_next_state(env.layout_str, goal)
        dist = bfs(goal)
        for start in free:
            cell, steps = start, 0
            while cell != goal:
                s = succ[cell[0] + cell[1] * n]  # D4RL GridSpec index: row + col * rows
                nxt = (s % n, s // n)
                assert nxt in free and abs(nxt[0] - cell[0]) + abs(nxt[1] - cell[1]) == 1
                cell, steps = nxt, steps + 1
            assert steps == dist[start]
