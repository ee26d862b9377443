"""`doppler label`: labels against an independent recomputation, idempotence, custom regions,
refusals (bad regions, damaged datasets) that write nothing."""

from __future__ import annotations

import json
import os

import numpy as np
import pytest

from doppler_cli.artifacts import open_dataset, validate, write_dataset

# The region geometry of DESIGN §5.3 (Maze2d) and §5.4 (PushT), written out here (not read
# from the code) so the labels are checked against an independent source. Maze2d: squares
# (centre, half-width); PushT: circles.
MAZE_MEDIUM = [((1.95, 1.15), 0.25), ((2.65, 3.15), 0.25), ((1.95, 4.45), 0.25),
               ((3.45, 1.95), 0.25), ((4.15, 3.65), 0.25), ((3.65, 4.45), 0.25)]
MAZE_LARGE = [((3, 2), 0.5), ((2, 4), 0.5), ((2, 6), 0.5), ((6, 6), 0.5), ((5, 7), 0.5),
              ((5, 9), 0.5)]
PUSHT = [((260, 255), 20), ((305, 200), 25), ((280, 330), 30), ((160, 320), 25)]


def squares(xy, regions):
    xy = np.asarray(xy, np.float64)
    return np.stack([(np.abs(xy[:, 0] - cx) <= h) & (np.abs(xy[:, 1] - cy) <= h)
                     for (cx, cy), h in regions], axis=1).astype(np.uint8)


def discs(xy, regions):
    xy = np.asarray(xy, np.float64)
    return np.stack([(xy[:, 0] - cx) ** 2 + (xy[:, 1] - cy) ** 2 <= r * r
                     for (cx, cy), r in regions], axis=1).astype(np.uint8)


def near_regions(rng, regions, n, spread):
    """Positions scattered around (and inside) each region, plus near-boundary points."""
    pts = []
    for (cx, cy), size in regions:
        pts.append(np.array([cx, cy]) + rng.uniform(-spread * size, spread * size, (n, 2)))
        for dx, dy in ((size - 1e-3 * size, 0), (size + 1e-3 * size, 0), (0, -size + 1e-3 * size)):
            pts.append(np.array([[cx + dx, cy + dy]]))
    return np.concatenate(pts)


