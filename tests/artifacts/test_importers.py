"""`collect --import`: D4RL maze2d HDF5 and Diffusion Policy PushT zarr into the layout."""

from __future__ import annotations

import json
import math
import zipfile

import h5py
import numpy as np
import pytest
import zarr

from doppler_cli.artifacts import open_dataset, validate
from doppler_cli.artifacts.importers import import_d4rl_maze2d, import_dp_pusht

# maze2d-medium free cells (D4RL row = x): cell (1, 1) is free, (0, 0) is the outer wall.
FREE_CELL = (1.0, 1.0)
WALL_CELL_OBS = (-0.2, -0.2)  # wall cell (0, 0)'s centre in obs coordinates


def d4rl_file(path, *, n=50, timeouts=(9, 29), center=FREE_CELL, drop=(), seed=0):
    """A small file in D4RL's maze2d layout, including its stale-obs quirk at goal switches."""
    rng = np.random.default_rng(seed)
    qpos = np.asarray(center) + rng.uniform(-0.05, 0.05, size=(n, 2))
    qvel = rng.normal(0.0, 0.5, size=(n, 2))
    obs = np.concatenate([qpos, qvel], axis=1).astype(np.float32)
    for t in timeouts:  # D4RL does not advance the observation on the switching step
        if t + 1 < n:
            obs[t + 1] = obs[t]
    flags = np.zeros(n, bool)
    flags[list(timeouts)] = True
    data = {
        "observations": obs,
        "actions": rng.uniform(-1, 1, size=(n, 2)).astype(np.float32),
        "rewards": (rng.uniform(size=n) < 0.1).astype(np.float32),
        "terminals": np.zeros(n, bool),
        "timeouts": flags,
        "infos/qpos": qpos,
        "infos/qvel": qvel,
        "infos/goal": np.tile([[5.0, 6.0]], (n, 1)),
    }
    with h5py.File(path, "w") as f:
        for k, v in data.items():
            if k not in drop:
                f.create_dataset(k, data=v)
    return data


def dp_pusht_zarr(path, *, ends=(20, 45), drop=(), images=True, seed=0):
    """A small Diffusion Policy replay buffer (zarr v2, as DP writes it)."""
    rng = np.random.default_rng(seed)
    n = ends[-1]
    state = np.column_stack([
        rng.uniform(50, 450, size=(n, 2)), rng.uniform(100, 400, size=(n, 2)),
        rng.uniform(-2 * math.pi, 4 * math.pi, size=n),  # DP stores the angle unwrapped
    ]).astype(np.float32)
    data = {
        "data/state": state,
        "data/action": rng.uniform(0, 512, size=(n, 2)).astype(np.float32),
        "meta/episode_ends": np.asarray(ends, np.int64),
    }
    if images:
        data["data/img"] = rng.integers(0, 255, size=(n, 8, 8, 3)).astype(np.float32)
        data["data/keypoint"] = rng.uniform(0, 512, size=(n, 9, 2)).astype(np.float32)
        data["data/n_contacts"] = rng.integers(0, 3, size=(n, 1)).astype(np.float32)
    root = zarr.open_group(str(path), mode="w", zarr_format=2)
    for k, v in data.items():
        if k not in drop:
            root.create_array(k, data=v, chunks=v.shape)
    return data


def zip_dir(src, dest):
    with zipfile.ZipFile(dest, "w") as zf:
        for p in sorted(src.rglob("*")):
            if p.is_file():
                zf.write(p, p.relative_to(src).as_posix())


def one_json(result) -> dict:
    lines = result.out.splitlines()
    assert len(lines) == 1, result.out
    return json.loads(lines[0])


# -- D4RL maze2d --------------------------------------------------------------------------------
def test_d4rl_library_round_trip(tmp_path):
    src = d4rl_file(tmp_path / "m.hdf5")
    arrays, attrs = import_d4rl_maze2d(tmp_path / "m.hdf5")
    np.testing.assert_array_equal(arrays["data/obs"], src["observations"])
    np.testing.assert_array_equal(arrays["data/action"], src["actions"])
    np.testing.assert_array_equal(arrays["data/sim_state"],
                                  np.concatenate([src["infos/qpos"], src["infos/qvel"]], 1))
    np.testing.assert_array_equal(arrays["meta/episode_ends"], [10, 30, 50])
    np.testing.assert_array_equal(arrays["data/reward"], src["rewards"])
    np.testing.assert_array_equal(arrays["data/goal"], src["infos/goal"])
    assert arrays["data/obs"].dtype == np.float32
    assert arrays["data/sim_state"].dtype == np.float64
    assert attrs["collector"]["source_format"] == "d4rl-maze2d-hdf5"


