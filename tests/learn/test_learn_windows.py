"""k-step windows stay inside episodes."""

from __future__ import annotations

import numpy as np
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from doppler_cli.learn.windows import WindowSampler, transitions, window_starts


@settings(max_examples=60, deadline=None)
@given(lengths=st.lists(st.integers(1, 40), min_size=1, max_size=12), horizon=st.integers(1, 16))
def test_windows_never_cross_episode_boundaries(lengths, horizon):
    ends = np.cumsum(lengths)
    starts = window_starts(ends, horizon)
    episode = np.searchsorted(ends, np.arange(ends[-1]), side="right")  # episode of each row
    assert len(starts) == sum(max(0, n - horizon + 1) for n in lengths)
    assert np.all(np.diff(starts) > 0)
    if len(starts):
        assert np.all(episode[starts] == episode[starts + horizon - 1])


def test_short_episodes_give_no_windows():
    assert window_starts(np.array([3, 5, 10]), 5).tolist() == [5]
    assert window_starts(np.array([3, 5]), 6).size == 0


def test_sampler_gathers_the_rows():
    obs = np.arange(40, dtype=np.float32).reshape(20, 2)
    act = -np.arange(20, dtype=np.float32).reshape(20, 1)
    data = torch.as_tensor(transitions(obs, act))
    assert data.shape == (20, 3) and data[4].tolist() == [-4.0, 8.0, 9.0]
    starts = window_starts(np.array([7, 20]), 4)
    sampler = WindowSampler(data, starts, 4)
    which = torch.tensor([0, 3, len(starts) - 1])
    got = sampler.gather(which)
    for k, w in enumerate(which.tolist()):
        s = int(starts[w])
        assert torch.equal(got[k], data[s:s + 4])
    batch = sampler.batch(64, torch.Generator().manual_seed(0))
    assert batch.shape == (64, 4, 3)
