"""Shared fixture of the command tests: one tiny Maze2d run folder trained through the CLI,
built once per session because `plan`, `rollout` and `merge` tests all need real models."""

from __future__ import annotations

import pytest

from doppler_cli.cli import main

ENV = "maze2d-medium"


def _cli(*args) -> int:
    return main([str(a) for a in args])


@pytest.fixture(scope="session")
def tiny_run(tmp_path_factory):
    """A tiny run folder (diffusion.pt, critic.pt) from 2,000 collected steps, and a task file of
    2 training tasks on lines 1 and 3 (line 2 a comment, so task ids show file line numbers).
    Tests write their own outputs elsewhere and leave these files as they are."""
    import torch

    old = torch.get_num_threads()
    torch.set_num_threads(1)
    d = tmp_path_factory.mktemp("tiny")
    tasks = d / "tasks-train.txt"
    tasks.write_text("~p2 U (p5 & (~p3 U p0))\n# a comment\n~p2 U p3\n", encoding="utf-8")
    try:
        assert _cli("collect", "--env", ENV, "--steps", 2000, "--seed", 0, "-o",
                    d / "data.zarr") == 0
        assert _cli("label", d / "data.zarr") == 0
        assert _cli("closure", tasks, "--env", ENV, "-o", d / "closure.json") == 0
        assert _cli("train-diffusion", d / "data.zarr", "-o", d / "run" / "diffusion.pt",
                    "--preset", "tiny", "--steps", 20, "--threads", 1) == 0
        assert _cli("train-critic", d / "data.zarr", "--diffusion", d / "run" / "diffusion.pt",
                    "--closure", d / "closure.json", "-o", d / "run" / "critic.pt", "--preset",
                    "tiny", "--steps", 10, "--threads", 1, "--eval-pairs", 0) == 0
    finally:
        torch.set_num_threads(old)
    return {"dir": d, "run": d / "run", "tasks": tasks, "env": ENV}
