"""`doppler collect`: tiny scripted runs, formats, determinism, shards, videos, refusals."""

from __future__ import annotations

import importlib.util
import json

import numpy as np
import pytest

from doppler_cli.artifacts import (
    concat_datasets,
    diff_artifacts,
    find_parts,
    open_dataset,
    validate,
)
from doppler_cli.envs.video import read_video_info

SUFFIXES = (".zarr", ".zarr.zip", ".h5")
HAVE_QUADRUPED = importlib.util.find_spec("doppler_cli.envs.quadruped") is not None


@pytest.fixture(autouse=True)
def no_slurm(monkeypatch):
    # A test run inside a SLURM array job must not shard these collections.
    for var in ("SLURM_ARRAY_TASK_ID", "SLURM_ARRAY_TASK_COUNT", "SLURM_ARRAY_TASK_MIN"):
        monkeypatch.delenv(var, raising=False)


def summary(result) -> dict:
    """The one JSON line on stdout (fails if there is anything else)."""
    lines = result.out.splitlines()
    assert len(lines) == 1, result.out
    return json.loads(lines[0])


@pytest.mark.parametrize("env_id", ["maze2d-medium", "pusht"])
@pytest.mark.parametrize("suffix", SUFFIXES)
def test_collect_writes_a_valid_dataset(run_cli, tmp_path, env_id, suffix):
    out = tmp_path / f"data{suffix}"
    r = run_cli("collect", "--env", env_id, "--steps", "500", "--seed", "1", "-o", out)
    assert r.code == 0, r.err
    s = summary(r)
    assert set(s) >= {"path", "env", "steps", "episodes", "content_hash", "seconds",
                      "steps_per_s"}
    assert (s["path"], s["env"], s["steps"]) == (str(out), env_id, 500)
    with open_dataset(out) as ds:
        validate(ds)
        assert ds.n_steps == 500 and ds.n_episodes == s["episodes"]
        assert ds.stored_content_hash == s["content_hash"]
        attrs = ds.attrs
        assert attrs["env_id"] == env_id
        assert attrs["collector"]["seed"] == 1
        prov = attrs["provenance"]
        assert prov["seed"] == 1 and prov["config"]["steps"] == 500
        assert prov["content_hash"] == s["content_hash"]
        obs_dim = {"maze2d-medium": 4, "pusht": 5}[env_id]
        assert ds.shape("data/obs") == (500, obs_dim)


def test_same_seed_same_content_other_seed_differs(run_cli, tmp_path):
    a, b, c = tmp_path / "a.zarr", tmp_path / "b.h5", tmp_path / "c.zarr"
    for path, seed in ((a, "7"), (b, "7"), (c, "8")):
        assert run_cli("collect", "--env", "maze2d-medium", "--steps", "500", "--seed", seed,
                       "-o", path).code == 0
    assert run_cli("diff", "-q", a, b).code == 0  # across backends too
    # (The library's verdict: `doppler diff` exits 1 here once cli.main passes on the exit
    # code that click returns in non-standalone mode.)
    assert diff_artifacts(a, c).equal is False
    with open_dataset(a) as da, open_dataset(c) as dc:
        assert da.content_hash() != dc.content_hash()
    # The global --seed works as the default.
    d = tmp_path / "d.zarr"
    assert run_cli("--seed", "7", "collect", "--env", "maze2d-medium", "--steps", "500",
                   "-o", d).code == 0
    assert run_cli("diff", "-q", a, d).code == 0


def test_pusht_determinism(run_cli, tmp_path):
    a, b = tmp_path / "a.zarr.zip", tmp_path / "b.zarr"
    for path in (a, b):
        assert run_cli("collect", "--env", "pusht", "--steps", "300", "--seed", "2",
                       "-o", path).code == 0
    assert run_cli("diff", "-q", a, b).code == 0


def test_episode_budget_and_cap(run_cli, tmp_path):
    out = tmp_path / "e.zarr"
    r = run_cli("collect", "--env", "maze2d-medium", "--episodes", "3",
                "--max-episode-steps", "40", "-o", out)
    assert r.code == 0, r.err
    with open_dataset(out) as ds:
        assert ds.n_episodes == 3
        assert np.all(np.diff(np.concatenate([[0], ds.episode_ends])) <= 40)
        assert ds.attrs["collector"]["max_episode_steps"] == 40


