"""Maze2d camera frames: with ``roles`` a region has the colour in the top camera that the
schematic fills it with; without, the frame is the index-coloured one, bit for bit.

The expected colour is computed here from the schematic's palette constants (the role colour
blended at ``REGION_ALPHA`` over ``BACKGROUND``, what ``draw_schematic`` fills a region with)
and checked against the schematic's pixels too; the camera's colour is the median of the
pixels that a region's site shows in (found by painting that site alone magenta, so the walls
over it and the labels drawn on top are left out).
"""

from __future__ import annotations

import numpy as np
import pytest

from doppler_cli.envs.maze2d import Maze2dEnv
from doppler_cli.envs.schematic import (
    BACKGROUND,
    REGION_ALPHA,
    REGION_PALETTE,
    ROLE_COLORS,
    draw_schematic,
    region_colors,
    world_to_pixel,
)
from doppler_cli.errors import InputError

TOL = 12  # levels (0-255) a lit camera pixel may differ from the schematic's fill
ROLES = list(ROLE_COLORS)


@pytest.fixture(scope="module", params=["medium", "large"])
def env(request, gl) -> Maze2dEnv:
    e = Maze2dEnv(request.param, render_height=240)
    i, j = e.cells[-1]  # D4RL's last free cell: clear of every region
    e.reset(options={"sim_state": [i - 0.2, j - 0.2, 0.3, -0.2]})
    yield e
    e.close()


def _site_masks(env: Maze2dEnv) -> dict[str, np.ndarray]:
    """Pixels of the top camera's frame in which each region's site shows."""
    rgba = env.model.site_rgba
    keep = rgba.copy()
    ids = env._region_sites
    rgba[ids, 3] = 0.0
    base = env._render_camera().astype(int)
    out = {}
    for r, g in zip(env.region_spec.regions, ids, strict=True):
        rgba[g] = (1.0, 0.0, 1.0, 1.0)
        out[r.name] = np.abs(env._render_camera().astype(int) - base).sum(-1) > 30
        rgba[g, 3] = 0.0
    rgba[:] = keep
    return out


def _free_point(env: Maze2dEnv, reg) -> np.ndarray:
    """A point of the region halfway to a corner, clear of the walls (regions reach into them)
    and of the label at the centre."""
    for sx, sy in ((1, 1), (1, -1), (-1, 1), (-1, -1)):
        xy = np.asarray(reg.center) + 0.5 * np.asarray(reg.half) * (sx, sy)
        if env.wall_distance(xy[None])[0] > 0.1:
            return xy
    raise AssertionError(f"no free point in {reg.name}")


def _fill(rgb) -> np.ndarray:
    return REGION_ALPHA * np.asarray(rgb, float) + (1 - REGION_ALPHA) * np.asarray(BACKGROUND)


@pytest.mark.parametrize("shift", range(len(ROLES)))
def test_camera_regions_take_the_schematic_role_colours(env, shift):
    props = env.region_spec.propositions
    roles = {p: ROLES[(k + shift) % len(ROLES)] for k, p in enumerate(props)}
    masks = _site_masks(env)
    frame = env.render(roles=roles).astype(float)
    sch = env.schematic()
    img = draw_schematic(sch, roles=roles, size=640).astype(float)
    for reg in env.region_spec.regions:
        want = _fill(ROLE_COLORS[roles[reg.name]])
        # The schematic fills the region with that colour (at a free point off the label) ...
        xy = _free_point(env, reg)
        c = world_to_pixel(sch, xy[None], 640)[0]
        np.testing.assert_allclose(img[int(c[1]), int(c[0])], want, atol=2)
        # ... and the camera shows the site in it.
        assert masks[reg.name].sum() > 100, reg.name
        cam = np.median(frame[masks[reg.name]], axis=0)
        assert np.abs(cam - want).max() <= TOL, (reg.name, roles[reg.name], cam, want)
        # The nearest role colour is the region's own (roles stay told apart).
        dist = {r: np.abs(cam - _fill(ROLE_COLORS[r])).max() for r in ROLES}
        assert min(dist, key=dist.__getitem__) == roles[reg.name]


def test_no_roles_gives_the_index_coloured_frame_bit_for_bit(env):
    fresh = Maze2dEnv(env.layout, render_height=240)  # never rendered with roles
    try:
        fresh.set_sim_state(env.get_sim_state())
        before = fresh.render()
        # The XML's translucent index colours (REGION_PALETTE, as written there at alpha 0.6).
        want = np.array([[round(v / 255, 4) for v in REGION_PALETTE[k]] + [0.6]
                         for k in range(len(fresh.region_spec.regions))], np.float32)
        np.testing.assert_array_equal(fresh.model.site_rgba[fresh._region_sites], want)
        colourful = fresh.render(roles={p: "avoid" for p in fresh.region_spec.propositions})
        assert not np.array_equal(colourful, before)
        np.testing.assert_array_equal(fresh.render(), before)  # no roles carried over
        np.testing.assert_array_equal(fresh.model.site_rgba[fresh._region_sites], want)
        np.testing.assert_array_equal(fresh.render(roles=None), before)
    finally:
        fresh.close()


def test_roles_recolour_per_frame_and_leave_the_simulation_alone(env):
    props = env.region_spec.propositions
    s = env.get_sim_state()
    masks = _site_masks(env)
    first = props[0]
    red = env.render(roles={first: "avoid"}).astype(float)  # unnamed propositions are neutral
    np.testing.assert_allclose(np.median(red[masks[first]], 0), _fill(ROLE_COLORS["avoid"]),
                               atol=TOL)
    for p in props[1:]:
        np.testing.assert_allclose(np.median(red[masks[p]], 0), _fill(ROLE_COLORS["neutral"]),
                                   atol=TOL)
    np.testing.assert_array_equal(env.get_sim_state(), s)
    assert env.data.time == 0.0
    # The next step is the one taken without rendering.
    a = np.array([0.4, -0.7])
    after_render = env.step(a)[0]
    env.set_sim_state(s)
    np.testing.assert_array_equal(env.step(a)[0], after_render)
    env.set_sim_state(s)


def test_unknown_role_is_refused_by_name(env):
    first = env.region_spec.propositions[0]
    before = env.model.site_rgba.copy()
    with pytest.raises(InputError, match=r"unknown region role.*'bogus'"):
        env.render(roles={first: "bogus"})
    np.testing.assert_array_equal(env.model.site_rgba, before)  # nothing repainted


def test_region_colors_is_the_schematic_mapping(env):
    spec = env.region_spec
    assert region_colors(spec) == [REGION_PALETTE[k] for k in range(len(spec.regions))]
    assert region_colors(spec, {"p1": "next"}) == [
        ROLE_COLORS["next"] if r.name == "p1" else ROLE_COLORS["neutral"] for r in spec.regions]
    with pytest.raises(InputError, match="bogus"):
        region_colors(spec, {"p1": "bogus"})
