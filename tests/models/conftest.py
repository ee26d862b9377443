"""Fixtures for the model tests: one thread (fast and deterministic on the shared 2-core
machines), a small Maze2d dataset and a tiny model trained on it once per session."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from doppler_cli.envs.collect import collect


@pytest.fixture(scope="session")
def maze_arrays():
    """(arrays, attrs) of 3,000 Maze2d-medium steps."""
    c = collect("maze2d-medium", steps=3000, seed=0)
    return c.arrays, c.attrs


@pytest.fixture(scope="session")
def trained_tiny(tmp_path_factory, maze_arrays):
    """A tiny-preset model trained 150 steps on 16-step windows: (checkpoint path, data)."""
    from doppler_cli.learn.train_diffusion import TrainingData, resolve_config, train

    old = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        arrays, attrs = maze_arrays
        data = TrainingData.from_arrays(arrays, attrs, where="maze.zarr", content_hash="x")
        cfg = resolve_config("tiny", {"steps": 150, "horizon": 16, "batch_size": 64})
        out = tmp_path_factory.mktemp("tiny") / "diffusion.pt"
        train(data, cfg, out, seed=0, show_progress=False)
    finally:
        torch.set_num_threads(old)
    return out, data


def _starts_of(data, n: int, horizon: int, seed: int = 0) -> torch.Tensor:
    from doppler_cli.learn.windows import window_starts

    s = window_starts(data.episode_ends, horizon)
    pick = np.random.default_rng(seed).choice(len(s), size=n, replace=False)
    return torch.as_tensor(data.obs[s[pick]])


@pytest.fixture
def starts_of():
    """``starts_of(data, n, horizon, seed=0)``: n random window-start obs (data units)."""
    return _starts_of
