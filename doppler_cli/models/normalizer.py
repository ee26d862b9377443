"""Limits normalizer (Diffuser's ``LimitsNormalizer``): per-dimension min/max -> [-1, 1].

Fitted on the training data and saved with the model, so sampling and the critic see the
same units the diffusion model was trained in. The x0 prediction is clipped to [-1, 1], so
the normalizer also bounds what the model can generate to the data's box.
"""

from __future__ import annotations

import numpy as np
import torch
from torch import Tensor, nn


class LimitsNormalizer(nn.Module):
    """x -> 2 (x - min) / (max - min) - 1 per dimension (the last axis).

    Constant dimensions (max == min) get a range of 2 centred on the value, so they map to 0
    and back exactly instead of dividing by zero.
    """

    mins: Tensor
    maxs: Tensor

    def __init__(self, mins: Tensor | np.ndarray, maxs: Tensor | np.ndarray) -> None:
        super().__init__()
        lo = torch.as_tensor(np.asarray(mins, dtype=np.float32))
        hi = torch.as_tensor(np.asarray(maxs, dtype=np.float32))
        if lo.shape != hi.shape or lo.ndim != 1:
            raise ValueError(f"mins/maxs must be equal-length vectors, got {lo.shape}, {hi.shape}")
        if not (torch.isfinite(lo).all() and torch.isfinite(hi).all()):
            raise ValueError("normalizer limits must be finite (NaN or inf in the data?)")
        if (hi < lo).any():
            raise ValueError("normalizer maxs must be >= mins")
        flat = hi == lo
        lo = torch.where(flat, lo - 1.0, lo)
        hi = torch.where(flat, hi + 1.0, hi)
        self.register_buffer("mins", lo)
        self.register_buffer("maxs", hi)

    @classmethod
    def fit(cls, data: np.ndarray | Tensor) -> LimitsNormalizer:
        """Limits of ``data`` (N, D) (any leading shape; the last axis is the dimension)."""
        arr = np.asarray(data, dtype=np.float64).reshape(-1, np.shape(data)[-1])
        if arr.shape[0] == 0:
            raise ValueError("cannot fit a normalizer on no data")
        return cls(arr.min(axis=0), arr.max(axis=0))

    @property
    def dim(self) -> int:
        return int(self.mins.shape[0])

    def normalize(self, x: Tensor) -> Tensor:
        """Data units -> [-1, 1] (for data inside the fitted limits)."""
        return (x - self.mins) / (self.maxs - self.mins) * 2.0 - 1.0

    def unnormalize(self, y: Tensor) -> Tensor:
        """[-1, 1] -> data units."""
        return (y + 1.0) * 0.5 * (self.maxs - self.mins) + self.mins

    def to_state(self) -> dict[str, Tensor]:
        """``{"mins", "maxs"}`` (after the constant-dimension widening), for checkpoints."""
        return {"mins": self.mins.detach().cpu().clone(), "maxs": self.maxs.detach().cpu().clone()}

    @classmethod
    def from_state(cls, state: dict[str, Tensor]) -> LimitsNormalizer:
        """Inverse of :meth:`to_state`."""
        return cls(state["mins"].float(), state["maxs"].float())
