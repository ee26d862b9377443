"""The option diffusion model: cosine DDPM schedule, x0 prediction, start-state inpainting.

Trajectories are k+1 steps of ``[action, obs]`` (Diffuser's transition layout), normalized
to [-1, 1] by a :class:`LimitsNormalizer`. Public layout is ``(B, H, D)``; the network and
the sampler work in channels layout ``(B, D, H)`` (Conv1d's), so the sampler never transposes
inside its loop.

Schedule (Nichol & Dhariwal's cosine, as Diffuser implements it): with T diffusion steps,
``abar(t) = f(t) / f(0)``, ``f(t) = cos^2(((t / T) + s) / (1 + s) * pi / 2)``, s = 0.008;
``beta_t = 1 - abar(t+1) / abar(t)`` clipped to 0.999, t = 0..T-1, and the cumulative product
of ``1 - beta`` is the ``alphas_cumprod`` actually used (it equals the closed form except at
the last step, where the clip bites). Steps are 0-indexed like Diffuser's: the model sees
``x_t = sqrt(abar_t) x0 + sqrt(1 - abar_t) eps`` for t in 0..T-1.

Training minimizes ``|| x0_hat(x_t, t) - x0 ||^2`` (x0 prediction, Diffuser's
``predict_epsilon=False``); sampling clips ``x0_hat`` to [-1, 1] and takes the DDPM posterior
``q(x_{t-1} | x_t, x0_hat)``. The start state (the obs at step 0, or only its position with
``inpaint="position"``) is inpainted: written into ``x_t`` before every denoiser call and into
``x0_hat`` after it, in training and sampling alike.

The same code builds the long-horizon plan model for the Diffuser / LTLDoG baselines: only
``horizon`` (256-512) changes.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np
import torch
from torch import Tensor, nn

from .normalizer import LimitsNormalizer
from .unet import TemporalUnet, count_parameters

INPAINT_MODES = ("obs", "position")
COSINE_S = 0.008
MAX_BETA = 0.999


@dataclass(frozen=True)
class DiffusionConfig:
    """Everything needed to rebuild an option (or long-horizon plan) diffusion model.

    ``horizon`` is k+1 trajectory steps; ``position_dims`` are the obs indices of the robot
    position (diversity guidance compares positions; ``inpaint="position"`` fixes only them).
    """

    obs_dim: int
    act_dim: int
    horizon: int = 32
    n_diffusion_steps: int = 16
    dim: int = 32
    dim_mults: tuple[int, ...] = (1, 4, 8)
    kernel_size: int = 5
    clip_denoised: bool = True
    inpaint: str = "obs"
    position_dims: tuple[int, ...] = field(default=(0, 1))

    def __post_init__(self) -> None:
        # Normalize sequences so configs from JSON (lists) compare equal to built ones.
        object.__setattr__(self, "dim_mults", tuple(int(m) for m in self.dim_mults))
        object.__setattr__(self, "position_dims", tuple(int(d) for d in self.position_dims))
        if self.inpaint not in INPAINT_MODES:
            raise ValueError(f"inpaint must be one of {INPAINT_MODES}, got {self.inpaint!r}")
        if self.obs_dim < 1 or self.act_dim < 0:
            raise ValueError(f"bad obs_dim/act_dim {self.obs_dim}/{self.act_dim}")
        if self.n_diffusion_steps < 1:
            raise ValueError("n_diffusion_steps must be >= 1")
        if not self.dim_mults:
            raise ValueError("dim_mults must not be empty")
        multiple = 2 ** (len(self.dim_mults) - 1)
        if self.horizon < 2 or self.horizon % multiple:
            raise ValueError(
                f"horizon {self.horizon} must be >= 2 and a multiple of {multiple} "
                f"(the U-Net halves it {len(self.dim_mults) - 1} times)"
            )
        if any(not 0 <= d < self.obs_dim for d in self.position_dims):
            raise ValueError(f"position_dims {self.position_dims} out of range for obs_dim "
                             f"{self.obs_dim}")

    @property
    def transition_dim(self) -> int:
        """D = act_dim + obs_dim channels per step."""
        return self.act_dim + self.obs_dim

    @property
    def position_channels(self) -> tuple[int, ...]:
        """Channel indices of the position inside a ``[action, obs]`` step."""
        return tuple(self.act_dim + d for d in self.position_dims)

    @property
    def cond_channels(self) -> tuple[int, ...]:
        """Channels of step 0 that are inpainted with the start state."""
        if self.inpaint == "position":
            return self.position_channels
        return tuple(range(self.act_dim, self.transition_dim))

    def to_dict(self) -> dict[str, Any]:
        """JSON-able dict (lists for tuples) for checkpoints and provenance."""
        d = asdict(self)
        d["dim_mults"] = list(self.dim_mults)
        d["position_dims"] = list(self.position_dims)
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> DiffusionConfig:
        """Inverse of :meth:`to_dict`; unknown keys are an error (a newer format)."""
        known = set(cls.__dataclass_fields__)
        extra = set(d) - known
        if extra:
            raise ValueError(f"unknown diffusion config fields {sorted(extra)}")
        return cls(**d)


# -- schedule -----------------------------------------------------------------------------------
def cosine_alphas_cumprod(n_steps: int, s: float = COSINE_S) -> np.ndarray:
    """Closed-form ``abar(t) = f(t) / f(0)`` for t = 0..T (T + 1 values, float64)."""
    t = np.arange(n_steps + 1, dtype=np.float64)
    f = np.cos(((t / n_steps) + s) / (1 + s) * math.pi * 0.5) ** 2
    return f / f[0]


def cosine_betas(n_steps: int, s: float = COSINE_S, max_beta: float = MAX_BETA) -> np.ndarray:
    """``beta_t = 1 - abar(t+1) / abar(t)``, clipped to [0, max_beta], t = 0..T-1 (float64)."""
    abar = cosine_alphas_cumprod(n_steps, s)
    return np.clip(1.0 - abar[1:] / abar[:-1], 0.0, max_beta)


@dataclass(frozen=True)
class Schedule:
    """DDPM quantities of a beta schedule (float64 numpy, index t = 0..T-1).

    ``posterior_mean_coef1/2`` and ``posterior_variance`` are those of
    ``q(x_{t-1} | x_t, x0) = N(coef1 x0 + coef2 x_t, var)``; at t = 0 the variance is 0
    (``posterior_log_variance_clipped`` repeats t = 1's there, as DDPM's code does).
    """

    betas: np.ndarray
    alphas_cumprod: np.ndarray
    alphas_cumprod_prev: np.ndarray
    posterior_variance: np.ndarray
    posterior_log_variance_clipped: np.ndarray
    posterior_mean_coef1: np.ndarray
    posterior_mean_coef2: np.ndarray

    @classmethod
    def from_betas(cls, betas: np.ndarray) -> Schedule:
        betas = np.asarray(betas, dtype=np.float64)
        alphas = 1.0 - betas
        ac = np.cumprod(alphas)
        ac_prev = np.concatenate([[1.0], ac[:-1]])
        var = betas * (1.0 - ac_prev) / (1.0 - ac)
        # var[0] = 0: log would be -inf, and the t = 0 step adds no noise anyway.
        log_var = np.log(np.concatenate([var[1:2], var[1:]])) if len(var) > 1 else np.zeros(1)
        return cls(
            betas=betas,
            alphas_cumprod=ac,
            alphas_cumprod_prev=ac_prev,
            posterior_variance=var,
            posterior_log_variance_clipped=log_var,
            posterior_mean_coef1=betas * np.sqrt(ac_prev) / (1.0 - ac),
            posterior_mean_coef2=(1.0 - ac_prev) * np.sqrt(alphas) / (1.0 - ac),
        )

    @classmethod
    def cosine(cls, n_steps: int) -> Schedule:
        return cls.from_betas(cosine_betas(n_steps))

    @property
    def n_steps(self) -> int:
        return len(self.betas)

    def posterior_std(self) -> np.ndarray:
        """Noise scale of each reverse step (0 at t = 0)."""
        std = np.exp(0.5 * self.posterior_log_variance_clipped)
        std[0] = 0.0
        return std

    def reverse_coefficients(self) -> tuple[list[float], list[float], list[float]]:
        """The reverse loop's per-step ``coef1``, ``coef2`` and noise std as Python floats
        (scalar * tensor needs no device scalar per step)."""
        return ([float(c) for c in self.posterior_mean_coef1],
                [float(c) for c in self.posterior_mean_coef2],
                [float(c) for c in self.posterior_std()])

    def respaced(self, k: int) -> tuple[Schedule, tuple[int, ...]]:
        """The schedule of a k-step reverse chain over a subset of these T steps, and the
        kept steps' original indices (Nichol & Dhariwal's respacing, "Improved DDPM").

        The kept steps are k evenly spaced indices over 0..T-1, rounded, strictly increasing
        and including 0 and T-1 (k = 1 keeps T-1 alone: one denoiser call on the noise). The
        respaced schedule has ``abar'_j = abar_{t_j}`` (the noise level of the kept step
        itself) and ``beta'_j = 1 - abar'_j / abar'_{j-1}`` (``abar'_{-1} = 1``), so its
        posterior ``q(x_{t_{j-1}} | x_{t_j}, x0)`` jumps straight from one kept step to the
        previous one; the network is still called with the original index ``t_j``.
        k = T returns this schedule itself and 0..T-1.
        """
        n = self.n_steps
        if not 1 <= k <= n:
            raise ValueError(f"respacing keeps 1..{n} of the {n} steps, got {k}")
        if k == n:
            return self, tuple(range(n))
        if k == 1:
            kept = (n - 1,)
        else:
            kept = tuple(int(t) for t in np.round(np.linspace(0, n - 1, k)))
        ac = self.alphas_cumprod[list(kept)]
        betas = 1.0 - ac / np.concatenate([[1.0], ac[:-1]])
        return Schedule.from_betas(betas), kept


# -- the model ----------------------------------------------------------------------------------
class OptionDiffusion(nn.Module):
    """Temporal U-Net + cosine schedule + normalizer + inpainting mask, in one module.

    Buffers (moved by ``.to(device)``): the schedule, the normalizer limits and the inpainting
    ``mask`` (1, D, H), True at (start-state channels, step 0).
    """

    sqrt_alphas_cumprod: Tensor
    sqrt_one_minus_alphas_cumprod: Tensor
    mask: Tensor

    def __init__(self, config: DiffusionConfig, normalizer: LimitsNormalizer) -> None:
        super().__init__()
        if normalizer.dim != config.transition_dim:
            raise ValueError(
                f"normalizer has {normalizer.dim} dims, the model {config.transition_dim}"
            )
        self.config = config
        self.net = TemporalUnet(config.transition_dim, config.dim, config.dim_mults,
                                config.kernel_size)
        self.normalizer = normalizer
        self.schedule = Schedule.cosine(config.n_diffusion_steps)
        sch = self.schedule
        f32 = torch.float32
        self.register_buffer("sqrt_alphas_cumprod",
                             torch.tensor(np.sqrt(sch.alphas_cumprod), dtype=f32))
        self.register_buffer("sqrt_one_minus_alphas_cumprod",
                             torch.tensor(np.sqrt(1.0 - sch.alphas_cumprod), dtype=f32))
        mask = torch.zeros(1, config.transition_dim, config.horizon, dtype=torch.bool)
        mask[0, list(config.cond_channels), 0] = True
        self.register_buffer("mask", mask)
        self.coef1, self.coef2, self.std = sch.reverse_coefficients()

    # -- units and layout ---------------------------------------------------------------------
    @property
    def n_steps(self) -> int:
        return self.config.n_diffusion_steps

    def n_parameters(self) -> int:
        return count_parameters(self.net)

    def normalize(self, traj: Tensor) -> Tensor:
        """(…, H, D) data units -> normalized."""
        return self.normalizer.normalize(traj)

    def unnormalize(self, traj: Tensor) -> Tensor:
        """(…, H, D) normalized -> data units."""
        return self.normalizer.unnormalize(traj)

    def start_condition(self, start_obs: Tensor) -> Tensor:
        """Start observations (B, obs_dim) in data units -> the (B, D, 1) inpainting values
        (normalized; only the ``mask``'s channels are used)."""
        cfg = self.config
        obs_n = (start_obs - self.normalizer.mins[cfg.act_dim:]) / (
            self.normalizer.maxs[cfg.act_dim:] - self.normalizer.mins[cfg.act_dim:]
        ) * 2.0 - 1.0
        pad = obs_n.new_zeros(obs_n.shape[0], cfg.act_dim)
        return torch.cat([pad, obs_n], dim=1).unsqueeze(-1)

    def inpaint(self, x: Tensor, cond: Tensor) -> Tensor:
        """x (B, D, H) with the start channels of step 0 replaced by ``cond`` (B, D, 1).
        Out of place (one ``where``), so it is safe inside autograd."""
        return torch.where(self.mask, cond, x)

    # -- training -----------------------------------------------------------------------------
    def q_sample(self, x0: Tensor, t: Tensor, noise: Tensor) -> Tensor:
        """Forward process: sqrt(abar_t) x0 + sqrt(1 - abar_t) noise, x0 (B, D, H), t (B,)."""
        a = self.sqrt_alphas_cumprod[t].view(-1, 1, 1)
        b = self.sqrt_one_minus_alphas_cumprod[t].view(-1, 1, 1)
        return a * x0 + b * noise

    def loss(self, x0: Tensor, t: Tensor, noise: Tensor) -> Tensor:
        """x0-prediction MSE for a normalized batch x0 (B, D, H) at steps t (B,), with the
        start inpainted from x0 itself (those entries contribute zero error)."""
        cond = x0[:, :, :1]
        x_t = self.inpaint(self.q_sample(x0, t, noise), cond)
        recon = self.inpaint(self.net(x_t, t), cond)
        return torch.mean((recon - x0) ** 2)

    def forward(self, x0: Tensor, t: Tensor, noise: Tensor) -> Tensor:
        """The training loss (forward is what DDP wraps and synchronizes)."""
        return self.loss(x0, t, noise)

    # -- one denoiser call --------------------------------------------------------------------
    def predict_x0(
        self, x_t: Tensor, cond: Tensor, t: Tensor | None = None,
        feats: list[Tensor] | None = None,
    ) -> Tensor:
        """x0_hat (B, D, H): the net's prediction, clipped to [-1, 1], start inpainted.
        Give steps ``t`` (B,), or ``feats`` (the net's precomputed time biases)."""
        x0 = self.net(x_t, t, feats)
        if self.config.clip_denoised:
            x0 = x0.clamp(-1.0, 1.0)
        return self.inpaint(x0, cond)

    def extra_repr(self) -> str:
        return f"config={self.config}"


def build_model(config: DiffusionConfig, normalizer: LimitsNormalizer) -> OptionDiffusion:
    """The model for ``config`` (freshly initialized from torch's global RNG)."""
    return OptionDiffusion(config, normalizer)
