"""``ltldog-r``: LTLDoG-R, one long plan guided by a learned satisfaction regressor, open loop.

The long-horizon plan model (``plan.pt``, an ordinary diffusion model trained with
``train-diffusion --horizon H``) samples ONE plan of H rows from the start state, guided by
the regressor ``R(x_t, t, φ)`` of :mod:`doppler_cli.models.regressor` (``regressor.pt``,
``doppler train-regressor``), which scores NOISY trajectories. The update is the one of the
LTLDoG reference (Diffuser's ``n_step_guided_p_sample`` with its regression guide): at reverse
step i, before denoising, K = ``n_guide_steps`` times

    x_i <- inpaint(x_i + scale * ∇_{x_i} log σ(R(x_i, i, φ)))

then the ordinary DDPM step from the moved ``x_i``; no guidance in the last ``off_last`` = 2
steps (the reference's ``t_stopgrad``), no scaling by the posterior variance
(``scale_grad_by_std=False``), scale 50, K = 10 (the reference's maze2d settings).

Why this module runs its own reverse loop rather than ``models.sampling.sample``'s guide
hook: the hook (also with its ``n_guide_steps`` mode) evaluates the objective on the
denoiser's clean estimate ``x0_hat(x_i)`` and differentiates through the denoiser. LTLDoG-R's
regressor is trained on ``x_t ~ q(x_t | x_0)`` precisely so that it is evaluated on ``x_i``
itself, without backpropagating through the denoiser; fed ``x0_hat`` it would be scoring
inputs unlike any it was trained on. (Cost is similar either way on the small presets, H =
384, one thread: 1.4 s per plan here, 2.5 s for the hook's 10 steps through the U-Net, 0.12 s
unguided.) The loop below is ``sample``'s unguided loop
(same helpers, same noise draws, same oneDNN choice) with that update inserted, and scale 0
reproduces ``sample`` bit for bit (tested). Should the hook gain an "objective of x_i" mode,
this collapses into one ``sample`` call.

Plans are executed open loop (planned once, tracked to the end, as the paper runs LTLDoG); a
decision's score is the regressor's satisfaction probability σ(R(plan, 0, φ)) of the plan it
returns.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, ClassVar

import numpy as np

from doppler_cli.errors import InputError
from doppler_cli.ltl import Formula
from doppler_cli.planning.baselines.diffuser import LongHorizonMethod
from doppler_cli.planning.methods import Models, register, register_model_role

if TYPE_CHECKING:  # torch is imported where the method runs, not when the CLI starts
    import torch

    from doppler_cli.models.diffusion import OptionDiffusion
    from doppler_cli.models.regressor import SatisfactionRegressor

__all__ = ["DEFAULT_N_GUIDE_STEPS", "DEFAULT_OFF_LAST", "DEFAULT_SCALE", "LtldogRMethod",
           "regressor_guided_sample"]

# The LTLDoG reference's regression-guidance settings for maze2d (config/maze2d.py:
# n_guide_steps 10, scale 50, t_stopgrad 2, scale_grad_by_std False).
DEFAULT_SCALE = 50.0
DEFAULT_N_GUIDE_STEPS = 10
DEFAULT_OFF_LAST = 2


def _load_regressor(path: Path, device: str, env_id: str | None) -> Any:
    # A lazy wrapper: models.regressor imports torch, which the CLI must not pay at start-up.
    from doppler_cli.models.regressor import load_regressor_role

    return load_regressor_role(path, device, env_id)


register_model_role("regressor", "regressor.pt", _load_regressor)


def regressor_guided_sample(
    model: OptionDiffusion,
    regressor: SatisfactionRegressor,
    start_obs: torch.Tensor,
    formulas: Sequence[Formula | str],
    *,
    scale: float = DEFAULT_SCALE,
    n_guide_steps: int = DEFAULT_N_GUIDE_STEPS,
    off_last: int = DEFAULT_OFF_LAST,
    generator: torch.Generator | None = None,
    normalized: bool = False,
) -> torch.Tensor:
    """One plan per start (B, obs_dim) (data units) with its formula -> (B, H, D), guided by
    ``∇ log σ(R(x_i, i, φ))`` (module docstring). ``scale = 0`` (or ``n_guide_steps = 0``) is
    ``models.sampling.sample(model, start_obs, 1)`` bit for bit with the same generator."""
    import torch
    import torch.nn.functional as F

    from doppler_cli.ltl import parse
    from doppler_cli.models.rgcn import FormulaGraphs
    from doppler_cli.models.sampling import (
        _onednn,
        _prefer_native_conv,
        _step_features,
        zeta_schedule,
    )

    cfg = model.config
    rc = regressor.config
    if (rc.horizon, rc.n_diffusion_steps, rc.transition_dim) != (
            cfg.horizon, cfg.n_diffusion_steps, cfg.transition_dim):
        raise ValueError(f"regressor is for horizon {rc.horizon} / {rc.n_diffusion_steps} steps "
                         f"/ {rc.transition_dim} dims, the plan model has {cfg.horizon} / "
                         f"{cfg.n_diffusion_steps} / {cfg.transition_dim}")
    if start_obs.ndim != 2 or start_obs.shape[1] != cfg.obs_dim:
        raise ValueError(f"start_obs must be (B, {cfg.obs_dim}), got {tuple(start_obs.shape)}")
    if len(formulas) != start_obs.shape[0]:
        raise ValueError(f"got {len(formulas)} formulas for {start_obs.shape[0]} starts")
    if n_guide_steps < 0:
        raise ValueError(f"n_guide_steps must be >= 0, got {n_guide_steps}")
    n_steps = model.n_steps
    device = model.mask.device
    zetas = zeta_schedule(float(scale), n_steps, off_last) if n_guide_steps else [0.0] * n_steps
    guided = any(z != 0.0 for z in zetas)
    b = start_obs.shape[0]
    shape = (b, cfg.transition_dim, cfg.horizon)
    coef1, coef2, std = model.coef1, model.coef2, model.std
    props = rc.propositions
    try:
        items = [parse(f, props) for f in formulas]
    except ValueError as exc:  # LTLSyntaxError: a proposition the model does not know
        raise InputError(f"ltldog-r: formula is not over the regressor's propositions "
                         f"{list(props)} ({exc})") from None

    native = _prefer_native_conv(model, b, device)
    with torch.inference_mode(not guided), torch.no_grad(), _onednn(not native):
        cond = model.start_condition(start_obs.to(device=device, dtype=torch.float32))
        feats = _step_features(model, device)
        emb = None
        if guided:
            number: dict[Formula, int] = {}
            rows = [number.setdefault(f, len(number)) for f in items]
            graph = FormulaGraphs(list(number), props, device=device).all()
            emb = regressor.embed(graph)[torch.as_tensor(rows, dtype=torch.long, device=device)]
        x = model.inpaint(torch.randn(shape, generator=generator, device=device), cond)
        x0 = x
        for i in reversed(range(n_steps)):
            z = zetas[i]
            if z != 0.0:
                t = torch.full((b,), i, dtype=torch.long, device=device)
                for _ in range(n_guide_steps):
                    x_req = x.detach().requires_grad_(True)
                    with torch.enable_grad():
                        objective = F.logsigmoid(regressor.logits(x_req, t, emb))
                        (g,) = torch.autograd.grad(objective.sum(), x_req)
                    g = torch.nan_to_num(g, nan=0.0, posinf=0.0, neginf=0.0)
                    x = model.inpaint(x.detach() + z * g, cond)
            x0 = model.predict_x0(x, cond, feats=feats[i])
            if i == 0:
                break  # as sample(): the t = 0 posterior mean is x0_hat itself
            x = coef1[i] * x0 + coef2[i] * x
            x.add_(torch.randn(shape, generator=generator, device=device), alpha=std[i])
            x = model.inpaint(x, cond)
        out = x0.view(b, 1, cfg.transition_dim, cfg.horizon).transpose(2, 3)
        if not normalized:
            out = model.unnormalize(out)
    out = out.contiguous() if guided else out.clone(memory_format=torch.contiguous_format)
    return out[:, 0]


@dataclass
class LtldogRMethod(LongHorizonMethod):
    """LTLDoG-R (module docstring): one regressor-guided long plan per start, open loop
    (:class:`~.diffuser.LongHorizonMethod`'s execution; at scale 0 it is ``diffuser``)."""

    name: ClassVar[str] = "ltldog-r"
    summary: ClassVar[str] = ("LTLDoG-R: one long-horizon plan guided by a satisfaction "
                              "regressor on noisy trajectories (10 guide steps, scale 50), "
                              "open loop")
    requires: ClassVar[tuple[str, ...]] = ("plan", "regressor")
    scale: float = DEFAULT_SCALE
    n_guide_steps: int = DEFAULT_N_GUIDE_STEPS
    off_last: int = DEFAULT_OFF_LAST

    def settings(self, m: int, zeta: float) -> dict[str, Any]:
        # One plan per start whatever M; zeta (diversity) has no effect.
        return {"m": 1, "guide_scale": float(self.scale),
                "n_guide_steps": int(self.n_guide_steps), "guide_off_last": int(self.off_last)}

    def sample_plans(self, models: Models, start: torch.Tensor, formulas: Sequence[Formula],
                     settings: Mapping[str, Any], generator: torch.Generator
                     ) -> tuple[torch.Tensor, np.ndarray]:
        """(n, obs_dim) starts -> (n, H, D) guided plans (data units) and σ(R(plan, 0, φ))."""
        plan, reg = models["plan"], models["regressor"]
        reg.check_plan(plan)  # a regressor only means something for its own plan model
        traj_n = regressor_guided_sample(
            plan.model, reg.model, start, list(formulas),
            scale=float(settings.get("guide_scale", self.scale)),
            n_guide_steps=int(settings.get("n_guide_steps", self.n_guide_steps)),
            off_last=int(settings.get("guide_off_last", self.off_last)),
            generator=generator, normalized=True)
        prob = reg.model.probability(traj_n, list(formulas), t=0)
        return plan.model.unnormalize(traj_n), prob.detach().cpu().numpy()


register(LtldogRMethod())
