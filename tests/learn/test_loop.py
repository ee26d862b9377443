"""The training frame's run control (``learn.loop``): --resume never replaces a finished
model, and a failed write names the file and the reason and leaves no metrics behind."""

from __future__ import annotations

import errno
import json

import pytest

from doppler_cli.errors import WorkError
from doppler_cli.learn import loop
from doppler_cli.learn.data import load_training_data
from doppler_cli.learn.diffusion_config import resolve_config
from doppler_cli.learn.train_diffusion import train

TINY = ("--preset", "tiny", "--device", "cpu", "--threads", "1")


def _error_line(err: str) -> str:
    lines = [ln for ln in err.strip().splitlines() if ln.strip()]
    assert len(lines) == 1, err
    return lines[0]


def test_resume_without_a_state_never_replaces_a_finished_model(run_cli, maze_zarr, tmp_path):
    out = tmp_path / "run" / "d.pt"
    assert run_cli("train-diffusion", maze_zarr, "-o", out, *TINY, "--steps", "6").code == 0
    before = out.read_bytes()
    metrics = out.with_name("d.metrics.jsonl").read_bytes()
    out.with_name("d.train.pt").unlink()
    r = run_cli("train-diffusion", maze_zarr, "-o", out, *TINY, "--steps", "2", "--resume")
    assert r.code == 2 and r.out == ""
    line = _error_line(r.err)
    assert str(out) in line and "no training state" in line and "--force" in line
    assert out.read_bytes() == before
    assert out.with_name("d.metrics.jsonl").read_bytes() == metrics
    # --force is the way to train a new model over it
    r = run_cli("train-diffusion", maze_zarr, "-o", out, *TINY, "--steps", "2", "--resume",
                "--force")
    assert r.code == 0, r.err
    assert json.loads(r.out.strip().splitlines()[-1])["steps"] == 2


def test_resume_with_the_state_refuses_more_steps_unless_forced(run_cli, maze_zarr, tmp_path):
    out = tmp_path / "run" / "d.pt"
    common = (*TINY, "--checkpoint-every", "2")
    assert run_cli("train-diffusion", maze_zarr, "-o", out, *common, "--steps", "4").code == 0
    before = out.read_bytes()
    r = run_cli("train-diffusion", maze_zarr, "-o", out, *common, "--steps", "8", "--resume")
    assert r.code == 2
    line = _error_line(r.err)
    assert "that run is finished" in line and "--force" in line and str(out) in line
    assert out.read_bytes() == before
    r = run_cli("train-diffusion", maze_zarr, "-o", out, *common, "--steps", "8", "--resume",
                "--force")
    assert r.code == 0, r.err
    assert "resuming" in r.err and "at step 4" in r.err  # continued from the state
    assert json.loads(r.out.strip().splitlines()[-1])["steps"] == 8


def _no_space(*args, **kwargs):
    raise OSError(errno.ENOSPC, "No space left on device")


@pytest.mark.parametrize("steps,what", [(4, "checkpoint"), (40, "training state")])
def test_a_failed_write_names_the_file_and_leaves_no_metrics(monkeypatch, maze_zarr, tmp_path,
                                                             steps, what):
    """ENOSPC on the state (a 40-step run saves one at step 10) or the checkpoint (a 4-step
    run's first write of the model, after its final state): one error naming the file and
    the reason; a run with no state to continue from leaves no metrics."""
    out = tmp_path / "run" / "d.pt"
    config = resolve_config("tiny", {"steps": steps, "checkpoint_every": 10})
    data = load_training_data(maze_zarr)
    if what == "checkpoint":
        import doppler_cli.learn.train_diffusion as td

        monkeypatch.setattr(td, "save_diffusion", _no_space)
        target = out
    else:
        monkeypatch.setattr(loop, "save_torch_atomic", _no_space)
        target = out.with_name("d.train.pt")
    with pytest.raises(WorkError) as err:
        train(data, config, out, show_progress=False)
    assert err.value.exit_code == 1
    assert str(target) in str(err.value) and "No space left on device" in str(err.value)
    assert not out.exists()
    metrics = out.with_name("d.metrics.jsonl")
    # the checkpoint case saved its final state first: the run can be finished by --resume
    assert metrics.exists() == (what == "checkpoint")