def test_d4rl_timeout_on_last_step_and_terminals(tmp_path):
    d4rl_file(tmp_path / "m.hdf5", timeouts=(4, 49))
    arrays, _ = import_d4rl_maze2d(tmp_path / "m.hdf5")
    np.testing.assert_array_equal(arrays["meta/episode_ends"], [5, 50])
    with h5py.File(tmp_path / "m.hdf5", "r+") as f:
        term = np.zeros(50, bool)
        term[19] = True
        f["terminals"][...] = term
    arrays, _ = import_d4rl_maze2d(tmp_path / "m.hdf5")
    np.testing.assert_array_equal(arrays["meta/episode_ends"], [5, 20, 50])


@pytest.mark.parametrize("suffix", [".zarr", ".h5"])
def test_d4rl_cli_import(run_cli, tmp_path, suffix):
    src = d4rl_file(tmp_path / "maze2d-medium-v1.hdf5")
    out = tmp_path / f"imported{suffix}"
    r = run_cli("collect", "--env", "maze2d-medium", "--import",
                tmp_path / "maze2d-medium-v1.hdf5", "-o", out)
    assert r.code == 0, r.err
    s = one_json(r)
    assert (s["steps"], s["episodes"], s["env"]) == (50, 3, "maze2d-medium")
    with open_dataset(out) as ds:
        validate(ds)
        np.testing.assert_array_equal(ds["data/obs"], src["observations"])
        np.testing.assert_array_equal(ds.episode_ends, [10, 30, 50])
        assert ds.attrs["env_id"] == "maze2d-medium"
        assert ds.attrs["env_spec"]["layout"] == "medium"
        inputs = ds.attrs["provenance"]["inputs"]
        assert inputs[0]["path"].endswith("maze2d-medium-v1.hdf5") and inputs[0]["content_hash"]
    # The imported data labels like collected data.
    assert run_cli("label", out).code == 0


def test_d4rl_import_writes_videos_from_sim_state(run_cli, tmp_path):
    from doppler_cli.envs.video import read_video_info

    d4rl_file(tmp_path / "m.hdf5")
    out = tmp_path / "v.zarr"
    r = run_cli("collect", "--env", "maze2d-medium", "--import", tmp_path / "m.hdf5",
                "--video", "1", "-o", out)
    assert r.code == 0, r.err
    assert read_video_info(tmp_path / "v.zarr.videos" / "episode-000.mp4")[0] == 10


@pytest.mark.parametrize("key", ["infos/qpos", "observations", "timeouts", "actions"])
def test_d4rl_missing_key(run_cli, tmp_path, key):
    path = tmp_path / "d4rl.hdf5"
    d4rl_file(path, drop=(key,))
    out = tmp_path / "out.zarr"
    r = run_cli("collect", "--env", "maze2d-medium", "--import", path, "-o", out)
    assert r.code == 2 and r.out == ""
    assert r.err.strip() == (f"doppler: error: {path}: not a D4RL maze2d file: "
                             f"missing '{key}'")
    assert not out.exists()


def test_d4rl_wrong_shapes_and_files(run_cli, tmp_path):
    path = tmp_path / "bad.hdf5"
    with h5py.File(path, "w") as f:
        for k, shape in (("observations", (10, 3)), ("actions", (10, 2)), ("timeouts", (10,)),
                         ("infos/qpos", (10, 2)), ("infos/qvel", (10, 2))):
            f.create_dataset(k, data=np.zeros(shape))
    r = run_cli("collect", "--env", "maze2d-medium", "--import", path, "-o", tmp_path / "o.zarr")
    assert r.code == 2 and "'observations' has shape (10, 3), expected (N, 4)" in r.err
    junk = tmp_path / "junk.hdf5"
    junk.write_bytes(b"not hdf5 at all")
    r = run_cli("collect", "--env", "maze2d-medium", "--import", junk, "-o", tmp_path / "o.zarr")
    assert r.code == 2 and "not a D4RL maze2d file" in r.err
    # A PushT zarr given to the maze2d converter is refused too.
    dp_pusht_zarr(tmp_path / "p.zarr")
    r = run_cli("collect", "--env", "maze2d-medium", "--import", tmp_path / "p.zarr",
                "-o", tmp_path / "o.zarr")
    assert r.code == 2 and "not a D4RL maze2d file" in r.err


