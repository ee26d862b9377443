"""Quadruped camera frames: a region has the colour in the MuJoCo view that the schematic draws.

The expected colour is computed here from the schematic's own palette constants (the colour
blended at ``REGION_ALPHA`` over ``BACKGROUND``, what ``draw_schematic`` fills a region with)
and checked against the schematic's pixels too; the camera's colour is the median of the
pixels that the region's disc covers (found by painting that disc alone magenta).
"""

from __future__ import annotations

import numpy as np
import pytest

from doppler_cli.envs.quadruped import QuadrupedEnv
from doppler_cli.envs.schematic import (
    BACKGROUND,
    REGION_ALPHA,
    REGION_PALETTE,
    ROLE_COLORS,
    draw_schematic,
    world_to_pixel,
)
from doppler_cli.errors import InputError

TOL = 12  # levels (0-255) a lit camera pixel may differ from the schematic's fill


@pytest.fixture(scope="module", params=["lab", "office"])
def env(request, gl) -> QuadrupedEnv:
    e = QuadrupedEnv(request.param, render_size=(240, 320))
    e.reset(options={"position": [7.0, 1.0, 0.0]})
    yield e
    e.close()


def _disc_masks(env: QuadrupedEnv) -> dict[str, np.ndarray]:
    """Pixels of the overview frame each region's disc covers."""
    rgba = env.model.geom_rgba
    keep = rgba.copy()
    ids = env._region_geoms
    for g in ids.values():
        rgba[g, 3] = 0.0
    base = env._render_camera("overview").astype(int)
    out = {}
    for name, g in ids.items():
        rgba[g] = (1.0, 0.0, 1.0, 1.0)
        out[name] = np.abs(env._render_camera("overview").astype(int) - base).sum(-1) > 30
        rgba[g, 3] = 0.0
    rgba[:] = keep
    return out


def _fill(rgb) -> np.ndarray:
    return REGION_ALPHA * np.asarray(rgb, float) + (1 - REGION_ALPHA) * np.asarray(BACKGROUND)


@pytest.mark.parametrize("by", ["index", "roles"])
def test_camera_regions_have_the_schematic_colours(env, by):
    props = env.region_spec.propositions
    roles = dict(zip(props, ["avoid", "next", "goal", "done"], strict=True)) if by == "roles" \
        else None
    masks = _disc_masks(env)
    frame = env.render(roles=roles).astype(float)
    sch = env.schematic()
    img = draw_schematic(sch, roles=roles, size=320).astype(float)
    for k, reg in enumerate(env.region_spec.regions):
        rgb = REGION_PALETTE[k] if roles is None else ROLE_COLORS[roles[reg.name]]
        want = _fill(rgb)
        # The schematic itself fills the region with that colour (a pixel off the label) ...
        c = world_to_pixel(sch, np.array([reg.center]), 320)[0]
        np.testing.assert_allclose(img[int(c[1]) + 10, int(c[0]) + 4], want, atol=2)
        # ... and the camera shows the disc in it.
        assert masks[reg.name].sum() > 200, reg.name
        cam = np.median(frame[masks[reg.name]], axis=0)
        assert np.abs(cam - want).max() <= TOL, (reg.name, cam, want)


def test_region_roles_recolour_per_frame_and_leave_the_simulation_alone(env):
    props = env.region_spec.propositions
    s = env.get_sim_state()
    masks = _disc_masks(env)
    first = props[0]
    red = env.render(roles={first: "avoid"})  # unnamed propositions are neutral, as drawn
    plain = env.render()  # no roles: the index palette again, not the last frame's roles
    m = masks[first]
    np.testing.assert_allclose(np.median(red[m], 0), _fill(ROLE_COLORS["avoid"]), atol=TOL)
    np.testing.assert_allclose(np.median(red[masks[props[1]]], 0), _fill(ROLE_COLORS["neutral"]),
                               atol=TOL)
    np.testing.assert_allclose(np.median(plain[m], 0), _fill(REGION_PALETTE[0]), atol=TOL)
    np.testing.assert_array_equal(env.get_sim_state(), s)
    assert env.region_colors({first: "next"})[first] == ROLE_COLORS["next"]
    with pytest.raises(InputError, match="unknown region role"):
        env.render(roles={first: "bogus"})
