"""``ltldog-s``: posterior sampling of the long-horizon plan model guided by a smooth LTL score.

LTLDoG-S (Feng et al. 2024) as the paper runs it: the ``plan`` model of :mod:`.diffuser`
samples one plan from the start, and at every reverse step the sampler climbs the gradient of
a differentiable satisfaction score of the plan's Tweedie estimate x0_hat
(:mod:`doppler_cli.models.ltl_score`: smooth robustness over the positions' region margins,
each temporal subformula judged from the step its parent reaches it), through the denoiser,
with the reference's posterior-sampling step (its ``n_step_ps_p_sample`` with the Maze2d
``dps`` settings: ``n_guide_steps`` 10, scale 10, ``t_stopgrad`` 2, no ``scale_grad_by_std``):
after an unguided reverse step, a plan whose estimate does not yet satisfy the task (score
<= 0) gets ``10 * grad_{x_i} score`` added, up to 10 times, until it does
(``models.sampling.sample(ps_steps=10)``); no guidance for the last 2 steps. The plan is then
executed open loop.

What is scored is the plan's rows 1..H-1, the states the robot will reach, against the formula
the planner hands over (already progressed by the start state's label, the planner's
convention), with the finite-trace end: the episode ends when the plan does. The decision's
score is that smooth score of the plan returned (> 0: the plan itself satisfies the task).
"""

from __future__ import annotations

import functools
from collections.abc import Mapping, Sequence
from typing import TYPE_CHECKING, Any, ClassVar

import numpy as np

from doppler_cli.ltl import Formula
from doppler_cli.planning.methods import Models, register

from .diffuser import LongHorizonMethod

if TYPE_CHECKING:
    import torch

    from doppler_cli.envs.regions import RegionSpec
    from doppler_cli.models.ltl_score import LTLScore
    from doppler_cli.models.sampling import Noise

__all__ = ["DEFAULT_N_GUIDE_STEPS", "DEFAULT_SCALE", "LTLDoGSMethod", "ltl_guide"]

# The LTLDoG reference's Maze2d settings for LTLDoG-S (config/maze2d.py, "dps").
DEFAULT_SCALE = 10.0
DEFAULT_N_GUIDE_STEPS = 10
DEFAULT_OFF_LAST = 2


@functools.lru_cache(maxsize=8)
def _region_spec(env_id: str) -> RegionSpec:
    """The env's regions: what the planner labels states by, so what the score must judge."""
    from doppler_cli.envs.registry import make

    env = make(env_id)
    try:
        return env.region_spec
    finally:
        env.close()


def ltl_guide(model: Any, score: LTLScore, formulas: Sequence[Formula]) -> Any:
    """The sampler guide ``(x0_hat (B, M, H, D) normalized, i) -> (B, M)``: the smooth score of
    each estimate's positions at rows 1..H-1 for its episode's formula."""
    channels = list(model.config.position_channels)

    def guide(x0_hat: torch.Tensor, i: int) -> torch.Tensor:
        b, m, h, _ = x0_hat.shape
        xy = model.unnormalize(x0_hat)[:, :, 1:, channels].reshape(b * m, h - 1, 2)
        rows = [f for f in formulas for _ in range(m)]
        # + 0 * sum: keeps the graph connected when no row's score depends on the plan (a
        # formula decided beyond the horizon), where autograd would refuse the gradient.
        return score(rows, xy).view(b, m) + 0.0 * xy.sum()

    return guide


class LTLDoGSMethod(LongHorizonMethod):
    name: ClassVar[str] = "ltldog-s"
    guide_scale_setting: ClassVar[str | None] = "scale"
    summary: ClassVar[str] = ("LTLDoG-S: one long-horizon plan (plan.pt) by posterior "
                              "sampling with a differentiable LTL score, executed open loop")

    def __init__(self, scale: float = DEFAULT_SCALE, n_guide_steps: int = DEFAULT_N_GUIDE_STEPS,
                 temperature: float | None = None, off_last: int = DEFAULT_OFF_LAST) -> None:
        self.scale = float(scale)
        self.n_guide_steps = int(n_guide_steps)
        self.temperature = temperature
        self.off_last = int(off_last)

    def settings(self, m: int, zeta: float) -> dict[str, Any]:
        return {"m": 1, "scale": self.scale, "n_guide_steps": self.n_guide_steps,
                "temperature": self._temperature(), "off_last": self.off_last}

    def _temperature(self) -> float:
        if self.temperature is not None:
            return float(self.temperature)
        return _DEFAULT_TEMPERATURE

    def sample_plans(self, models: Models, start: torch.Tensor, formulas: Sequence[Formula],
                     settings: Mapping[str, Any], generator: Noise
                     ) -> tuple[torch.Tensor, np.ndarray]:
        import torch

        from doppler_cli.models.ltl_score import LTLScore
        from doppler_cli.models.sampling import sample

        plan = models["plan"]
        model = plan.model
        score = LTLScore(_region_spec(plan.env_id),
                         temperature=float(settings.get("temperature", self._temperature())))
        plans = sample(model, start, 1, guide=ltl_guide(model, score, formulas),
                       zeta=float(settings.get("scale", self.scale)),
                       off_last=int(settings.get("off_last", self.off_last)),
                       ps_steps=int(settings.get("n_guide_steps", self.n_guide_steps)),
                       ps_threshold=0.0, generator=generator)[:, 0]
        with torch.no_grad():
            xy = plans[:, 1:, list(model.config.position_channels)]
            final = score(list(formulas), xy)
        return plans, final.cpu().numpy().astype(np.float64)


# Mirrors doppler_cli.models.ltl_score.DEFAULT_TEMPERATURE without importing torch at startup
# (the CLI builds its --method choices by importing this module); a test checks they agree.
_DEFAULT_TEMPERATURE = 0.1

register(LTLDoGSMethod())
