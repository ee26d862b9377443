"""``q-guidance``: DOPPLER's options sampled with ∇Q guidance instead of diversity guidance
(the paper's "Q-Guidance" ablation row, Table IV).

Everything but the guide is DOPPLER's: M options per state from the option diffusion model,
the critic's argmax ``o* = argmax_o Q1(s, φ, o)``, receding horizon. The guide is the critic
itself: at reverse step i the objective of each of the M samples is

    Q1(s, φ, x0_hat_i)        (the denoiser's clean estimate, through which autograd runs)

and the sampler's Algorithm 2 update ``x_{i-1} += scale * ∇_{x_i} Q1`` (the same update,
schedule and last-2-steps cut-off as diversity guidance, :func:`models.sampling.sample`)
pushes every sample toward higher value. The paper reports this produces low-quality
trajectories ("mismatched Q-guidance gradients with the denoising updates"): Q is trained
only on dataset windows and the diffusion model's samples, so its gradient off that manifold
is not a direction the denoiser agrees with; the ablation measures exactly that.

Units: the sampler hands the guide ``x0_hat`` in the diffusion model's normalized units; the
critic's inputs are built as :func:`models.critic.score` builds them (state by
``normalize_obs``, option by ``option_features`` of the trajectory in the critic's normalizer)
after mapping through data units, which is the identity when the critic was trained on this
diffusion model (the normal case: ``load_models`` checks it) and stays correct otherwise.

``scale`` (default :data:`DEFAULT_Q_SCALE`) is recorded in the method's settings as
``q_scale``; scale 0 is i.i.d. sampling bit for bit, i.e. ``doppler-iid``.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, ClassVar

import numpy as np

from doppler_cli.errors import InputError
from doppler_cli.ltl import Formula
from doppler_cli.planning.methods import Decision, Models, OptionMethod, register

if TYPE_CHECKING:  # torch is imported where the method runs, not when the CLI starts
    import torch

    from doppler_cli.models.critic import TwinCritic
    from doppler_cli.models.diffusion import OptionDiffusion
    from doppler_cli.models.sampling import Noise

__all__ = ["DEFAULT_Q_SCALE", "QGuidanceMethod", "q_guide"]

# The paper gives no value. Q1 lies in about [-1, 1] (rewards +-1 per decided formula), the
# same order as the diversity objective's per-step change, so the scale is of the order of
# the diversity default (0.5); not tuned (an ablation baseline, not a method to improve).
DEFAULT_Q_SCALE = 1.0
DEFAULT_OFF_LAST = 2  # no guidance in the last 2 reverse steps, as for diversity guidance


def q_guide(critic: TwinCritic, model: OptionDiffusion, start: torch.Tensor,
            formulas: Sequence[Formula | str]) -> Any:
    """The guide ``(x0_hat (B, M, H, D) normalized, i) -> Q1 (B, M)`` for B start states
    (data units) and their formulas; the state and formula parts are computed once."""
    import torch

    from doppler_cli.ltl import parse
    from doppler_cli.models.critic import embed_each, known_progressions

    props = critic.config.propositions
    dev = critic.normalizer.mins.device
    try:
        items = [parse(f, props) for f in formulas]
    except ValueError as exc:  # LTLSyntaxError: a proposition the model does not know
        raise InputError(f"q-guidance: formula is not over the critic's propositions "
                         f"{list(props)} ({exc})") from None
    emb = embed_each(critic, items)[:, None, :]
    with torch.no_grad():
        state = critic.normalize_obs(start.to(dev, torch.float32))[:, None, :]

    def guide(x0_hat: torch.Tensor, i: int) -> torch.Tensor:
        # The network's output: with a known reward (models.critic) Q = r_Ψ + (1 - end) H,
        # whose computed part is piecewise constant in the rows and gives no gradient; the
        # final ranking (score) includes it.
        traj = critic.normalizer.normalize(model.unnormalize(x0_hat))
        feats = critic.option_features(traj)
        after = None
        if critic.config.next_formula:  # H reads φ_k of the rows as they stand
            _, _, nxt = known_progressions(critic.config, items,
                                           critic.option_truth(feats).cpu().numpy())
            after = embed_each(critic, nxt)
        return critic.q1.value(state, feats, emb, after)

    return guide


@dataclass
class QGuidanceMethod(OptionMethod):
    """M options sampled with ∇Q1 guidance, the critic's argmax (module docstring)."""

    name: ClassVar[str] = "q-guidance"
    summary: ClassVar[str] = ("DOPPLER with Q-guided option sampling instead of diversity "
                              "guidance (the paper's 'Q-Guidance' ablation): M options, "
                              "x_{i-1} += scale * grad Q1(s, phi, x0_hat), argmax Q1")
    requires: ClassVar[tuple[str, ...]] = ("diffusion", "critic")
    scale: float = DEFAULT_Q_SCALE
    off_last: int = DEFAULT_OFF_LAST

    def settings(self, m: int, zeta: float) -> dict[str, Any]:
        # zeta (diversity) has no effect here: recorded as what ran, with the Q scale.
        return {"m": int(m), "zeta": 0.0, "q_scale": float(self.scale),
                "q_off_last": int(self.off_last)}

    def propose_for(self, models: Models, start: torch.Tensor, formulas: Sequence[Formula],
                    settings: Mapping[str, Any], generator: Noise) -> torch.Tensor:
        """(n, obs_dim) states with their formulas -> (n, M, H, D) Q-guided options (data
        units)."""
        from doppler_cli.models.sampling import frozen, sample

        model = models["diffusion"].model
        critic = models["critic"].critic
        guide = q_guide(critic, model, start, formulas)
        with frozen(critic):  # the guide's gradient is taken w.r.t. the sample only
            return sample(model, start, int(settings["m"]), guide=guide,
                          zeta=float(settings.get("q_scale", self.scale)),
                          off_last=int(settings.get("q_off_last", self.off_last)),
                          generator=generator)

    def decide(self, models: Models, states: np.ndarray, formulas: Sequence[Formula],
               settings: Mapping[str, Any], generator: Noise) -> Decision:
        import torch

        from doppler_cli.models.critic import score

        start = torch.as_tensor(np.asarray(states, dtype=np.float32), device=models.device)
        options = self.propose_for(models, start, formulas, settings, generator).detach()
        q = score(models["critic"].critic, start, list(formulas), options)
        best = torch.argmax(q, dim=1)
        rows = torch.arange(len(best), device=q.device)
        plans = options[rows, best].cpu().numpy().astype(np.float64)
        return Decision(plans=plans, scores=q[rows, best].cpu().numpy(),
                        candidates=options.cpu().numpy(), values=q.cpu().numpy())


register(QGuidanceMethod())