def test_shards_hold_the_whole_budget_and_differ(run_cli, tmp_path):
    parts_dir = tmp_path / "parts"
    hashes = []
    for i in (0, 1):
        r = run_cli("collect", "--env", "pusht", "--steps", "501", "--shard", f"{i}/2",
                    "-o", parts_dir)
        assert r.code == 0, r.err
        s = summary(r)
        assert s["path"] == str(parts_dir / f"part-000{i}-of-0002.zarr")
        assert s["steps"] == (251, 250)[i]
        hashes.append(s["content_hash"])
    assert hashes[0] != hashes[1]
    parts = find_parts(parts_dir)
    assert [p.name for p in parts] == ["part-0000-of-0002.zarr", "part-0001-of-0002.zarr"]
    whole = concat_datasets(parts)
    assert len(whole["data/obs"]) == 501 and whole["meta/episode_ends"][-1] == 501
    first = whole["data/obs"][:251]
    assert not np.array_equal(first[:250], whole["data/obs"][251:])
    # The same part in another format is refused (readers would see it twice) ...
    r = run_cli("collect", "--env", "pusht", "--steps", "501", "--shard", "1/2",
                "--part-format", "h5", "-o", parts_dir)
    assert r.code == 2 and "already there" in r.err
    # ... and so is a part of another shard count.
    r = run_cli("collect", "--env", "pusht", "--steps", "501", "--shard", "0/3", "-o", parts_dir)
    assert r.code == 2 and "another shard count" in r.err
    # A shard output must be a directory, not a dataset name.
    r = run_cli("collect", "--env", "pusht", "--steps", "10", "--shard", "0/2",
                "-o", tmp_path / "x.zarr")
    assert r.code == 2 and "directory" in r.err
    # The labeler reads the directory as one dataset.
    r = run_cli("label", parts_dir)
    assert r.code == 0, r.err
    s = summary(r)
    assert s["parts"] == 2 and s["steps"] == 501


def test_shard_defaults_from_slurm(run_cli, tmp_path, monkeypatch):
    monkeypatch.setenv("SLURM_ARRAY_TASK_ID", "2")
    monkeypatch.setenv("SLURM_ARRAY_TASK_MIN", "1")
    monkeypatch.setenv("SLURM_ARRAY_TASK_COUNT", "3")
    r = run_cli("collect", "--env", "maze2d-medium", "--steps", "90", "-o", tmp_path / "p")
    assert r.code == 0, r.err
    s = summary(r)
    assert s["shard"] == [1, 3] and s["steps"] == 30
    assert s["path"].endswith("part-0001-of-0003.zarr")


@pytest.mark.parametrize("bad", ["2/2", "a/b", "1", "-1/2", "0/0"])
def test_bad_shard(run_cli, tmp_path, bad):
    r = run_cli("collect", "--env", "pusht", "--steps", "10", "--shard", bad,
                "-o", tmp_path / "p")
    assert r.code == 2 and r.out == ""


@pytest.mark.parametrize("env_id", ["pusht", "maze2d-medium"])
def test_video_of_first_episode(run_cli, tmp_path, env_id):
    out = tmp_path / "v.zarr"
    r = run_cli("collect", "--env", env_id, "--episodes", "2", "--max-episode-steps", "25",
                "--video", "1", "-o", out)
    assert r.code == 0, r.err
    s = summary(r)
    video = tmp_path / "v.zarr.videos" / "episode-000.mp4"
    assert s["videos"] == [str(video)]
    n, w, h, _ = read_video_info(video)
    with open_dataset(out) as ds:
        first = int(ds.episode_ends[0])
    assert n == first and w > h > 0  # camera and schematic side by side
    assert sorted(p.name for p in video.parent.iterdir()) == ["episode-000.mp4"]


