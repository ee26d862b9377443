"""train-diffusion's settings: the config dataclass (each setting declared once, with its
flag and help: ``learn.settings``) and the presets, next to it.

Torch-free, so the command's options are built without importing the trainer.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from doppler_cli.errors import InputError

from .schedules import check_lr_schedule, lr_schedule_setting
from .settings import check_lr, resolve, setting

if TYPE_CHECKING:
    from doppler_cli.models.diffusion import DiffusionConfig

__all__ = ["PRESETS", "TrainConfig", "resolve_config"]


# -- configuration ------------------------------------------------------------------------------
@dataclass(frozen=True)
class TrainConfig:
    """A preset with its overrides applied. ``horizon`` = k+1 steps per window."""

    horizon: int = setting("Window length k+1 in steps.", minimum=1)
    n_diffusion_steps: int = setting("Diffusion steps T.", minimum=1)
    dim: int = setting("U-Net base width, a multiple of 8.", minimum=1)
    dim_mults: tuple[int, ...] = setting(
        "U-Net width multipliers per level, comma-separated.", kind="sizes", flag="--mults",
        example="1,2,4")
    batch_size: int = setting("Windows per step over all processes.", minimum=1)
    lr: float = setting("Adam learning rate.", kind="float")
    steps: int = setting("Optimizer steps in total.", minimum=1)
    ema_decay: float = setting("EMA decay per step.", kind="float")
    checkpoint_every: int = setting("Save the training state every N steps.", minimum=1)
    log_every: int = setting("Write a metrics record every N steps.", minimum=1)
    lr_schedule: str = lr_schedule_setting()
    kernel_size: int = setting("Temporal conv kernel.", default=5, minimum=1)
    inpaint: str = setting("What of the start state is inpainted: the full obs or only its "
                           "position.", kind="choice", choices=("obs", "position"),
                           default="obs")
    # Windows may span the cuts between physically continuous episodes (the long-horizon plan
    # model of the Diffuser / LTLDoG baselines; TrainingData.window_ends).
    cross_episodes: bool = setting(
        "Let windows span the cuts between episodes that continue each other (a chaining "
        "collector, e.g. Maze2d's, or a D4RL maze2d import; checked physically, never across "
        "shard parts): for long-horizon plan models (--horizon 256+) whose windows outgrow "
        "the episodes.", kind="flag", default=False)

    def to_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        d["dim_mults"] = list(self.dim_mults)
        if not self.cross_episodes:
            # Absent when off: configs (and so checkpoints, resume checks) of runs made
            # before the option existed stay the same.
            del d["cross_episodes"]
        if self.lr_schedule == "constant":
            del d["lr_schedule"]  # absent by default: configs of earlier runs stay
        return d

    def model_config(self, obs_dim: int, act_dim: int,
                     position_dims: tuple[int, ...]) -> DiffusionConfig:
        from doppler_cli.models.diffusion import DiffusionConfig

        return DiffusionConfig(
            obs_dim=obs_dim, act_dim=act_dim, horizon=self.horizon,
            n_diffusion_steps=self.n_diffusion_steps, dim=self.dim, dim_mults=self.dim_mults,
            kernel_size=self.kernel_size, inpaint=self.inpaint, position_dims=position_dims,
        )


PRESETS: dict[str, dict[str, Any]] = {
    # Seconds, for tests: a toy net on 8-step windows.
    "tiny": dict(horizon=8, n_diffusion_steps=8, dim=8, dim_mults=(1, 2), batch_size=32,
                 lr=1e-3, steps=200, ema_decay=0.99, checkpoint_every=100, log_every=10),
    # The CPU default: k = 31 like the paper with a 0.25 M-parameter net sized for a 2-core
    # machine (DESIGN §6.8). lr 2e-3, not the paper's 2e-4: with far fewer steps than the
    # paper's, the larger rate reaches better option quality in the small preset's budget
    # (docs/experiments/diffusion-and-critic.md, "Option quality on Maze2d-medium").
    "small": dict(horizon=32, n_diffusion_steps=16, dim=16, dim_mults=(1, 2, 4),
                  batch_size=256, lr=2e-3, steps=10_000, ema_decay=0.999,
                  checkpoint_every=1000, log_every=100),
    # The reference scale (DOPPLER / Diffuser maze2d): for a GPU or a cluster. Diffuser's EMA
    # (0.995 every 10 steps) is ~0.9995 per step.
    "paper": dict(horizon=32, n_diffusion_steps=16, dim=32, dim_mults=(1, 4, 8),
                  batch_size=512, lr=2e-4, steps=125_000, ema_decay=0.9995,
                  checkpoint_every=5000, log_every=100),
}


def resolve_config(preset: str, overrides: Mapping[str, Any] | None = None) -> TrainConfig:
    """The preset's values with the non-None ``overrides`` applied; InputError when invalid."""
    cfg: TrainConfig = resolve(TrainConfig, PRESETS, preset, overrides)
    check_lr(cfg.lr)
    check_lr_schedule(cfg.lr_schedule)
    if not 0.0 <= cfg.ema_decay < 1.0:
        raise InputError(f"--ema-decay must be in [0, 1), got {cfg.ema_decay}")
    if cfg.kernel_size % 2 == 0:
        raise InputError(f"--kernel-size must be odd, got {cfg.kernel_size}")
    try:  # the model's own checks (horizon vs levels, dim vs GroupNorm) as one-line errors
        cfg.model_config(obs_dim=1, act_dim=0, position_dims=(0,))
        if cfg.dim % 8:
            raise ValueError(f"--dim must be a multiple of 8 (GroupNorm groups), got {cfg.dim}")
    except ValueError as exc:
        raise InputError(str(exc)) from None
    return cfg