def test_d4rl_file_of_another_maze_is_refused(run_cli, tmp_path):
    path = tmp_path / "m.hdf5"
    d4rl_file(path, center=WALL_CELL_OBS)  # every position inside medium's corner wall
    r = run_cli("collect", "--env", "maze2d-medium", "--import", path, "-o", tmp_path / "o.zarr")
    assert r.code == 2 and "walls" in r.err and "--env" in r.err


def test_import_refuses_collection_flags_and_unknown_domain(run_cli, tmp_path):
    path = tmp_path / "m.hdf5"
    d4rl_file(path)
    r = run_cli("collect", "--env", "maze2d-medium", "--import", path, "--steps", "10",
                "-o", tmp_path / "o.zarr")
    assert r.code == 2 and "--steps" in r.err
    r = run_cli("collect", "--env", "quadruped-lab", "--import", path, "-o", tmp_path / "o.zarr")
    assert r.code == 2 and "no importer" in r.err


# -- Diffusion Policy PushT ---------------------------------------------------------------------
def test_dp_pusht_library_round_trip(tmp_path):
    src = dp_pusht_zarr(tmp_path / "pusht.zarr")
    arrays, attrs = import_dp_pusht(tmp_path / "pusht.zarr")
    state = src["data/state"].astype(np.float64)
    expect_obs = state.copy()
    expect_obs[:, 4] = np.mod(expect_obs[:, 4], 2 * math.pi)
    np.testing.assert_array_equal(arrays["data/obs"], expect_obs.astype(np.float32))
    np.testing.assert_array_equal(arrays["data/action"], src["data/action"])
    np.testing.assert_array_equal(arrays["meta/episode_ends"], [20, 45])
    sim = arrays["data/sim_state"]
    assert sim.shape == (45, 10) and sim.dtype == np.float64
    # PushTEnv's layout: agent x, y, vx, vy, block x, y, angle, vx, vy, angular velocity.
    np.testing.assert_array_equal(sim[:, [0, 1, 4, 5, 6]], state)
    np.testing.assert_array_equal(sim[:, [2, 3, 7, 8, 9]], 0.0)
    for k in ("data/img", "data/keypoint", "data/n_contacts"):
        np.testing.assert_array_equal(arrays[k], src[k])
    assert attrs["collector"]["source_format"] == "diffusion-policy-pusht-zarr"


def test_dp_pusht_sim_state_resets_the_env(tmp_path):
    from doppler_cli.envs.pusht import PushTEnv

    dp_pusht_zarr(tmp_path / "pusht.zarr", images=False)
    arrays, _ = import_dp_pusht(tmp_path / "pusht.zarr")
    env = PushTEnv()
    for t in (0, 7, 44):
        obs = env.set_sim_state(arrays["data/sim_state"][t])
        np.testing.assert_allclose(obs, arrays["data/obs"][t], rtol=0, atol=1e-4)


@pytest.mark.parametrize("zipped", [False, True])
def test_dp_pusht_cli_import(run_cli, tmp_path, zipped):
    src = dp_pusht_zarr(tmp_path / "pusht.zarr")
    source = tmp_path / "pusht.zarr"
    if zipped:
        zip_dir(source, tmp_path / "pusht.zarr.zip")
        source = tmp_path / "pusht.zarr.zip"
    out = tmp_path / "out.zarr.zip"
    r = run_cli("collect", "--env", "pusht", "--import", source, "-o", out)
    assert r.code == 0, r.err
    assert one_json(r)["episodes"] == 2
    with open_dataset(out) as ds:
        validate(ds)
        np.testing.assert_array_equal(ds["data/obs"][:, :4], src["data/state"][:, :4])
        np.testing.assert_array_equal(ds.episode_ends, src["meta/episode_ends"])
        assert ds.shape("data/img") == (45, 8, 8, 3)


