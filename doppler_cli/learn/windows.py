"""k-step windows drawn from within episodes: the training samples of the option model.

A window of ``horizon`` = k+1 steps starting at row ``i`` is ``[action_t, obs_t]`` for
t = i .. i+k; it must end inside the episode that holds ``i`` (windows never straddle the cut
between two episodes, whose states do not follow each other). Episodes shorter than the
horizon contribute no window.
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
        return self.data[rows]

    def batch(self, batch_size: int, generator: torch.Generator) -> Tensor:
        """A uniform random batch (B, H, D)."""
        return self.gather(self.indices(batch_size, generator))
