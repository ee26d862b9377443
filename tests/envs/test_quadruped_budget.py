"""Quadruped: the paper's tasks fit the step limits, the collected options span the room's
distances, and the tracking controller follows noisy (diffusion-like) plans.

These pin the env-side facts behind a reduced run's diagnosis (a robot that wandered for
1550 steps without finishing ``~table U (screen & (~kitchen U door))``): it was not the
limits, the data's reach or the controller. Paths here come from the room's occupancy grid
(geodesics keeping the footprint clear), lengths and errors from the test's own arithmetic.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from doppler_cli.envs.quadruped import DT, QuadrupedEnv, make_collector, room_grid

# The paper's tasks as legs (goal, region to keep out of on the way).
TASK_LEGS = {"lab": [("screen", "table"), ("door", "kitchen")],
             "office": [("corridor", "door"), ("seat", "table")]}
OPTION_STEPS = 31  # k of the small/paper presets (horizon 32)
MAX_OPTIONS = 50  # the planner's limit: 50 options of k steps


def _task_path_length(room: str, start: np.ndarray) -> float:
    env = QuadrupedEnv(room)
    grid = room_grid(room)
    regs = {r.name: r for r in env.region_spec.regions}
    p, total = np.asarray(start, float), 0.0
    for goal, avoid in TASK_LEGS[room]:
        path = grid.path(p, regs[goal].center, avoid=[(regs[avoid].center, regs[avoid].radius)])
        assert path is not None, (room, start, goal)
        pts = np.vstack([p, path])
        # Up to the region's rim: the leg is done on entering it.
        total += float(np.sum(np.hypot(*np.diff(pts, axis=0).T))) - regs[goal].radius
        p = path[-1]
    return total


@pytest.mark.parametrize("room", ["lab", "office"])
def test_paper_task_fits_the_limits_from_anywhere(room):
    """From 40 random starts (free, outside the regions), the shortest safe path through the
    task, walked at half the forward speed limit, takes at most two thirds of the planner's
    50 options (the limit ``roll_sat`` is judged at); so a planner that runs out of those steps
    is wandering, not short of time. (The env's 600-step episode limit, where the secondary
    ``verdict_limit`` is judged, is tighter: lab paths take 9.3 m on average, office ones 13.7 m,
    up to 19.5 m, i.e. up to 781 steps at 0.5 m/s.)"""
    env = QuadrupedEnv(room)
    rng = np.random.default_rng(0)
    starts = []
    while len(starts) < 40:  # the planner's starts: free and outside every region
        p = env.sample_free_position(rng)
        if not env.label(np.r_[p, 0.0, 0.0, 0.0, 0.0][None]).any():
            starts.append(p)
    lengths = [_task_path_length(room, p) for p in starts]
    v = 0.5 * float(env.action_high[0])
    worst_steps = max(lengths) / v / DT
    assert 4.0 < np.mean(lengths) < 16.0
    assert worst_steps < MAX_OPTIONS * OPTION_STEPS * 2 / 3
    if room == "lab":
        assert worst_steps < env.max_episode_steps


@pytest.mark.parametrize("room", ["lab", "office"])
def test_collected_option_windows_span_the_room(room):
    """k-step windows of collected episodes move ~0.8 m (options of the diffusion horizon can
    cross the room in ~10-15 decisions), and episodes start in and reach every key location."""
    env = QuadrupedEnv(room)
    col = make_collector(room)
    rng = np.random.default_rng(3)
    disp, touched = [], np.zeros(4, bool)
    for _ in range(24):
        ep = col.episode(env, rng, env.max_episode_steps)
        o = ep["obs"].astype(np.float64)
        touched |= env.label(o).any(axis=0).astype(bool)
        for a in range(0, len(o) - OPTION_STEPS, OPTION_STEPS):
            disp.append(math.hypot(*(o[a + OPTION_STEPS, :2] - o[a, :2])))
    assert touched.all()
    assert 0.6 < np.mean(disp) < 1.3, np.mean(disp)
    assert np.percentile(disp, 10) > 0.2


def test_track_follows_a_jittery_plan_like_its_smooth_version():
    """Diffusion options of a briefly trained model jitter around a smooth path (here ~0.1 m
    per step, the order a reduced-budget model shows); tracking such a plan must follow the
    smooth path (errors of the order of the jitter, no drift, no blow-up), not chase each
    sample."""
    env = QuadrupedEnv("lab")
    rng = np.random.default_rng(7)
    start = np.array([1.5, 3.9, 0.0])
    smooth = [np.r_[start, 0.0, 0.0, 0.0]]
    for t in range(1, 120):
        v = min(0.6, 0.04 * t)
        x, y = smooth[-1][:2]
        smooth.append(np.array([x + v * DT, y, 0.0, v, 0.0, 0.0]))
    smooth = np.array(smooth)
    assert env.is_free(smooth[:, :2]).all()
    noisy = smooth.copy()
    noisy[1:, :2] += rng.normal(0.0, 0.1 / math.sqrt(2), size=(len(smooth) - 1, 2))
    noisy[1:, 3:5] += rng.normal(0.0, 0.1, size=(len(smooth) - 1, 2))
    obs, _ = env.reset(options={"position": start})
    err = []
    for t in range(1, len(noisy)):
        obs, *_ = env.step(env.track(obs, noisy[t]))
        err.append(math.hypot(*(obs[:2] - smooth[t, :2])))
    err = np.array(err)
    assert err.mean() < 0.1 and err.max() < 0.25, (err.mean(), err.max())
    # It got where the smooth plan goes (no lag piling up over the 6 s).
    assert abs(obs[0] - smooth[-1, 0]) < 0.15
