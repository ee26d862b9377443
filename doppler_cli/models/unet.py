"""Temporal U-Net over trajectories (Diffuser's ``TemporalUnet``, DESIGN §6.1).

The network maps a noisy trajectory in *channels layout* ``(B, D, H)`` (D = act_dim + obs_dim
channels, H = horizon steps) and a diffusion step to a trajectory of the same shape (here: the
x0 prediction). Architecture as Diffuser builds it: residual temporal blocks of two
Conv1d(kernel 5) -> GroupNorm(8) -> Mish, the time embedding added after the first conv of each
block, Conv1d(3, stride 2) downsampling and ConvTranspose1d(4, stride 2) upsampling with skip
connections, a final Conv1dBlock and a 1x1 conv back to D channels. No attention (Diffuser's
maze2d configuration runs without it).

Sampling evaluates the same net 16 times at 16 fixed diffusion steps, and every block's time
bias ``Linear(Mish(time_mlp(t)))`` depends on the step alone, so :meth:`TemporalUnet.time_features`
computes them once for all steps and :meth:`TemporalUnet.forward` accepts them precomputed:
that removes ~15 small ops per denoiser call, which is what one decision's latency is made of.
For the same reason the blocks call ``torch.nn.functional`` on their submodules' parameters
instead of calling the submodules: the same kernels with the same arguments (so the same
floats), without ``nn.Module.__call__``'s dispatch around each of the ~100 small ops.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch
import torch.nn.functional as F
from torch import Tensor, nn

N_GROUPS = 8


def sinusoidal_embedding(t: Tensor, dim: int) -> Tensor:
    """Transformer-style sinusoidal embedding (B,) -> (B, dim) of diffusion steps."""
    half = dim // 2
    scale = math.log(10000) / (half - 1)
    freqs = torch.exp(torch.arange(half, device=t.device, dtype=torch.float32) * -scale)
    args = t.float()[:, None] * freqs[None, :]
    return torch.cat((args.sin(), args.cos()), dim=-1)


class Conv1dBlock(nn.Module):
    """Conv1d -> GroupNorm -> Mish."""

    def __init__(self, c_in: int, c_out: int, kernel_size: int, n_groups: int = N_GROUPS) -> None:
        super().__init__()
        self.conv = nn.Conv1d(c_in, c_out, kernel_size, padding=kernel_size // 2)
        self.norm = nn.GroupNorm(n_groups, c_out)

    def forward(self, x: Tensor) -> Tensor:
        c, g = self.conv, self.norm
        y = F.conv1d(x, c.weight, c.bias, c.stride, c.padding, c.dilation, c.groups)
        return F.mish(F.group_norm(y, g.num_groups, g.weight, g.bias, g.eps))


class ResidualTemporalBlock(nn.Module):
    """Two Conv1dBlocks with the time bias added between them, plus a residual path."""

    def __init__(self, c_in: int, c_out: int, time_dim: int, kernel_size: int) -> None:
        super().__init__()
        self.block1 = Conv1dBlock(c_in, c_out, kernel_size)
        self.block2 = Conv1dBlock(c_out, c_out, kernel_size)
        self.time_linear = nn.Linear(time_dim, c_out)
        self.residual = nn.Conv1d(c_in, c_out, 1) if c_in != c_out else nn.Identity()

    def time_bias(self, t_emb: Tensor) -> Tensor:
        """(S, time_dim) -> (S, c_out, 1): the block's additive time term (Mish, Linear)."""
        return self.time_linear(F.mish(t_emb)).unsqueeze(-1)

    def forward(self, x: Tensor, bias: Tensor) -> Tensor:
        out = self.block2.forward(self.block1.forward(x) + bias)
        res = self.residual
        if isinstance(res, nn.Conv1d):
            return out + F.conv1d(x, res.weight, res.bias)
        return out + x


