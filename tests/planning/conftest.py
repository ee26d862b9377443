"""Fixtures for the planner tests: one torch thread, and an empty model set for the scripted
proposers of planning_stubs.py."""

from __future__ import annotations

import pytest
import torch

from doppler_cli.planning.methods import Models


@pytest.fixture(autouse=True)
def one_thread():
    old = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(old)


@pytest.fixture
def no_models() -> Models:
    return Models(loaded={}, device="cpu")