@pytest.mark.parametrize("key", ["data/state", "data/action", "meta/episode_ends"])
def test_dp_pusht_missing_key(run_cli, tmp_path, key):
    path = tmp_path / "dp.zarr"
    dp_pusht_zarr(path, drop=(key,))
    r = run_cli("collect", "--env", "pusht", "--import", path, "-o", tmp_path / "o.zarr")
    assert r.code == 2 and r.out == ""
    assert r.err.strip() == (f"doppler: error: {path}: not a Diffusion Policy PushT zarr file: "
                             f"missing '{key}'")


def test_dp_pusht_bad_episode_ends(run_cli, tmp_path):
    path = tmp_path / "dp.zarr"
    dp_pusht_zarr(path)
    root = zarr.open_group(str(path), mode="r+")
    root["meta/episode_ends"][...] = [20, 44]
    r = run_cli("collect", "--env", "pusht", "--import", path, "-o", tmp_path / "o.zarr")
    assert r.code == 2 and "episode_ends" in r.err
    r = run_cli("collect", "--env", "pusht", "--import", tmp_path, "-o", tmp_path / "o.zarr")
    assert r.code == 2  # a directory that is not a zarr group


def test_import_never_overwrites_its_source(run_cli, tmp_path):
    path = tmp_path / "pusht.zarr"
    dp_pusht_zarr(path, images=False)
    before = sorted(p.name for p in path.rglob("*"))
    r = run_cli("collect", "--env", "pusht", "--import", path, "-o", path, "--force")
    assert r.code == 2 and "input" in r.err
    assert sorted(p.name for p in path.rglob("*")) == before


# -- Minari (a dataset `doppler export` did not write) -------------------------------------------
@pytest.mark.filterwarnings("ignore::UserWarning")  # Minari's advice on optional metadata
def test_foreign_minari_dataset_imports(run_cli, tmp_path, monkeypatch):
    minari = pytest.importorskip("minari")
    import gymnasium
    from minari.data_collector.episode_buffer import EpisodeBuffer

    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "root"))
    rng = np.random.default_rng(0)
    episodes, lengths = [], (7, 12)
    for k, n in enumerate(lengths):
        obs = np.concatenate([np.asarray(FREE_CELL) + rng.uniform(-0.05, 0.05, (n + 1, 2)),
                              rng.normal(0, 0.5, (n + 1, 2))], axis=1).astype(np.float32)
        episodes.append(EpisodeBuffer(
            id=k, observations=obs, actions=rng.uniform(-1, 1, (n, 2)).astype(np.float32),
            rewards=rng.uniform(size=n), terminations=np.zeros(n, bool),
            truncations=np.arange(n) == n - 1))
    box = gymnasium.spaces.Box(-np.inf, np.inf, (4,), np.float32)
    minari.create_dataset_from_buffers(
        "test/point-v1", episodes, observation_space=box,
        action_space=gymnasium.spaces.Box(-1, 1, (2,), np.float32), algorithm_name="random")
    out = tmp_path / "m.zarr"
    r = run_cli("collect", "--env", "maze2d-medium", "--import", "test/point-v1", "-o", out)
    assert r.code == 0, r.err
    with open_dataset(out) as ds:
        validate(ds)
        np.testing.assert_array_equal(ds.episode_ends, np.cumsum(lengths))
        obs = np.concatenate([e.observations[:-1] for e in episodes])
        np.testing.assert_array_equal(ds["data/obs"], obs)
        np.testing.assert_array_equal(ds["data/sim_state"], obs.astype(np.float64))
        np.testing.assert_array_equal(ds["data/reward"],
                                      np.concatenate([e.rewards for e in episodes])
                                      .astype(np.float32))
        assert ds.attrs["collector"]["source_format"] == "minari"
    # The same dataset by folder; a folder that is no Minari dataset is refused.
    folder = tmp_path / "root" / "test" / "point-v1"
    r = run_cli("collect", "--env", "maze2d-medium", "--import", folder, "-o", tmp_path / "f.zarr")
    assert r.code == 0, r.err
    r = run_cli("collect", "--env", "pusht", "--import", folder, "-o", tmp_path / "p.zarr")
    assert r.code == 2 and "sim_state" in r.err