class TemporalUnet(nn.Module):
    """Diffuser's temporal U-Net; see the module docstring.

    ``transition_dim`` = D channels; ``dim`` the base width; ``dim_mults`` the width per level
    (the horizon halves at every level but the last, so it must be divisible by
    ``2 ** (len(dim_mults) - 1)``).
    """

    def __init__(
        self,
        transition_dim: int,
        dim: int = 32,
        dim_mults: Sequence[int] = (1, 4, 8),
        kernel_size: int = 5,
    ) -> None:
        super().__init__()
        if dim % N_GROUPS or dim < 4:
            raise ValueError(f"dim must be a multiple of {N_GROUPS} (GroupNorm groups), got {dim}")
        self.transition_dim = transition_dim
        self.dim = dim
        self.dim_mults = tuple(int(m) for m in dim_mults)
        dims = [transition_dim, *(dim * m for m in self.dim_mults)]
        in_out = list(zip(dims[:-1], dims[1:], strict=True))
        n_levels = len(in_out)
        self.time_mlp = nn.Sequential(nn.Linear(dim, dim * 4), nn.Mish(), nn.Linear(dim * 4, dim))

        self.downs = nn.ModuleList()
        for level, (c_in, c_out) in enumerate(in_out):
            last = level == n_levels - 1
            self.downs.append(nn.ModuleList([
                ResidualTemporalBlock(c_in, c_out, dim, kernel_size),
                ResidualTemporalBlock(c_out, c_out, dim, kernel_size),
                nn.Conv1d(c_out, c_out, 3, stride=2, padding=1) if not last else nn.Identity(),
            ]))
        mid = dims[-1]
        self.mid1 = ResidualTemporalBlock(mid, mid, dim, kernel_size)
        self.mid2 = ResidualTemporalBlock(mid, mid, dim, kernel_size)
        self.ups = nn.ModuleList()
        for c_in, c_out in reversed(in_out[1:]):
            self.ups.append(nn.ModuleList([
                ResidualTemporalBlock(c_out * 2, c_in, dim, kernel_size),
                ResidualTemporalBlock(c_in, c_in, dim, kernel_size),
                nn.ConvTranspose1d(c_in, c_in, 4, stride=2, padding=1),
            ]))
        self.final_block = Conv1dBlock(dim, dim, kernel_size)
        self.final_conv = nn.Conv1d(dim, transition_dim, 1)
        # Blocks in forward order: time_features returns one bias per block in this order.
        self._blocks: list[ResidualTemporalBlock] = []
        for r1, r2, _ in self.downs:
            self._blocks += [r1, r2]
        self._blocks += [self.mid1, self.mid2]
        for r1, r2, _ in self.ups:
            self._blocks += [r1, r2]

    @property
    def horizon_multiple(self) -> int:
        """The horizon must be a multiple of this (one halving per level but the last)."""
        return 2 ** (len(self.dim_mults) - 1)

    def time_features(self, t: Tensor) -> list[Tensor]:
        """Per-block time biases for steps ``t`` (S,): a list of (S, C_block, 1) tensors."""
        first = self.time_mlp[0].weight
        emb = self.time_mlp(sinusoidal_embedding(t, self.dim).to(first.dtype))
        return [blk.time_bias(emb) for blk in self._blocks]

    def forward(
        self, x: Tensor, t: Tensor | None = None, feats: Sequence[Tensor] | None = None
    ) -> Tensor:
        """x (B, D, H), steps ``t`` (B,) -> (B, D, H). Pass ``feats`` (from time_features,
        each (B or 1, C, 1)) instead of ``t`` to reuse precomputed time biases."""
        if feats is None:
            if t is None:
                raise ValueError("give t or feats")
            feats = self.time_features(t)
        k = 0
        skips = []
        for r1, r2, down in self.downs:
            x = r1.forward(x, feats[k])
            x = r2.forward(x, feats[k + 1])
            k += 2
            skips.append(x)
            if isinstance(down, nn.Conv1d):
                x = F.conv1d(x, down.weight, down.bias, down.stride, down.padding,
                             down.dilation, down.groups)
        x = self.mid1.forward(x, feats[k])
        x = self.mid2.forward(x, feats[k + 1])
        k += 2
        for r1, r2, up in self.ups:
            x = torch.cat((x, skips.pop()), dim=1)
            x = r1.forward(x, feats[k])
            x = r2.forward(x, feats[k + 1])
            k += 2
            x = F.conv_transpose1d(x, up.weight, up.bias, up.stride, up.padding,
                                   up.output_padding, up.groups, up.dilation)
        fc = self.final_conv
        return F.conv1d(self.final_block.forward(x), fc.weight, fc.bias)


def count_parameters(module: nn.Module) -> int:
    """Number of trainable parameters."""
    return sum(p.numel() for p in module.parameters() if p.requires_grad)
