"""`doppler export` formats, checked with the formats' own readers (h5py keys for D4RL, zarr
groups for Diffusion Policy, `minari.load_dataset` for Minari) against their definitions."""

from __future__ import annotations

import json
import sys

import h5py
import numpy as np
import pytest
import zarr

from doppler_cli.artifacts import open_dataset
from doppler_cli.artifacts.exporters import (
    MANIFEST_ATTR,
    default_minari_id,
    export_d4rl,
    export_dp_zarr,
    export_minari,
    qpos_qvel_columns,
)
from doppler_cli.errors import InputError


def _load(path):
    with open_dataset(path) as ds:
        return ds.load_all(), ds.attrs


@pytest.fixture(scope="module")
def maze(tmp_path_factory):
    """A tiny labeled maze2d-medium dataset (4 episodes of up to 60 steps)."""
    from doppler_cli.cli import main

    d = tmp_path_factory.mktemp("maze")
    assert main(["collect", "--env", "maze2d-medium", "--steps", "200", "--max-episode-steps",
                 "60", "-o", str(d / "d.zarr")]) == 0
    assert main(["label", str(d / "d.zarr")]) == 0
    return _load(d / "d.zarr")


@pytest.fixture(scope="module")
def pusht(tmp_path_factory):
    from doppler_cli.cli import main

    d = tmp_path_factory.mktemp("pusht")
    assert main(["collect", "--env", "pusht", "--steps", "80", "--max-episode-steps", "30",
                 "-o", str(d / "p.zarr")]) == 0
    return _load(d / "p.zarr")


def test_d4rl_has_d4rls_keys(maze, tmp_path):
    arrays, attrs = maze
    export_d4rl(arrays, attrs, tmp_path / "m.hdf5")
    ends = arrays["meta/episode_ends"]
    n = int(ends[-1])
    with h5py.File(tmp_path / "m.hdf5", "r") as f:
        np.testing.assert_array_equal(f["observations"][()], arrays["data/obs"])
        np.testing.assert_array_equal(f["actions"][()], arrays["data/action"])
        assert f["observations"].dtype == np.float32 and f["rewards"].shape == (n,)
        np.testing.assert_array_equal(f["rewards"][()], 0.0)  # no data/reward collected
        np.testing.assert_array_equal(f["terminals"][()], False)
        # D4RL marks the last step of each episode in timeouts.
        np.testing.assert_array_equal(np.flatnonzero(f["timeouts"][()]) + 1, ends)
        # Maze2d: qpos / qvel are the sim state's (and the obs') two halves, as in D4RL.
        np.testing.assert_array_equal(f["infos/qpos"][()], arrays["data/sim_state"][:, :2])
        np.testing.assert_array_equal(f["infos/qvel"][()], arrays["data/sim_state"][:, 2:])
        np.testing.assert_array_equal(f["doppler/data/labels"][()], arrays["data/labels"])
        manifest = json.loads(f.attrs[MANIFEST_ATTR])
    assert manifest["env_id"] == "maze2d-medium"
    assert manifest["attrs"]["propositions"] == attrs["propositions"]
    assert "data/reward" not in manifest["arrays"]


def test_qpos_qvel_columns_by_env_spec():
    names = ["agent_x", "agent_y", "agent_vx", "agent_vy", "block_x", "block_y",
             "block_angle", "block_vx", "block_vy", "block_angular_velocity"]
    assert qpos_qvel_columns("pusht", {"sim_state": names}, 10) == ([0, 1, 4, 5, 6],
                                                                   [2, 3, 7, 8, 9])
    layout = {"time": [0, 1], "qpos": [1, 4], "qvel": [4, 6]}
    assert qpos_qvel_columns("quadruped-lab", {"state_layout": layout}, 10) == ([1, 2, 3],
                                                                                [4, 5])
    assert qpos_qvel_columns("maze2d-large", {}, 4) == ([0, 1], [2, 3])
    with pytest.raises(InputError, match="qpos"):
        qpos_qvel_columns("other", {}, 7)


def test_dp_zarr_is_a_replay_buffer(pusht, tmp_path):
    arrays, attrs = pusht
    export_dp_zarr(arrays, attrs, tmp_path / "p.zarr")
    root = zarr.open_group(str(tmp_path / "p.zarr"), mode="r")
    assert root.metadata.zarr_format == 2  # what DP's zarr-python 2 ReplayBuffer opens
    np.testing.assert_array_equal(root["meta/episode_ends"][...], arrays["meta/episode_ends"])
    np.testing.assert_array_equal(root["data/action"][...], arrays["data/action"])
    # DP's PushT state: agent x, y, block x, y, angle (unwrapped, from the sim state).
    sim = arrays["data/sim_state"]
    np.testing.assert_array_equal(root["data/state"][...],
                                  sim[:, [0, 1, 4, 5, 6]].astype(np.float32))
    for name in arrays:
        assert root[name].shape[0] == arrays[name].shape[0]


def test_dp_zarr_refuses_hdf5(pusht, tmp_path):
    with pytest.raises(InputError, match="zarr"):
        export_dp_zarr(*pusht, tmp_path / "p.h5")
    assert not (tmp_path / "p.h5").exists()


def test_minari_loads_with_minari(maze, tmp_path, monkeypatch):
    minari = pytest.importorskip("minari")
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "root"))
    arrays, attrs = maze
    dataset_id = "doppler/maze2d-medium-test-v0"
    export_minari(arrays, attrs, tmp_path / "root", dataset_id)
    ds = minari.load_dataset(dataset_id)
    ends = arrays["meta/episode_ends"]
    assert ds.total_episodes == len(ends) and ds.total_steps == int(ends[-1])
    assert ds.observation_space.shape == (4,) and ds.action_space.shape == (2,)
    np.testing.assert_array_equal(ds.action_space.high, attrs["env_spec"]["action_high"])
    starts = np.concatenate([[0], ends[:-1]])
    for k, ep in enumerate(ds.iterate_episodes()):
        s, e = starts[k], ends[k]
        # Minari's T + 1 observations: the episode's, then its last one again.
        np.testing.assert_array_equal(ep.observations[:-1], arrays["data/obs"][s:e])
        np.testing.assert_array_equal(ep.observations[-1], arrays["data/obs"][e - 1])
        np.testing.assert_array_equal(ep.actions, arrays["data/action"][s:e])
        assert ep.truncations[-1] and not ep.truncations[:-1].any()
        assert not ep.terminations.any()
        np.testing.assert_array_equal(ep.infos["data"]["labels"][:-1],
                                      arrays["data/labels"][s:e])
    assert [p.name for p in (tmp_path / "root" / "doppler").iterdir()] in (
        ["maze2d-medium-test-v0", "namespace_metadata.json"],
        ["namespace_metadata.json", "maze2d-medium-test-v0"])  # no temporaries left
    with pytest.raises(InputError, match="exists"):
        export_minari(arrays, attrs, tmp_path / "root", dataset_id)
    export_minari(arrays, attrs, tmp_path / "root", dataset_id, force=True)


def test_minari_missing_names_the_extra(maze, tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "minari", None)  # import minari raises ImportError
    with pytest.raises(InputError, match=r"doppler-ltl\[minari\]"):
        export_minari(*maze, tmp_path / "root", "doppler/x-v0")
    assert not (tmp_path / "root").exists()


def test_default_minari_id():
    assert default_minari_id("maze2d-medium", "runs/data.zarr.zip") == \
        "doppler/maze2d-medium-data-v0"
    assert default_minari_id("pusht", "my set.h5") == "doppler/pusht-my_set-v0"
