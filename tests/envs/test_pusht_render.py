"""PushT camera frames: with ``roles`` a region is drawn in the colour the schematic gives it for
that role; without, the frame is the index-coloured one, bit for bit.

``render()`` tints a region by blending its colour at 0.35 over what lies under it (the white
table or the light green goal T), so the expected pixel is computed here from the colour, the
table and an independent point-in-T, at pixels well inside each disc (the labels sit outside
its top right) and away from the goal's edges.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from doppler_cli.envs.pusht import PushTEnv
from doppler_cli.envs.schematic import REGION_PALETTE, ROLE_COLORS
from doppler_cli.errors import InputError

GOAL = (256.0, 256.0, math.pi / 4)
WHITE = np.array([255.0, 255.0, 255.0])
GOAL_GREEN = np.array([144.0, 238.0, 144.0])
TINT = 0.35
ROLES = list(ROLE_COLORS)
# Agent bottom right, block top right: both clear of every region.
STATE = [450.0, 450.0, 420.0, 100.0, 0.0]


def _inside_t(xy: np.ndarray, pose) -> np.ndarray:
    d = xy - np.array(pose[:2])
    c, s = math.cos(pose[2]), math.sin(pose[2])
    u = c * d[:, 0] + s * d[:, 1]
    v = -s * d[:, 0] + c * d[:, 1]
    return ((np.abs(u) <= 60) & (v >= 0) & (v <= 30)) | ((np.abs(u) <= 15) & (v >= 30)
                                                           & (v <= 120))


def _probe_pixels(env: PushTEnv, k: int) -> tuple[np.ndarray, np.ndarray]:
    """Pixels (col, row) well inside region k's disc, and what lies under each (RGB)."""
    reg = env.region_spec.regions[k]
    cx, cy = reg.center
    r = reg.radius
    g = np.arange(-r, r + 1)
    cols, rows = np.meshgrid(np.round(cx) + g, np.round(cy) + g)
    pts = np.stack([cols.ravel(), rows.ravel()], 1)
    pts = pts[np.hypot(pts[:, 0] - cx, pts[:, 1] - cy) < 0.7 * r]
    inside = _inside_t(pts, GOAL)
    clear = np.ones(len(pts), bool)  # same side of the goal's outline 3 px around
    for d in ((3, 0), (-3, 0), (0, 3), (0, -3), (3, 3), (-3, -3), (3, -3), (-3, 3)):
        clear &= _inside_t(pts + d, GOAL) == inside
    pts, inside = pts[clear], inside[clear]
    under = np.where(inside[:, None], GOAL_GREEN, WHITE)
    return pts.astype(int), under


def _assert_tinted(env: PushTEnv, img: np.ndarray, colours) -> None:
    for k, colour in enumerate(colours):
        pts, under = _probe_pixels(env, k)
        assert len(pts) > 100, k
        got = img[pts[:, 1], pts[:, 0]].astype(float)
        want = TINT * np.asarray(colour, float) + (1 - TINT) * under
        assert np.abs(got - want).max() <= 1.0, (k, colour)


@pytest.fixture
def env() -> PushTEnv:
    e = PushTEnv()
    e.reset(options={"state": STATE})
    return e


@pytest.mark.parametrize("shift", range(len(ROLES)))
def test_regions_take_the_schematic_role_colours(env, shift):
    props = env.region_spec.propositions
    roles = {p: ROLES[(k + shift) % len(ROLES)] for k, p in enumerate(props)}
    img = env.render(roles=roles)
    _assert_tinted(env, img, [ROLE_COLORS[roles[p]] for p in props])


def test_no_roles_gives_the_index_coloured_frame_bit_for_bit(env):
    before = PushTEnv()  # a fresh env, never rendered with roles
    before.set_sim_state(env.get_sim_state())
    ref = before.render()
    _assert_tinted(env, ref, REGION_PALETTE[:4])  # the index colours, explicitly
    colourful = env.render(roles={"p0": "avoid", "p3": "next"})
    assert not np.array_equal(colourful, ref)
    np.testing.assert_array_equal(env.render(), ref)  # no roles carried over
    np.testing.assert_array_equal(env.render(roles=None), ref)


def test_roles_recolour_per_frame_and_leave_the_simulation_alone(env):
    env.step(np.array([440.0, 455.0]))  # a last action (drawn as a cross) to keep too
    s, last = env.get_sim_state(), env._last_action.copy()
    red = env.render(roles={"p2": "avoid"})  # unnamed propositions are neutral, as drawn
    _assert_tinted(env, red, [ROLE_COLORS["avoid"] if p == "p2" else ROLE_COLORS["neutral"]
                              for p in env.region_spec.propositions])
    np.testing.assert_array_equal(env.get_sim_state(), s)
    np.testing.assert_array_equal(env._last_action, last)
    # The next step is the one taken without rendering.
    a = np.array([430.0, 440.0])
    after_render = env.step(a)[0]
    env.set_sim_state(s)
    np.testing.assert_array_equal(env.step(a)[0], after_render)


def test_unknown_role_is_refused_by_name(env):
    with pytest.raises(InputError, match=r"unknown region role.*'bogus'"):
        env.render(roles={"p0": "bogus"})


def test_small_frames_follow_roles_too():
    small = PushTEnv(render_size=128)
    small.reset(options={"state": STATE})
    plain = small.render()
    red = small.render(roles={p: "avoid" for p in small.region_spec.propositions})
    c = small.world_to_pixel(np.array([small.region_spec.regions[3].center]))[0]
    px_plain, px_red = plain[round(c[1]), round(c[0])], red[round(c[1]), round(c[0])]
    want = TINT * np.asarray(ROLE_COLORS["avoid"], float) + (1 - TINT) * WHITE
    assert np.abs(px_red - want).max() <= 2 and not np.array_equal(px_plain, px_red)
