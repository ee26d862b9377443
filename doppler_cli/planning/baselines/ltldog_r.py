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

The regressor is evaluated on the noisy ``x_i`` itself (``sample(..., guide_on="xt")``),
not on the denoiser's clean estimate ``x0_hat(x_i)`` as the other guides are: it is trained on
``x_t ~ q(x_t | x_0)`` precisely so that it needs no backpropagation through the denoiser, and
fed ``x0_hat`` it would score inputs unlike any it was trained on; it also makes a guided
plan much cheaper than backpropagating every guided pass through the U-Net
(docs/experiments/speed-history.md, "Every method, one decision"). Scale 0 is ``sample``'s
unguided draw bit for bit (tested).

The guide is chosen by what the regressor checkpoint says it was trained on (its config's
``target``, ``train-regressor --target``):

* ``classifier`` (the default): the update above, ``∇ log σ(R)``, at every guided pass;
* ``value`` (LTLDoG-R as its reference builds it: a regression of the continuous satisfaction
  value): the update climbs ``∇ R`` itself, and a sample whose predicted value is already
  positive is left where it is -- the reference's ``n_step_guided_p_sample`` breaks out of its
  K guide steps once ``y > 0`` (clear-nus/ltldog ``maze2d/diffuser/guides/functions.py``,
  batch 1, so per sample). Here the guide's objective is ``R`` where ``R <= 0`` and 0 where
  ``R > 0``, so such a sample's gradient is 0 and the remaining passes of the step leave it
  unchanged, as breaking out would.

Plans are executed open loop (planned once, tracked to the end, as the paper runs LTLDoG;
``plan --open-loop-steps limit`` for the reference's episode-limit execution); a decision's
score is the classifier's satisfaction probability σ(R(plan, 0, φ)) of the plan it returns,
or the value regressor's predicted value R(plan, 0, φ) (> 0: satisfied).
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
    from doppler_cli.models.sampling import Noise

__all__ = ["DEFAULT_N_GUIDE_STEPS", "DEFAULT_OFF_LAST", "DEFAULT_SCALE", "LtldogRMethod",
           "regressor_guided_sample", "value_objective"]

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


def value_objective(value: torch.Tensor) -> torch.Tensor:
    """A value regressor's guide objective: R where R <= 0, 0 where R > 0 -- a sample whose
    predicted value is positive gets no gradient, the reference's early stop (module
    docstring)."""
    import torch

    return torch.where(value > 0, torch.zeros_like(value), value)


def regressor_guided_sample(
    model: OptionDiffusion,
    regressor: SatisfactionRegressor,
    start_obs: torch.Tensor,
    formulas: Sequence[Formula | str],
    *,
    scale: float = DEFAULT_SCALE,
    n_guide_steps: int = DEFAULT_N_GUIDE_STEPS,
    off_last: int = DEFAULT_OFF_LAST,
    generator: Noise = None,
    normalized: bool = False,
) -> torch.Tensor:
    """One plan per start (B, obs_dim) (data units) with its formula -> (B, H, D), guided by
    ``∇ log σ(R(x_i, i, φ))`` for a classifier regressor, by ``∇ R`` with the early stop of
    :func:`value_objective` for a value regressor (its config's ``target``; module
    docstring). ``scale = 0`` (or ``n_guide_steps = 0``) is ``models.sampling.sample(model,
    start_obs, 1)`` bit for bit with the same generator."""
    import torch
    import torch.nn.functional as F

    from doppler_cli.ltl import parse
    from doppler_cli.models.rgcn import FormulaGraphs
    from doppler_cli.models.sampling import sample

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
    props = rc.propositions
    try:
        items = [parse(f, props) for f in formulas]
    except ValueError as exc:  # LTLSyntaxError: a proposition the model does not know
        raise InputError(f"ltldog-r: formula is not over the regressor's propositions "
                         f"{list(props)} ({exc})") from None
    if not n_guide_steps or float(scale) == 0.0:
        return sample(model, start_obs, 1, generator=generator, normalized=normalized)[:, 0]

    device = model.mask.device
    b = start_obs.shape[0]
    with torch.no_grad():
        number: dict[Formula, int] = {}
        rows = [number.setdefault(f, len(number)) for f in items]
        graph = FormulaGraphs(list(number), props, device=device).all()
        emb = regressor.embed(graph)[torch.as_tensor(rows, dtype=torch.long, device=device)]

    value = rc.target == "value"

    def guide(view: torch.Tensor, i: int) -> torch.Tensor:
        # the guide's (B, 1, H, D) view back to the regressor's channels layout (B, D, H)
        t = torch.full((b,), i, dtype=torch.long, device=device)
        out = regressor.logits(view[:, 0].transpose(1, 2), t, emb)
        return value_objective(out) if value else F.logsigmoid(out)

    return sample(model, start_obs, 1, guide=guide, zeta=float(scale), off_last=off_last,
                  n_guide_steps=n_guide_steps, guide_on="xt", generator=generator,
                  normalized=normalized)[:, 0]


@dataclass
class LtldogRMethod(LongHorizonMethod):
    """LTLDoG-R (module docstring): one regressor-guided long plan per start, open loop
    (:class:`~.diffuser.LongHorizonMethod`'s execution; at scale 0 it is ``diffuser``)."""

    name: ClassVar[str] = "ltldog-r"
    guide_scale_setting: ClassVar[str | None] = "guide_scale"
    summary: ClassVar[str] = ("LTLDoG-R: one long-horizon plan guided by a satisfaction "
                              "regressor on noisy trajectories (10 guide steps, scale 50; a "
                              "value regressor stops once its value is positive), open loop")
    requires: ClassVar[tuple[str, ...]] = ("plan", "regressor")
    scale: float = DEFAULT_SCALE
    n_guide_steps: int = DEFAULT_N_GUIDE_STEPS
    off_last: int = DEFAULT_OFF_LAST

    def settings(self, m: int, zeta: float) -> dict[str, Any]:
        # One plan per start whatever M; zeta (diversity) has no effect.
        return {"m": 1, "guide_scale": float(self.scale),
                "n_guide_steps": int(self.n_guide_steps), "guide_off_last": int(self.off_last)}

    def sample_plans(self, models: Models, start: torch.Tensor, formulas: Sequence[Formula],
                     settings: Mapping[str, Any], generator: Noise
                     ) -> tuple[torch.Tensor, np.ndarray]:
        """(n, obs_dim) starts -> (n, H, D) guided plans (data units) and σ(R(plan, 0, φ)) (a
        value regressor: R(plan, 0, φ))."""
        plan, reg = models["plan"], models["regressor"]
        reg.check_plan(plan)  # a regressor only means something for its own plan model
        traj_n = regressor_guided_sample(
            plan.model, reg.model, start, list(formulas),
            scale=float(settings.get("guide_scale", self.scale)),
            n_guide_steps=int(settings.get("n_guide_steps", self.n_guide_steps)),
            off_last=int(settings.get("guide_off_last", self.off_last)),
            generator=generator, normalized=True)
        if reg.model.config.target == "value":
            score = reg.model.predict(traj_n, list(formulas), t=0)
        else:
            score = reg.model.probability(traj_n, list(formulas), t=0)
        return plan.model.unnormalize(traj_n), score.detach().cpu().numpy()


register(LtldogRMethod())