def make_dataset(path, xy, *, obs_dim, env_id="maze2d-medium", **attrs):
    t = len(xy)
    obs = np.zeros((t, obs_dim), np.float32)
    obs[:, :2] = xy
    arrays = {
        "data/obs": obs,
        "data/action": np.zeros((t, 2), np.float32),
        "data/sim_state": obs.astype(np.float64),
        "meta/episode_ends": np.array([t // 2, t], np.int64),
    }
    meta = {"env_id": env_id, **attrs} if env_id else dict(attrs)
    meta.setdefault("provenance", {"stage": "test"})
    write_dataset(path, arrays, meta)
    return obs


def one_json(result) -> dict:
    lines = result.out.splitlines()
    assert len(lines) == 1, result.out
    return json.loads(lines[0])


def snapshot(path):
    """Bytes of every file under ``path`` (a file or a directory)."""
    if os.path.isdir(path):
        return {p: open(os.path.join(d, p), "rb").read() for d, _, fs in os.walk(path)
                for p in fs}
    return open(path, "rb").read()


@pytest.mark.parametrize("suffix", [".zarr", ".zarr.zip", ".h5"])
def test_maze2d_labels_match_independent_geometry(run_cli, tmp_path, suffix):
    rng = np.random.default_rng(0)
    xy = near_regions(rng, MAZE_MEDIUM, 40, 2.0)
    path = tmp_path / f"m{suffix}"
    obs = make_dataset(path, xy, obs_dim=4)
    r = run_cli("label", path)
    assert r.code == 0, r.err
    s = one_json(r)
    expect = squares(obs[:, :2], MAZE_MEDIUM)
    assert expect.sum(0).min() > 0  # every region has positives in this test
    with open_dataset(path) as ds:
        validate(ds)
        np.testing.assert_array_equal(ds["data/labels"], expect)
        assert ds["data/labels"].dtype == np.uint8
        assert ds.attrs["propositions"] == [f"p{k}" for k in range(6)]
        regions = ds.attrs["regions"]["regions"]
        assert [r["center"] for r in regions] == [list(c) for c, _ in MAZE_MEDIUM]
        assert ds.attrs["provenance"]["previous"]["stage"] == "test"  # the maker's is kept
    assert s["propositions"] == [f"p{k}" for k in range(6)]
    assert s["unchanged"] is False
    for k, name in enumerate(s["propositions"]):
        assert s["fraction"][name] == pytest.approx(expect[:, k].mean())


def test_collected_pusht_labels_match_independent_geometry(run_cli, tmp_path):
    path = tmp_path / "p.zarr"
    assert run_cli("collect", "--env", "pusht", "--steps", "600", "--seed", "4",
                   "-o", path).code == 0
    assert run_cli("label", path).code == 0
    with open_dataset(path) as ds:
        expect = discs(ds["data/obs"][:, :2], PUSHT)
        np.testing.assert_array_equal(ds["data/labels"], expect)
        assert ds.attrs["propositions"] == ["p0", "p1", "p2", "p3"]


def test_env_override_uses_that_envs_regions(run_cli, tmp_path):
    rng = np.random.default_rng(1)
    path = tmp_path / "m.h5"
    obs = make_dataset(path, near_regions(rng, MAZE_LARGE, 30, 1.5), obs_dim=4)
    r = run_cli("label", path, "--env", "maze2d-large")
    assert r.code == 0, r.err
    assert one_json(r)["regions_from"] == "maze2d-large"
    with open_dataset(path) as ds:
        np.testing.assert_array_equal(ds["data/labels"], squares(obs[:, :2], MAZE_LARGE))
    r = run_cli("label", path, "--env", "maze9")
    assert r.code == 2 and "maze2d-medium" in r.err


def test_second_run_is_a_no_op_and_force_recomputes(run_cli, tmp_path):
    rng = np.random.default_rng(2)
    path = tmp_path / "m.zarr.zip"
    make_dataset(path, near_regions(rng, MAZE_MEDIUM, 10, 2.0), obs_dim=4)
    first = one_json(run_cli("label", path))
    before = snapshot(path)
    r = run_cli("label", path)
    assert r.code == 0
    again = one_json(r)
    assert again["unchanged"] is True
    assert again["fraction"] == first["fraction"] and again["content_hash"] == first["content_hash"]
    assert snapshot(path) == before  # not even rewritten
    r = run_cli("label", path, "--force")
    assert r.code == 0
    forced = one_json(r)
    assert forced["unchanged"] is False
    assert forced["content_hash"] == first["content_hash"]  # same labels, same content
    with open_dataset(path) as ds:
        validate(ds)
        prov = ds.attrs["provenance"]
        assert prov["config"]["force"] is True
        assert prov["previous"]["config"]["force"] is False  # the first label run's


def test_custom_regions_file(run_cli, tmp_path):
    rng = np.random.default_rng(3)
    spec = {"regions": [
        {"name": "kitchen", "kind": "box", "center": [1.0, 1.0], "half": [0.5, 0.25]},
        {"name": "door", "kind": "circle", "center": [3.0, 3.0], "radius": 0.4},
    ]}
    regions = tmp_path / "rooms.json"
    regions.write_text(json.dumps(spec))
    path = tmp_path / "m.zarr"
    xy = rng.uniform(0, 4, size=(400, 2))
    obs = make_dataset(path, xy, obs_dim=4)
    r = run_cli("label", path, "--regions", regions)
    assert r.code == 0, r.err
    s = one_json(r)
    assert s["propositions"] == ["kitchen", "door"]
    xyd = obs[:, :2].astype(np.float64)
    kitchen = (np.abs(xyd[:, 0] - 1.0) <= 0.5) & (np.abs(xyd[:, 1] - 1.0) <= 0.25)
    door = (xyd[:, 0] - 3.0) ** 2 + (xyd[:, 1] - 3.0) ** 2 <= 0.16
    with open_dataset(path) as ds:
        np.testing.assert_array_equal(ds["data/labels"], np.stack([kitchen, door], 1))
        assert ds.attrs["propositions"] == ["kitchen", "door"]
        inputs = ds.attrs["provenance"]["inputs"]
        assert inputs[0]["path"] == str(regions)
    # Labels from other regions are not silently replaced ...
    before = snapshot(path)
    r = run_cli("label", path)
    assert r.code == 2 and "--force" in r.err
    assert snapshot(path) == before
    # ... but are with --force.
    r = run_cli("label", path, "--force")
    assert r.code == 0 and one_json(r)["propositions"] == [f"p{k}" for k in range(6)]
    r = run_cli("label", path, "--regions", regions, "--env", "pusht")
    assert r.code == 2


@pytest.mark.parametrize(("spec", "reason"), [
    ({"regions": [{"name": "a", "center": [0, 0], "half": [1, 1]},
                  {"name": "b", "center": [1.5, 0], "radius": 1.0}]}, "overlap"),
    ({"regions": [{"name": "a", "center": [0, 0], "radius": 1}], "colour": "red"},
     "unknown field"),
    ({"regions": [{"name": "a", "center": [0, 0], "radius": 1, "weight": 2}]},
     "unknown field"),
    ({"regions": [{"name": "a", "center": [0, 0], "radius": -1}]}, "radius"),
])
def test_bad_regions_refused_with_reason(run_cli, tmp_path, spec, reason):
    path = tmp_path / "m.zarr"
    make_dataset(path, np.zeros((10, 2)), obs_dim=4)
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps(spec))
    before = snapshot(path)
    r = run_cli("label", path, "--regions", bad)
    assert r.code == 2 and r.out == ""
    assert reason in r.err and str(bad) in r.err
    assert len(r.err.strip().splitlines()) == 1
    assert snapshot(path) == before


def test_hand_edited_dataset_refused(run_cli, tmp_path):
    import zarr

    path = tmp_path / "m.zarr"
    make_dataset(path, np.ones((20, 2)), obs_dim=4)
    arr = zarr.open_group(str(path), mode="r+")["data/obs"]
    arr[3, 0] = 42.0  # edited behind the stored content hash's back
    before = snapshot(path)
    r = run_cli("label", path)
    assert r.code == 2 and r.out == ""
    assert "content_hash" in r.err
    assert snapshot(path) == before
    assert sorted(os.listdir(tmp_path)) == ["m.zarr"]  # no temporaries left


@pytest.mark.parametrize("suffix", [".zarr.zip", ".h5"])
def test_truncated_dataset_refused(run_cli, tmp_path, suffix):
    path = tmp_path / f"m{suffix}"
    make_dataset(path, np.ones((200, 2)), obs_dim=4)
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    before = snapshot(path)
    r = run_cli("label", path)
    assert r.code == 2 and r.out == ""
    assert str(path) in r.err
    assert snapshot(path) == before
    assert sorted(os.listdir(tmp_path)) == [path.name]


def test_dataset_without_env_needs_env_or_regions(run_cli, tmp_path):
    path = tmp_path / "m.zarr"
    make_dataset(path, np.zeros((10, 2)), obs_dim=4, env_id=None)
    r = run_cli("label", path)
    assert r.code == 2 and "--env" in r.err
    assert run_cli("label", path, "--env", "maze2d-medium").code == 0


def test_missing_and_non_dataset_paths(run_cli, tmp_path):
    r = run_cli("label", tmp_path / "nope.zarr")
    assert r.code == 2 and "no such file" in r.err
    (tmp_path / "notes.txt").write_text("hi")
    r = run_cli("label", tmp_path / "notes.txt")
    assert r.code == 2
    r = run_cli("label", tmp_path)  # a directory without parts
    assert r.code == 2 and "part" in r.err


def test_library_summary(tmp_path):
    from doppler_cli.envs.labeling import label_dataset
    from doppler_cli.envs.regions import RegionSpec

    path = tmp_path / "m.zarr"
    make_dataset(path, np.array([[0.0, 0.0]] * 3 + [[5.0, 5.0]]), obs_dim=4)
    spec = RegionSpec.from_dict({"regions": [{"name": "o", "center": [0, 0], "radius": 1}]})
    s = label_dataset(path, spec)
    assert s["fraction"] == {"o": 0.75} and s["any"] == 0.75 and s["steps"] == 4
    assert label_dataset(path, spec)["unchanged"] is True
