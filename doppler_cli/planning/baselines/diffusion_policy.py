"""``diffusion-policy``: Diffusion Policy (Chi et al. 2023) as the paper's PushT baseline.

An imitation policy trained on the same dataset as DOPPLER's option model, without the LTL:
a diffusion model of 16-step ``[action, obs]`` chunks (Diffusion Policy's horizon 16,
``doppler train-diffusion DATA -o RUN/policy.pt --horizon 16``, the ``policy`` model role),
conditioned on the current observation by inpainting it as row 0 -- exactly as the option
model is conditioned on its start. At each decision one chunk is sampled from the current obs
and its first 8 actions are *applied* (``execution = "actions"``: the planner steps the env
with the planned actions instead of tracking the planned states), then the policy replans
from the obs reached (Diffusion Policy's n_action_steps 8).

The formula is ignored (it is what the baseline lacks): the planner still progresses it on
the labels of the states reached and judges the episode, so the satisfaction rate is what
the pushing behaviour of the data happens to satisfy, and the PushT score measures the push.

How the replanning interval reaches the planner without a planner change: :meth:`horizon`
reports ``ACTION_STEPS + 1`` rows and :meth:`decide` returns the chunk's first 9 rows
(obs s_0..s_8, actions a_0..a_8), so the planner's default ``replan_every`` (k, the whole
returned plan) is 8 and it applies a_0..a_7 before the next decision; ``--replan-every``
smaller than 8 replans sooner. The full 16-step chunk is still what the model denoises (its
later rows condition the executed ones, as in Diffusion Policy's receding horizon). The
settings recorded in every plan record: ``horizon`` 16 (the model's), ``action_steps`` 8,
``replan_every`` 8, ``samples`` 1.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import TYPE_CHECKING, Any, ClassVar

import numpy as np

from doppler_cli.errors import InputError
from doppler_cli.ltl import Formula
from doppler_cli.planning.methods import Decision, Method, Models, register

if TYPE_CHECKING:  # torch is imported when the method runs, not when the CLI starts
    from doppler_cli.models.sampling import Noise

__all__ = ["ACTION_STEPS", "POLICY_HORIZON", "DiffusionPolicyMethod"]

POLICY_HORIZON = 16  # Diffusion Policy's prediction horizon (train the policy with it)
ACTION_STEPS = 8  # actions executed per decision (DP's n_action_steps)


class DiffusionPolicyMethod(Method):
    """Sample one observation-conditioned action chunk per episode; apply its first 8
    actions (module docstring)."""

    name: ClassVar[str] = "diffusion-policy"
    summary: ClassVar[str] = ("Diffusion Policy: an observation-conditioned 16-step action-chunk "
                              "diffusion model trained by imitation (policy.pt), 8 actions "
                              "applied per decision, no LTL")
    requires: ClassVar[tuple[str, ...]] = ("policy",)
    execution: ClassVar[str] = "actions"
    default_m: ClassVar[int] = 1

    def _model_horizon(self, models: Models) -> int:
        h = int(models["policy"].model.config.horizon)
        if h < ACTION_STEPS + 1:
            raise InputError(f"the policy model's horizon is {h}; diffusion-policy applies "
                             f"{ACTION_STEPS} actions per chunk, so it needs a horizon of at "
                             f"least {ACTION_STEPS + 1} (train it with --horizon "
                             f"{POLICY_HORIZON})", path=str(models["policy"].path))
        return h

    def horizon(self, models: Models) -> int:
        """The rows of a returned plan: 8 applied actions plus the state they lead to."""
        self._model_horizon(models)
        return ACTION_STEPS + 1

    def settings(self, m: int, zeta: float) -> dict[str, Any]:
        # No "m"/"zeta": one sample per decision and no guidance, whatever --m says (and the
        # report then labels the row plainly "diffusion-policy", as the paper's Table II).
        return {"horizon": POLICY_HORIZON, "action_steps": ACTION_STEPS,
                "replan_every": ACTION_STEPS, "samples": 1}

    def decide(self, models: Models, states: np.ndarray, formulas: Sequence[Formula],
               settings: Mapping[str, Any], generator: Noise) -> Decision:
        import torch

        from doppler_cli.models.sampling import sample_iid

        self._model_horizon(models)
        model = models["policy"].model
        start = torch.as_tensor(np.asarray(states, dtype=np.float32), device=models.device)
        with torch.no_grad():
            chunks = sample_iid(model, start, 1, generator=generator)[:, 0]  # (n, H, D)
        plans = chunks[:, :ACTION_STEPS + 1].detach().cpu().numpy().astype(np.float64)
        # Row 0 is the state itself (inpainted in normalized units; restore the exact obs so
        # the plan record's first state is the episode's).
        act = model.config.act_dim
        plans[:, 0, act:] = np.asarray(states, dtype=np.float64)
        return Decision(plans=plans, scores=np.full(len(plans), np.nan))


register(DiffusionPolicyMethod())
