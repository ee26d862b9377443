"""`doppler export` -> `doppler collect --import`: each format gives back the same dataset,
and bad input is a one-line error with exit 2 and nothing written."""

from __future__ import annotations

import json

import pytest

from doppler_cli.artifacts import diff_artifacts

OUTPUTS = {"d4rl": "out.hdf5", "dp-zarr": "out.zarr.zip", "minari": "minari"}


@pytest.fixture(autouse=True)
def local_minari(tmp_path, monkeypatch):
    """Minari's local datasets path in the test's folder (nothing is ever downloaded)."""
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "minari"))
    for var in ("SLURM_ARRAY_TASK_ID", "SLURM_ARRAY_TASK_COUNT", "SLURM_ARRAY_TASK_MIN"):
        monkeypatch.delenv(var, raising=False)


def one_json(result) -> dict:
    lines = result.out.splitlines()
    assert len(lines) == 1, result.out
    return json.loads(lines[0])


def collect(run_cli, env_id, path, *, label=False):
    r = run_cli("collect", "--env", env_id, "--steps", "90", "--max-episode-steps", "40",
                "-o", path)
    assert r.code == 0, r.err
    if label:
        assert run_cli("label", path).code == 0


@pytest.mark.parametrize("fmt", list(OUTPUTS))
@pytest.mark.parametrize("env_id", ["maze2d-medium", "pusht"])
def test_round_trip_is_diff_equal(run_cli, tmp_path, fmt, env_id):
    if fmt == "minari":
        pytest.importorskip("minari")
    src = tmp_path / "data.zarr"
    collect(run_cli, env_id, src, label=env_id == "maze2d-medium")
    r = run_cli("export", src, "-o", tmp_path / OUTPUTS[fmt], "--format", fmt)
    assert r.code == 0, r.err
    s = one_json(r)
    assert (s["format"], s["env"], s["steps"]) == (fmt, env_id, 90)
    exported = s["path"]
    if fmt == "minari":
        assert s["dataset_id"] == f"doppler/{env_id}-data-v0"
        assert exported == str(tmp_path / "minari" / s["dataset_id"])
    back = tmp_path / "back.zarr"
    r = run_cli("collect", "--env", env_id, "--import", exported, "-o", back)
    assert r.code == 0, r.err
    result = diff_artifacts(src, back)
    assert result.equal, "\n".join(result.lines)
    if fmt == "minari":  # a dataset id under MINARI_DATASETS_PATH imports the same
        r = run_cli("collect", "--env", env_id, "--import", s["dataset_id"], "-o",
                    tmp_path / "by-id.zarr")
        assert r.code == 0, r.err
        assert diff_artifacts(src, tmp_path / "by-id.zarr").equal


def test_bad_input_is_exit_2_with_one_line(run_cli, tmp_path):
    src = tmp_path / "data.zarr"
    collect(run_cli, "maze2d-medium", src)
    junk = tmp_path / "junk.h5"
    junk.write_bytes(b"not a dataset")
    cases = [
        (["export", src, "-o", tmp_path / "x.h5", "--format", "parquet"], "--format"),
        (["export", junk, "-o", tmp_path / "x.h5", "--format", "d4rl"], "junk.h5"),
        (["export", tmp_path / "none.zarr", "-o", tmp_path / "x.h5", "--format", "d4rl"],
         "none.zarr"),
        (["export", src, "-o", tmp_path / "x.zarr", "--format", "d4rl"], ".hdf5"),
        (["export", src, "-o", tmp_path / "x.h5", "--format", "dp-zarr"], ".zarr"),
        (["export", src, "-o", tmp_path / "m", "--format", "minari", "--dataset-id", "bad id"],
         "--dataset-id"),
        (["export", src, "-o", src, "--format", "dp-zarr", "--force"], "input"),
        (["collect", "--env", "pusht", "--import", "doppler/none-v0", "-o", tmp_path / "y.zarr"],
         "Minari"),
    ]
    for args, needle in cases:
        r = run_cli(*args)
        assert r.code == 2 and r.out == "", (args, r.err)
        assert len(r.err.strip().splitlines()) == 1 and needle in r.err, (args, r.err)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["data.zarr", "junk.h5"]


def test_existing_output_needs_force(run_cli, tmp_path):
    src = tmp_path / "data.zarr"
    collect(run_cli, "maze2d-medium", src)
    out = tmp_path / "out.hdf5"
    assert run_cli("export", src, "-o", out, "--format", "d4rl").code == 0
    before = out.read_bytes()
    r = run_cli("export", src, "-o", out, "--format", "d4rl")
    assert r.code == 2 and "--force" in r.err
    assert out.read_bytes() == before
    assert run_cli("export", src, "-o", out, "--format", "d4rl", "--force").code == 0


def test_import_checks_the_env_it_was_exported_from(run_cli, tmp_path):
    src = tmp_path / "data.zarr"
    collect(run_cli, "maze2d-medium", src)
    assert run_cli("export", src, "-o", tmp_path / "out.hdf5", "--format", "d4rl").code == 0
    r = run_cli("collect", "--env", "maze2d-large", "--import", tmp_path / "out.hdf5",
                "-o", tmp_path / "b.zarr")
    assert r.code == 2 and "exported from maze2d-medium" in r.err
    assert not (tmp_path / "b.zarr").exists()
