"""``diffuser``: one unguided long-horizon plan from the start state, executed open loop.

Diffuser (Janner et al. 2022) as the paper runs it against DOPPLER: the long-horizon diffusion
model (model role ``plan``, ``RUN/plan.pt``, trained by ``train-diffusion --horizon H`` on
H-step windows) samples ONE trajectory of H rows conditioned on the start by inpainting (as
the option model is), with no guidance, so it ignores the LTL task; the planner then executes
it to its end with the env's tracking controller (``open_loop = True``: no replanning, not
even after a perturbation) and judges the formula on what was reached.

How long the one plan is executed is the setting ``open_loop_steps`` (``plan
--open-loop-steps``, :data:`OPEN_LOOP_STEPS`): ``plan`` (the default, absent from the
records) stops the episode when the plan's rows run out; ``limit`` is the execution of the
LTLDoG / Diffuser reference scripts (clear-nus/ltldog ``maze2d/scripts/test_maze2d.py``): in
the simulator the plan is tracked for the env's D4RL episode limit (600 steps on
Maze2d-medium, 800 on large), and after its last row the controller's target is the last
planned position at rest (:func:`doppler_cli.planning.planner.hold_target`), so the formula is
judged on everything the robot did in those steps. Planning mode (no simulator) judges the
plan as sampled either way, as the reference's planning figure does.

:class:`LongHorizonMethod` is the shared part of the open-loop baselines (``ltldog-s`` adds a
guide). torch is imported only when a method runs: the CLI lists method names at startup.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import TYPE_CHECKING, Any, ClassVar

import numpy as np

from doppler_cli.errors import InputError
from doppler_cli.ltl import Formula
from doppler_cli.planning.methods import Decision, Method, Models, register

if TYPE_CHECKING:
    import torch

    from doppler_cli.models.sampling import Noise

__all__ = ["OPEN_LOOP_STEPS", "DiffuserMethod", "LongHorizonMethod", "open_loop_steps_setting"]

# How long an open-loop method's one plan is executed (module docstring): to the plan's end
# (the default) or, in the simulator, for the env's episode limit, holding the last waypoint.
OPEN_LOOP_STEPS = ("plan", "limit")


def open_loop_steps_setting(method: Method, value: str) -> dict[str, Any]:
    """The settings entry of ``--open-loop-steps value`` for ``method``: ``{}`` for the
    default ``plan`` (records stay as they were), ``{"open_loop_steps": value}`` otherwise;
    InputError for an unknown value or a method that replans (only an open-loop method has
    one plan to hold)."""
    if value not in OPEN_LOOP_STEPS:
        raise InputError(f"--open-loop-steps must be one of {', '.join(OPEN_LOOP_STEPS)}, "
                         f"got {value!r}")
    if value == "plan":
        return {}
    if not method.open_loop:
        raise InputError(f"--open-loop-steps {value}: method '{method.name}' replans; only "
                         "the open-loop methods (diffuser, ltldog-s, ltldog-r) execute one "
                         "plan per episode")
    return {"open_loop_steps": value}


class LongHorizonMethod(Method):
    """A method that samples one long-horizon plan per episode from the ``plan`` model and
    runs it open loop. Subclasses give the sampler's guidance in :meth:`sample_plans`."""

    requires: ClassVar[tuple[str, ...]] = ("plan",)
    open_loop: ClassVar[bool] = True
    default_m: ClassVar[int] = 1

    def horizon(self, models: Models) -> int:
        """H rows of the plan model (k = H - 1 executed steps)."""
        return int(models["plan"].model.config.horizon)

    def settings(self, m: int, zeta: float) -> dict[str, Any]:
        # One plan per decision whatever -m says; zeta (diversity) does not apply.
        return {"m": 1}

    def sample_plans(self, models: Models, start: torch.Tensor, formulas: Sequence[Formula],
                     settings: Mapping[str, Any], generator: Noise
                     ) -> tuple[torch.Tensor, np.ndarray]:
        """(n, obs_dim) starts -> (n, H, D) plans in data units and their (n,) scores."""
        from doppler_cli.models.sampling import sample

        plans = sample(models["plan"].model, start, 1, generator=generator)[:, 0]
        return plans, np.full(len(plans), np.nan)

    def decide(self, models: Models, states: np.ndarray, formulas: Sequence[Formula],
               settings: Mapping[str, Any], generator: Noise) -> Decision:
        import torch

        start = torch.as_tensor(np.asarray(states, dtype=np.float32), device=models.device)
        plans, scores = self.sample_plans(models, start, formulas, settings, generator)
        return Decision(plans=plans.detach().cpu().numpy().astype(np.float64),
                        scores=np.asarray(scores, dtype=np.float64))


class DiffuserMethod(LongHorizonMethod):
    name: ClassVar[str] = "diffuser"
    summary: ClassVar[str] = ("Diffuser: one unguided long-horizon plan (plan.pt) from the "
                              "start, executed open loop (ignores the task)")


register(DiffuserMethod())