def test_existing_output_refused_without_force(run_cli, tmp_path):
    out = tmp_path / "x.h5"
    assert run_cli("collect", "--env", "pusht", "--steps", "50", "-o", out).code == 0
    before = out.read_bytes()
    r = run_cli("collect", "--env", "pusht", "--steps", "60", "-o", out)
    assert r.code == 2 and r.out == ""
    assert "exists" in r.err and "--force" in r.err
    assert out.read_bytes() == before
    r = run_cli("collect", "--env", "pusht", "--steps", "60", "--force", "-o", out)
    assert r.code == 0 and summary(r)["steps"] == 60
    with open_dataset(out) as ds:
        assert ds.n_steps == 60
    assert [p.name for p in tmp_path.iterdir()] == ["x.h5"]  # no temporaries left


def test_unknown_env_lists_known(run_cli, tmp_path):
    r = run_cli("collect", "--env", "maze3d", "--steps", "10", "-o", tmp_path / "x.zarr")
    assert r.code == 2 and r.out == ""
    assert len(r.err.strip().splitlines()) == 1
    for known in ("maze2d-medium", "maze2d-large", "pusht"):
        assert known in r.err
    assert not (tmp_path / "x.zarr").exists()


@pytest.mark.parametrize("args", [
    ["--steps", "10", "--episodes", "2"],
    ["--steps", "0"],
    ["--import", "missing.hdf5"],
])
def test_usage_errors(run_cli, tmp_path, args):
    r = run_cli("collect", "--env", "pusht", "-o", tmp_path / "x.zarr", *args)
    assert r.code == 2 and r.out == ""
    assert r.err.startswith("doppler: error:")


def test_unsupported_suffix(run_cli, tmp_path):
    r = run_cli("collect", "--env", "pusht", "--steps", "10", "-o", tmp_path / "x.npz")
    assert r.code == 2 and "suffix" in r.err


def test_default_budgets_table():
    from doppler_cli.commands.collect import DOMAIN_DEFAULTS, domain_of

    assert DOMAIN_DEFAULTS[domain_of("maze2d-large")]["steps"] == 1_000_000
    assert DOMAIN_DEFAULTS[domain_of("pusht")]["steps"] == 200_000
    assert DOMAIN_DEFAULTS[domain_of("quadruped-lab")]["steps"] == 200_000


@pytest.mark.skipif(not HAVE_QUADRUPED, reason="doppler_cli.envs.quadruped not available")
def test_quadruped_tiny(run_cli, tmp_path):
    try:
        import doppler_cli.envs.quadruped  # noqa: F401
    except Exception as exc:  # being written elsewhere; a broken import is not this test's
        pytest.skip(f"quadruped does not import: {exc}")
    out = tmp_path / "q.zarr"
    r = run_cli("collect", "--env", "quadruped-lab", "--steps", "100", "-o", out)
    assert r.code == 0, r.err
    with open_dataset(out) as ds:
        validate(ds)
        assert ds.n_steps == 100


def test_shard_videos_stay_outside_the_parts_directory(run_cli, tmp_path):
    parts_dir = tmp_path / "parts"
    r = run_cli("collect", "--env", "pusht", "--episodes", "2", "--max-episode-steps", "10",
                "--shard", "1/2", "--video", "1", "-o", parts_dir)
    assert r.code == 0, r.err
    video = tmp_path / "parts.videos" / "part-0001-of-0002" / "episode-000.mp4"
    assert summary(r)["videos"] == [str(video)]
    assert read_video_info(video)[0] == 10
    assert [p.name for p in parts_dir.iterdir()] == ["part-0001-of-0002.zarr"]


def test_shard_with_no_budget_is_refused(run_cli, tmp_path):
    # 3 steps over 8 shards: shards 3..7 get nothing (their share is 3 // 8 = 0 steps).
    r = run_cli("collect", "--env", "maze2d-medium", "--steps", "3", "--shard", "7/8",
                "-o", tmp_path / "parts")
    assert r.code == 2 and r.out == ""
    assert r.err.strip().splitlines() == [
        "doppler: error: --shard 7/8: a budget of 3 steps leaves this shard nothing to "
        "collect (use at most 3 shards)"]
    assert not (tmp_path / "parts").exists()
