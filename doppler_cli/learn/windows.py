"""k-step windows drawn from within episodes: the training samples of the option model.

A window of ``horizon`` = k+1 steps starting at row ``i`` is ``[action_t, obs_t]`` for
t = i .. i+k; it must end inside the episode that holds ``i`` (windows never straddle the cut
between two episodes, whose states do not follow each other, unless the caller merged them
with :func:`merge_episodes`). Episodes shorter than the horizon contribute no window.

Long-horizon plan models (Diffuser / LTLDoG, H = 256-512) need windows longer than most
episodes: the Maze2d collector cuts an episode at each goal but starts the next where the last
one ended (D4RL's continuous stream). :func:`merge_episodes` joins such physically continuous
neighbours into one stretch (``train-diffusion --cross-episodes``), and
:func:`continuous_boundaries` is the physical check that a cut is not a reset: the jump across
it is no larger than what one step moves inside an episode.
"""

from __future__ import annotations

import numpy as np
import torch
from torch import Tensor


def transitions(obs: np.ndarray, action: np.ndarray) -> np.ndarray:
    """(T, act_dim + obs_dim) float32 rows ``[action_t, obs_t]`` (Diffuser's layout)."""
    if len(obs) != len(action):
        raise ValueError(f"obs has {len(obs)} rows, action {len(action)}")
    return np.concatenate([np.asarray(action, np.float32), np.asarray(obs, np.float32)], axis=1)


def window_starts(episode_ends: np.ndarray, horizon: int) -> np.ndarray:
    """Every start row of a ``horizon``-step window inside one episode, (N,) int64 ascending."""
    ends = np.asarray(episode_ends, dtype=np.int64)
    if horizon < 1:
        raise ValueError("horizon must be >= 1")
    starts = np.concatenate([[0], ends[:-1]])
    pieces = [np.arange(s, e - horizon + 1, dtype=np.int64)
              for s, e in zip(starts, ends, strict=True) if e - s >= horizon]
    return np.concatenate(pieces) if pieces else np.zeros(0, dtype=np.int64)


def masked_window_starts(episode_ends: np.ndarray, mask: np.ndarray, horizon: int
                         ) -> np.ndarray:
    """:func:`window_starts` of the episodes whose ``mask`` (E,) is true (e.g. the training
    or the held-out episodes of a split)."""
    starts = window_starts(episode_ends, horizon)
    ep = np.searchsorted(episode_ends, starts, side="right")
    return starts[mask[ep]]


def merge_episodes(episode_ends: np.ndarray, continues: np.ndarray) -> np.ndarray:
    """The ends of the stretches of consecutive episodes that follow each other physically.

    ``continues`` (E-1,) bool: episode e+1 starts where episode e ended (the cut between them
    is only a bookkeeping one). Windows cut at the returned ends (:func:`window_starts`) may
    span those cuts and never the others.
    """
    ends = np.asarray(episode_ends, dtype=np.int64)
    cont = np.asarray(continues, dtype=bool).reshape(-1)
    if len(cont) != max(len(ends) - 1, 0):
        raise ValueError(f"continues needs {max(len(ends) - 1, 0)} values (one per cut), "
                         f"got {len(cont)}")
    if len(ends) == 0:
        return ends
    keep = np.concatenate([~cont, [True]])  # an episode's end stays a cut unless it continues
    return ends[keep]


def continuous_boundaries(positions: np.ndarray, episode_ends: np.ndarray,
                          slack: float = 1.5) -> np.ndarray:
    """(E-1,) bool: whether the position jump across each cut between episodes is at most
    ``slack`` times the largest one-step move inside an episode (a reset to a fresh start
    jumps across the scene; a chained episode moves one ordinary step)."""
    pos = np.asarray(positions, dtype=np.float64)
    ends = np.asarray(episode_ends, dtype=np.int64)
    if len(ends) < 2:
        return np.zeros(0, dtype=bool)
    step = np.linalg.norm(np.diff(pos, axis=0), axis=1)  # step[t]: row t -> t+1
    cut = np.zeros(len(step), dtype=bool)
    cut[ends[:-1] - 1] = True
    inside = step[~cut]
    if inside.size == 0:
        return np.zeros(len(ends) - 1, dtype=bool)
    return step[ends[:-1] - 1] <= slack * float(inside.max())


class WindowSampler:
    """Uniform random windows of a transition array held as one tensor (on any device).

    ``data`` (T, D) (normalized already, typically); ``starts`` from :func:`window_starts`.
    :meth:`batch` gathers (B, H, D) with one index tensor, so a batch costs one ``index``.
    """

    def __init__(self, data: Tensor, starts: np.ndarray, horizon: int) -> None:
        if len(starts) == 0:
            raise ValueError("no windows")
        self.data = data
        self.horizon = horizon
        self.starts = torch.as_tensor(starts, dtype=torch.long, device=data.device)
        self._offsets = torch.arange(horizon, device=data.device)

    def __len__(self) -> int:
        return int(self.starts.shape[0])

    def indices(self, batch_size: int, generator: torch.Generator) -> Tensor:
        """(B,) window numbers drawn uniformly with replacement (CPU generator)."""
        return torch.randint(len(self), (batch_size,), generator=generator)

    def gather(self, which: Tensor) -> Tensor:
        """(B,) window numbers -> (B, H, D) windows."""
        rows = self.starts[which.to(self.starts.device)][:, None] + self._offsets
        # index_select of the flat rows: the same copy as ``data[rows]``, without advanced
        # indexing's general path (several times slower on a CPU for a batch of windows).
        return self.data.index_select(0, rows.reshape(-1)).view(*rows.shape, -1)

    def batch(self, batch_size: int, generator: torch.Generator) -> Tensor:
        """A uniform random batch (B, H, D)."""
        return self.gather(self.indices(batch_size, generator))
