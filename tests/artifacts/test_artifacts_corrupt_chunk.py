"""A damaged zarr chunk is a one-line input error (exit 2), never a crash of the blosc decoder.

The stages run in a subprocess, so a segfault (exit -11 / 139) fails the test instead of
killing pytest.
"""

from __future__ import annotations

import os
import subprocess
import sys
import zipfile

import numpy as np
import pytest

from doppler_cli.artifacts import open_dataset, write_dataset
from doppler_cli.artifacts.zarr_store import check_blosc_header
from doppler_cli.errors import InputError

T = 4000


def _arrays() -> dict[str, np.ndarray]:
    # Smooth signals compress well, so a chunk's blosc blocks are really compressed.
    t = np.linspace(0.0, 40.0, T)
    obs = np.stack([np.sin(t), np.cos(t), np.sin(2 * t), np.cos(3 * t)], axis=1)
    return {
        "data/obs": obs.astype(np.float32) + 2.0,
        "data/action": np.round(obs[:, :2], 2).astype(np.float32),
        "data/sim_state": obs.astype(np.float64),
        "meta/episode_ends": np.array([T // 2, T], np.int64),
    }


def _write(path) -> None:
    write_dataset(path, _arrays(), {"env_id": "maze2d-medium", "provenance": {"stage": "test"}},
                  chunk_rows=1000)


def _truncate_half(path) -> None:
    size = os.path.getsize(path)
    with open(path, "r+b") as f:
        f.truncate(size // 2)


def _doppler(*args, cwd) -> subprocess.CompletedProcess:
    code = "import sys; from doppler_cli.cli import main; sys.exit(main(sys.argv[1:]))"
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    return subprocess.run([sys.executable, "-c", code, *map(str, args)], cwd=cwd, env=env,
                          capture_output=True, text=True, timeout=300)


@pytest.mark.parametrize("stage", ["label", "train-diffusion", "diff"])
def test_a_chunk_truncated_to_half_is_exit_2_with_one_line(tmp_path, stage):
    good, bad = tmp_path / "good.zarr", tmp_path / "bad.zarr"
    _write(good)
    _write(bad)
    chunk = bad / "data" / "obs" / "1.0"
    assert chunk.is_file()  # a real chunk file of the real layout
    _truncate_half(chunk)
    args = {
        "label": ["label", bad],
        "train-diffusion": ["train-diffusion", bad, "-o", tmp_path / "run" / "d.pt",
                            "--preset", "tiny", "--steps", 2, "--threads", 1],
        "diff": ["diff", good, bad],
    }[stage]
    r = _doppler(*args, cwd=tmp_path)
    assert r.returncode == 2, (r.returncode, r.stderr[-2000:])
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1, r.stderr
    assert lines[0].startswith("doppler: error: ")
    assert str(bad) in lines[0] and "data/obs" in lines[0] and "data/obs/1.0" in lines[0]
    assert not (tmp_path / "run" / "d.pt").exists()


def test_a_damaged_chunk_inside_a_zip_is_refused(tmp_path):
    src, bad = tmp_path / "a.zarr.zip", tmp_path / "b.zarr.zip"
    _write(src)
    # Rewrite the archive with one member cut in half (fresh CRCs: only blosc's sizes tell).
    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(bad, "w") as zout:
        for info in zin.infolist():
            data = zin.read(info)
            if info.filename == "data/action/2.0":
                data = data[: len(data) // 2]
            zout.writestr(info, data)
    with open_dataset(bad) as ds:
        np.testing.assert_array_equal(ds["data/obs"], _arrays()["data/obs"])
        with pytest.raises(InputError, match=r"array data/action: damaged chunk file "
                                             r"data/action/2\.0"):
            ds["data/action"]


def test_intact_datasets_read_back_exactly(tmp_path):
    for name in ("a.zarr", "a.zarr.zip"):
        _write(tmp_path / name)
        with open_dataset(tmp_path / name) as ds:
            for key, want in _arrays().items():
                np.testing.assert_array_equal(ds[key], want)


def _header(nbytes: int, cbytes: int) -> bytes:
    # Blosc 1 header: version, versionlz, flags, typesize, then nbytes, blocksize, cbytes.
    return bytes([2, 1, 1, 4]) + nbytes.to_bytes(4, "little") + (0).to_bytes(4, "little") \
        + cbytes.to_bytes(4, "little")


def test_blosc_header_check_by_definition():
    assert check_blosc_header(_header(4000, 100), 100, 4000) is None
    assert check_blosc_header(_header(4000, 100), 100, None) is None
    assert "says 100" in check_blosc_header(_header(4000, 100), 50, 4000)
    assert "says 100" in check_blosc_header(_header(4000, 100), 101, 4000)  # trailing bytes
    assert "uncompressed" in check_blosc_header(_header(3000, 100), 100, 4000)
    assert "shorter than a blosc header" in check_blosc_header(b"\x02\x01", 2, 4000)
