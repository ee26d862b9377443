"""`doppler train-diffusion`: artifacts, determinism, resume, signals, DDP, bad input."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch

from doppler_cli.artifacts import part_name, write_dataset
from doppler_cli.models import load_diffusion

TINY = ("--preset", "tiny", "--device", "cpu", "--threads", "1")
REPO = Path(__file__).resolve().parents[2]


def _metrics(path: Path) -> list[dict]:
    lines = [json.loads(x) for x in path.read_text().splitlines()]
    assert "provenance" in lines[0]
    return lines[1:]


def _one_json_line(out: str) -> dict:
    lines = out.strip().splitlines()
    assert len(lines) == 1, out
    return json.loads(lines[0])


def _one_error_line(err: str) -> str:
    lines = [x for x in err.strip().splitlines() if x.strip()]
    assert len(lines) == 1 and lines[0].startswith("doppler: error: "), err
    return lines[0]


def test_train_writes_checkpoint_metrics_state_and_preview(run_cli, maze_zarr, tmp_path):
    out = tmp_path / "run" / "diffusion.pt"
    r = run_cli("train-diffusion", maze_zarr, "-o", out, *TINY, "--steps", "30",
                "--log-every", "5", "--preview", "4")
    assert r.code == 0, r.err
    summary = _one_json_line(r.out)
    assert summary["steps"] == 30 and summary["env_id"] == "maze2d-medium"
    assert summary["world_size"] == 1 and summary["windows_per_s"] > 0
    for name in ("diffusion.pt", "diffusion.train.pt", "diffusion.metrics.jsonl",
                 "diffusion.preview.png"):
        assert (out.parent / name).is_file(), name
    recs = _metrics(out.parent / "diffusion.metrics.jsonl")
    assert [r["step"] for r in recs] == [5, 10, 15, 20, 25, 30]
    assert all(np.isfinite(r["loss"]) and r["windows_per_s"] > 0 for r in recs)
    loaded = load_diffusion(out, env_id="maze2d-medium", obs_dim=4, act_dim=2)
    assert loaded.content_hash == summary["content_hash"]
    assert loaded.model.config.horizon == 8 and loaded.training["steps"] == 30
    state = torch.load(out.parent / "diffusion.train.pt", weights_only=True)
    assert state["step"] == 30 and set(state) >= {"model", "ema", "optimizer", "rng"}
    png = cv2.imread(str(out.parent / "diffusion.preview.png"))
    assert png is not None and png.shape[1] > png.shape[0] > 100
    # Refuses to overwrite, and says how to go on.
    again = run_cli("train-diffusion", maze_zarr, "-o", out, *TINY, "--steps", "30")
    assert again.code == 2 and "exists" in _one_error_line(again.err)


def test_same_seed_same_bytes(run_cli, maze_zarr, tmp_path):
    hashes = []
    for name, seed in (("a", 3), ("b", 3), ("c", 4)):
        r = run_cli("train-diffusion", maze_zarr, "-o", tmp_path / name / "d.pt", *TINY,
                    "--steps", "8", "--seed", str(seed))
        assert r.code == 0, r.err
        hashes.append(_one_json_line(r.out)["content_hash"])
    assert hashes[0] == hashes[1] != hashes[2]


def test_resume_continues_the_same_loss_curve(run_cli, maze_zarr, tmp_path):
    common = (*TINY, "--log-every", "1", "--checkpoint-every", "4", "--seed", "1")
    straight = tmp_path / "straight" / "d.pt"
    r = run_cli("train-diffusion", maze_zarr, "-o", straight, *common, "--steps", "16")
    assert r.code == 0, r.err
    split = tmp_path / "split" / "d.pt"
    r1 = run_cli("train-diffusion", maze_zarr, "-o", split, *common, "--steps", "8")
    assert r1.code == 0, r1.err
    r2 = run_cli("train-diffusion", maze_zarr, "-o", split, *common, "--steps", "16", "--resume",
                 "--force")
    assert r2.code == 0, r2.err
    a = _metrics(straight.with_name("d.metrics.jsonl"))
    b = _metrics(split.with_name("d.metrics.jsonl"))
    assert [x["step"] for x in b] == list(range(1, 17))
    assert [x["loss"] for x in a] == [x["loss"] for x in b]
    assert _one_json_line(r.out)["content_hash"] == _one_json_line(r2.out)["content_hash"]
    # Settings other than the step budget may not change on resume.
    bad = run_cli("train-diffusion", maze_zarr, "-o", split, *common, "--steps", "20",
                  "--resume", "--force", "--lr", "0.01")
    assert bad.code == 2 and "cannot resume with different settings" in _one_error_line(bad.err)


def test_resume_refuses_another_env_or_obs_size(run_cli, maze_zarr, maze_collected, tmp_path):
    out = tmp_path / "run" / "d.pt"
    assert run_cli("train-diffusion", maze_zarr, "-o", out, *TINY, "--steps", "4").code == 0
    other = tmp_path / "large.zarr"
    write_dataset(other, maze_collected.arrays, {**maze_collected.attrs, "env_id": "maze2d-large"})
    r = run_cli("train-diffusion", other, "-o", out, *TINY, "--steps", "8", "--resume", "--force")
    assert r.code == 2 and "training state is for env 'maze2d-medium'" in _one_error_line(r.err)
    arrays = dict(maze_collected.arrays)
    arrays["data/obs"] = np.concatenate([arrays["data/obs"], arrays["data/obs"][:, :1]], 1)
    wide = tmp_path / "wide.zarr"
    write_dataset(wide, arrays, maze_collected.attrs)
    r = run_cli("train-diffusion", wide, "-o", out, *TINY, "--steps", "8", "--resume", "--force")
    assert r.code == 2 and "obs/act dims 4/2" in _one_error_line(r.err)


def test_shard_parts_directory(run_cli, maze_collected, tmp_path):
    arrays = maze_collected.arrays
    ends = arrays["meta/episode_ends"]
    cut = int(ends[len(ends) // 2])
    parts = tmp_path / "parts"
    for k, (lo, hi) in enumerate(((0, cut), (cut, int(ends[-1])))):
        piece = {n: a[lo:hi] for n, a in arrays.items() if n.startswith("data/")}
        piece["meta/episode_ends"] = ends[(ends > lo) & (ends <= hi)] - lo
        write_dataset(parts / part_name(k, 2), piece, maze_collected.attrs)
    r = run_cli("train-diffusion", parts, "-o", tmp_path / "d.pt", *TINY, "--steps", "3")
    assert r.code == 0, r.err
    assert _one_json_line(r.out)["steps"] == 3


def test_bad_input_is_one_line_exit_2(run_cli, maze_zarr, maze_collected, tmp_path):
    out = tmp_path / "d.pt"
    cases = [
        ((tmp_path / "missing.zarr", "-o", out, *TINY), "no such file"),
        ((maze_zarr, "-o", out, *TINY, "--horizon", "4096"), "no episode has 4096 steps"),
        ((maze_zarr, "-o", out, *TINY, "--horizon", "7"), "multiple of 2"),
        ((maze_zarr, "-o", out, *TINY, "--mults", "1,x"), "--mults"),
        ((maze_zarr, "-o", out, *TINY, "--dim", "12"), "multiple of 8"),
        ((maze_zarr, "-o", out, *TINY, "--steps", "0"), "--steps must be >= 1"),
    ]
    h5 = tmp_path / "maze.h5"
    write_dataset(h5, maze_collected.arrays, maze_collected.attrs)
    cases.append(((h5, "-o", h5, *TINY), "is also an input"))
    no_env = tmp_path / "noenv.zarr"
    write_dataset(no_env, maze_collected.arrays, {})
    cases.append(((no_env, "-o", out, *TINY), "no env_id"))
    for args, message in cases:
        r = run_cli("train-diffusion", *args)
        assert r.code == 2, (args, r.err)
        assert message in _one_error_line(r.err), (message, r.err)
        assert r.out == ""
    assert not out.exists()


def test_nan_loss_stops_and_keeps_the_last_good_state(run_cli, maze_zarr, tmp_path):
    out = tmp_path / "d.pt"
    r = run_cli("train-diffusion", maze_zarr, "-o", out, *TINY, "--steps", "50",
                "--lr", "1e30", "--checkpoint-every", "1")
    assert r.code == 1
    line = _one_error_line(r.err)
    assert "loss is" in line and "last good training state" in line
    assert not out.exists()
    state = torch.load(tmp_path / "d.train.pt", weights_only=True)
    assert 1 <= state["step"] < 50 and np.isfinite(state["last_loss"])


def _env() -> dict[str, str]:
    return {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONPATH": str(REPO)}


def test_sigterm_saves_state_and_resume_matches_a_straight_run(run_cli, maze_zarr, tmp_path):
    out = tmp_path / "sig" / "d.pt"
    cmd = [sys.executable, "-m", "doppler_cli.cli", "train-diffusion", str(maze_zarr), "-o",
           str(out), *TINY, "--steps", "1000000", "--log-every", "1"]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env=_env(), cwd=REPO)
    metrics = out.with_name("d.metrics.jsonl")
    deadline = time.monotonic() + 90
    while time.monotonic() < deadline and proc.poll() is None:
        if metrics.exists() and len(metrics.read_text().splitlines()) >= 3:
            break
        time.sleep(0.1)
    proc.send_signal(signal.SIGTERM)
    stdout, stderr = proc.communicate(timeout=60)
    assert proc.returncode == 128 + signal.SIGTERM, stderr
    assert "SIGTERM at step" in _one_error_line(stderr) and "--resume" in stderr
    assert stdout == "" and not out.exists()
    step = torch.load(out.with_name("d.train.pt"), weights_only=True)["step"]
    assert step >= 2
    r = run_cli("train-diffusion", maze_zarr, "-o", out, *TINY, "--steps", str(step + 3),
                "--log-every", "1", "--resume")
    assert r.code == 0, r.err
    straight = tmp_path / "straight" / "d.pt"
    s = run_cli("train-diffusion", maze_zarr, "-o", straight, *TINY, "--steps", str(step + 3),
                "--log-every", "1")
    assert s.code == 0, s.err
    assert _one_json_line(r.out)["content_hash"] == _one_json_line(s.out)["content_hash"]


def _torchrun() -> str | None:
    exe = Path(sys.executable).with_name("torchrun")
    return str(exe) if exe.exists() else None


@pytest.mark.skipif(_torchrun() is None, reason="torchrun is not installed")
def test_torchrun_two_processes_gloo(maze_zarr, tmp_path):
    out = tmp_path / "ddp" / "d.pt"
    cmd = [_torchrun(), "--standalone", "--nproc_per_node", "2", "-m", "doppler_cli.cli",
           "train-diffusion", str(maze_zarr), "-o", str(out), "--preset", "tiny",
           "--device", "cpu", "--steps", "6", "--batch-size", "16", "--log-every", "2"]
    r = subprocess.run(cmd, capture_output=True, text=True, env=_env(), cwd=REPO, timeout=120)
    assert r.returncode == 0, r.stderr[-3000:]
    summary = _one_json_line(r.stdout)  # rank 0 alone prints
    assert summary["world_size"] == 2 and summary["steps"] == 6
    loaded = load_diffusion(out)
    assert loaded.training["world_size"] == 2
    assert [x["step"] for x in _metrics(out.with_name("d.metrics.jsonl"))] == [2, 4, 6]
