"""The gymnasium adapter: the five ids pass gymnasium's own checker, make() needs no prior
import of the package, seeds match the direct API, and info carries the region labels."""

from __future__ import annotations

import subprocess
import sys
import warnings

import gymnasium
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import doppler_cli.envs.gym as dgym
from doppler_cli.envs.registry import make

# Small frames keep the off-screen rendering fast.
SMALL = {"Maze2dMedium-v0": {"render_height": 48}, "Maze2dLarge-v0": {"render_height": 48},
         "PushT-v0": {"render_size": 64}, "QuadrupedLab-v0": {"render_size": (48, 64)},
         "QuadrupedOffice-v0": {"render_size": (48, 64)}}
# What check_env may warn about, by design: PushT's native pixel targets and the quadruped's
# commands are not normalized to [-1, 1], and the quadruped's velocities have no bound.
ALLOWED = ("symmetric and normalized space", "minimum value is -infinity",
           "maximum value is infinity")


def test_the_five_ids_are_registered():
    assert sorted(dgym.GYM_IDS) == sorted(SMALL)
    assert set(dgym.register_envs()) <= set(gymnasium.registry)
    assert sorted(dgym.GYM_IDS.values()) == sorted(
        ["maze2d-medium", "maze2d-large", "pusht", "quadruped-lab", "quadruped-office"])


@pytest.mark.parametrize("name", list(SMALL))
def test_check_env_passes(name, gl):
    env = gymnasium.make(f"doppler/{name}", render_mode="rgb_array", **SMALL[name])
    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            check_env(env.unwrapped)
        unexpected = [str(w.message) for w in caught
                      if not any(a in str(w.message) for a in ALLOWED)]
        assert not unexpected
        assert name.startswith("Maze2d") or any("normalized" in str(w.message) for w in caught)
        obs, info = env.reset(seed=1)
        assert obs in env.observation_space
        frame = env.render()
        assert frame.dtype == np.uint8 and frame.ndim == 3 and frame.shape[2] == 3
        assert info["labels"].shape == (len(env.unwrapped.propositions),)
    finally:
        env.close()


def test_make_by_module_prefix_needs_no_import_first():
    """Gymnasium 1.x has no plugin entry points; ``module:id`` imports the module itself."""
    code = ("import sys, gymnasium\n"
            "assert 'doppler_cli' not in sys.modules\n"
            "env = gymnasium.make('doppler_cli.envs.gym:doppler/PushT-v0')\n"
            "obs, info = env.reset(seed=0)\n"
            "print(type(env.unwrapped).__name__, obs.shape, env.spec.id)\n")
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=120)
    assert res.returncode == 0, res.stderr
    assert res.stdout.split() == ["GymEnv", "(5,)", "doppler/PushT-v0"]


def test_seed_starts_the_direct_apis_episode():
    env = gymnasium.make("doppler/PushT-v0")
    direct = make("pusht")
    for seed in (0, 7):
        obs, _ = env.reset(seed=seed)
        want, _ = direct.reset(seed=seed)
        np.testing.assert_array_equal(obs, want)
        # an unseeded reset continues the same generator in both
        np.testing.assert_array_equal(env.reset()[0], direct.reset()[0])
    a = np.array([300.0, 200.0], np.float32)
    np.testing.assert_array_equal(env.step(a)[0], direct.step(a)[0])
    env.close()


def test_info_labels_are_the_regions_truth(gl):
    """At a region's centre, that region's proposition holds (its definition); each label is
    the region's membership test at the returned observation."""
    env = gymnasium.make("doppler/Maze2dMedium-v0", render_height=48)
    props = env.unwrapped.propositions
    spec = env.unwrapped.env.region_spec
    for k, region in enumerate(spec.regions):
        obs, info = env.reset(seed=0, options={"position": np.asarray(region.center)})
        assert info["labels"].dtype == np.uint8 and info["labels"][k] == 1, props[k]
        np.testing.assert_allclose(obs[:2], region.center)
        obs, _, _, _, info = env.step(np.zeros(2, np.float32))
        assert info["labels"][k] == 1  # a step at rest stays inside
    env.close()


def test_render_modes():
    env = gymnasium.make("doppler/PushT-v0", render_size=32)
    env.reset(seed=0)
    assert env.render() is None  # no render mode: gymnasium's convention
    env.close()
    with pytest.raises(ValueError, match="render_mode"):
        dgym.GymEnv("pusht", render_mode="human")
