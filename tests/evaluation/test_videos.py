"""Rollout videos: the camera half colours each region by its role at that step, as the
schematic half does (``env.render(roles=...)``)."""

from __future__ import annotations

import numpy as np

from doppler_cli.envs.pusht import PushTEnv
from doppler_cli.envs.schematic import ROLE_COLORS
from doppler_cli.evaluation.roles import region_roles
from doppler_cli.evaluation.videos import episode_frames, formula_trace
from doppler_cli.ltl import parse

TASK = "~p3 U p1"


def _episode(env: PushTEnv, n: int) -> tuple[np.ndarray, np.ndarray]:
    """Rows of an episode far from every region (agent bottom right, block top right)."""
    obs, states = [], []
    o, _ = env.reset(options={"state": [450.0, 450.0, 420.0, 100.0, 0.0]})
    for _ in range(n):
        obs.append(o)
        states.append(env.get_sim_state())
        o = env.step(np.array([440.0, 455.0]))[0]
    return np.array(obs), np.array(states)


def test_camera_half_shows_the_roles_of_each_step(monkeypatch):
    env = PushTEnv(render_size=256)
    obs, sim = _episode(env, 3)
    labels = env.label(obs)
    assert not labels.any()
    props = env.region_spec.propositions
    calls: list[dict[str, str] | None] = []
    render = env.render

    def spy(*, roles=None):
        calls.append(None if roles is None else dict(roles))
        return render(roles=roles)

    monkeypatch.setattr(env, "render", spy)
    size = 240
    frames = list(episode_frames(env, obs, sim, labels, np.zeros(len(obs), np.uint8), TASK,
                                 size=size))
    phi0 = parse(TASK, props)
    trace = formula_trace(phi0, labels, props)
    assert calls == [region_roles(phi0, phi, props) for phi in trace]
    assert calls[0]["p3"] == "avoid" and calls[0]["p1"] == "next"

    # The camera, right of compose's 4 px gap, scaled to the frame's height: p3's and p1's
    # centres (clear of the goal T) are tinted red and amber over the white table.
    for frame in frames:
        k = frame.shape[0] / env.render_size
        cam = frame[:, size + 4:].astype(float)
        for name in ("p3", "p1"):
            reg = env.region_spec.regions[props.index(name)]
            c = env.world_to_pixel(np.array([reg.center]))[0] * k
            r = reg.radius * env.render_size / 512 * k  # pixels of the frame
            patch = cam[round(c[1] + 0.3 * r) - 1:round(c[1] + 0.3 * r) + 2,
                        round(c[0] - 0.3 * r) - 1:round(c[0] - 0.3 * r) + 2].reshape(-1, 3)
            want = 0.35 * np.asarray(ROLE_COLORS[calls[0][name]], float) + 0.65 * 255.0
            assert np.abs(np.median(patch, 0) - want).max() <= 4, (name, patch.mean(0), want)
