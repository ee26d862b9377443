"""What the CLI tests of the trainers on labelled data (train-critic, train-regressor) share:
their maze inputs, the one-line refusal check and the SIGTERM-then-resume check."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from doppler_cli.artifacts import write_dataset
from doppler_cli.ltl import build_closure

# The trainer's argv for output file OUT with extra flags: f(d, out, *extra).
ArgsFn = Callable[..., list[str]]


def labelled_maze(d: Path, tasks: list[str], steps: int = 3000) -> dict[str, np.ndarray]:
    """Write ``d/maze.zarr`` (maze2d-medium, labelled), ``d/unlabeled.zarr`` (the same data
    unlabelled), ``d/closure.json`` (the closure of ``tasks``) and ``d/other.json`` (a closure
    over other propositions); returns the labelled arrays."""
    from doppler_cli.envs.collect import collect
    from doppler_cli.envs.registry import make

    col = collect("maze2d-medium", steps=steps, seed=0)
    env = make("maze2d-medium")
    spec = env.region_spec
    env.close()
    arrays = dict(col.arrays)
    write_dataset(d / "unlabeled.zarr", arrays, col.attrs)
    arrays["data/labels"] = spec.label(arrays["data/obs"])
    write_dataset(d / "maze.zarr", arrays, {**col.attrs, "propositions": spec.propositions,
                                            "regions": spec.to_dict()})
    closure = build_closure(tasks, spec.propositions)
    (d / "closure.json").write_text(json.dumps(closure.to_json_dict()))
    other = build_closure(["~a U b"], ["a", "b"])
    (d / "other.json").write_text(json.dumps(other.to_json_dict()))
    return arrays


def tiny_args(command: str, d: Path, out: str, model: tuple[str, str], *extra: str
              ) -> list[str]:
    """argv of a 12-step tiny run of ``command`` on ``d``'s maze and closure, writing
    ``d/out``; ``model`` is the flag and file name of the diffusion checkpoint it reads.
    Metrics every 4 steps, a state at step 8, one CPU thread."""
    flag, name = model
    return [command, str(d / "maze.zarr"), flag, str(d / name), "--closure",
            str(d / "closure.json"), "-o", str(d / out), "--preset", "tiny", "--steps", "12",
            "--log-every", "4", "--checkpoint-every", "8", "--device", "cpu", "--threads", "1",
            *extra]


def assert_one_line_error(res: Any, message: str, where: str | None = None) -> None:
    """Exit 2 with one stderr line that holds ``message`` (and the path ``where``)."""
    assert res.code == 2, res.err
    err = res.err.strip()
    assert len(err.splitlines()) == 1 and message in err, err
    if where is not None:
        assert where in err, err


def sigterm_then_resume(d: Path, args: ArgsFn, run_cli: Callable[..., Any]) -> None:
    """SIGTERM a long run once it has logged a few records: exit 128 + SIGTERM with the state
    saved and no output; then --resume two steps further finishes there."""
    argv = args(d, "sig.pt", "--steps", "100000", "--checkpoint-every", "100000",
                "--log-every", "1")
    code = "import sys; from doppler_cli.cli import main; sys.exit(main(sys.argv[1:]))"
    proc = subprocess.Popen([sys.executable, "-c", code, *argv], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    metrics = d / "sig.metrics.jsonl"
    deadline = time.time() + 60
    while time.time() < deadline and (not metrics.exists()
                                      or len(metrics.read_text().splitlines()) < 3):
        time.sleep(0.2)
    proc.send_signal(signal.SIGTERM)
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == 128 + signal.SIGTERM, err
    assert "SIGTERM at step" in err and out == ""
    assert (d / "sig.train.pt").exists() and not (d / "sig.pt").exists()
    step = int(err.split("SIGTERM at step ")[1].split(":")[0])
    res = run_cli(*args(d, "sig.pt", "--steps", str(step + 2), "--resume"))
    assert res.code == 0, res.err
    assert json.loads(res.out.strip().splitlines()[-1])["steps"] == step + 2
