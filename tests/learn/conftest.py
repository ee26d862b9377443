"""Fixtures for the training tests: one thread and small Maze2d datasets on disk."""

from __future__ import annotations

import pytest

from doppler_cli.artifacts import write_dataset
from doppler_cli.envs.collect import collect


@pytest.fixture(scope="session")
def maze_collected():
    return collect("maze2d-medium", steps=2000, seed=0)


@pytest.fixture(scope="session")
def maze_zarr(tmp_path_factory, maze_collected):
    """A 2,000-step Maze2d-medium dataset (.zarr)."""
    path = tmp_path_factory.mktemp("data") / "maze.zarr"
    write_dataset(path, maze_collected.arrays, maze_collected.attrs)
    return path
