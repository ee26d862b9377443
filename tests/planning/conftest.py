"""Fixtures for the planner tests: one torch thread, and an empty model set for the scripted
proposers of planning_stubs.py."""

from __future__ import annotations

import pytest

from doppler_cli.planning.methods import Models


@pytest.fixture
def no_models() -> Models:
    return Models(loaded={}, device="cpu")
