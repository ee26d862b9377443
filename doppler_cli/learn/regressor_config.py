"""train-regressor's settings: the config dataclass (each setting declared once, with its
flag and help: ``learn.settings``) and the presets, next to it.

Torch-free, so the command's options are built without importing the trainer.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from doppler_cli.errors import InputError

from .settings import check_holdout, check_lr, resolve, setting

if TYPE_CHECKING:
    from doppler_cli.models.diffusion import OptionDiffusion
    from doppler_cli.models.regressor import RegressorConfig

__all__ = ["PRESETS", "TARGETS", "RegressorTrainConfig", "resolve_config"]

# What the regressor learns (models.regressor.TARGETS, mirrored here without torch):
# ``classifier`` -- BCE on the exact verdict (the default); ``value`` -- MSE on the smooth
# satisfaction value (tanh of models.ltl_score's robustness), as LTLDoG's reference trains it.
TARGETS = ("classifier", "value")


@dataclass(frozen=True)
class RegressorTrainConfig:
    """A preset with its overrides applied."""

    batch_size: int = setting("(window, formula) pairs per step.", minimum=1)
    lr: float = setting("Adam learning rate.", kind="float")
    steps: int = setting("Optimizer steps in total.", minimum=1)
    dim: int = setting("Base width of the temporal encoder, a multiple of 8.", minimum=1)
    dim_mults: tuple[int, ...] = setting(
        "Width multiplier per down-sampling level, comma-separated.", kind="sizes",
        example="1,2,4,8")
    hidden: int = setting("Width of the MLP head.", minimum=1)
    checkpoint_every: int = setting("Save the training state every N steps.", minimum=1)
    log_every: int = setting("Write a metrics record every N steps.", minimum=1)
    eval_pairs: int = setting("Balanced held-out pairs to measure accuracy on; 0 turns it "
                              "off.", minimum=0)
    candidates: int = setting("Candidate pairs drawn per batch pair, from which the "
                              "balanced batch is picked.", default=4, minimum=1)
    balance: bool = setting("Half satisfied, half violated pairs in every batch, or the "
                            "pairs as drawn.", kind="switch", default=True)
    gnn_hidden: int = setting("R-GCN width.", default=32, minimum=1, cli=False)
    gnn_layers: int = setting("Applications of the shared R-GCN layer.", default=8,
                              minimum=1, cli=False)
    kernel_size: int = setting("Temporal conv kernel.", default=5, cli=False)
    holdout: float = setting("Fraction of episodes held out for the accuracy metrics.",
                             kind="float", default=0.05)
    target: str = setting(
        "What R learns: classifier (BCE on the exact finite-trace verdict; guided by "
        "grad log sigma(R)) or value (MSE on the continuous satisfaction value tanh(rho), rho "
        "the smooth robustness of the window's positions, as LTLDoG's reference; guided by "
        "grad R, stopping once R > 0). Recorded in the checkpoint; ltldog-r picks its guide "
        "from it.", kind="choice", choices=TARGETS, default="classifier")
    value_scale: float = setting(
        "--target value: the value is tanh(rho / VALUE_SCALE), rho in region sizes (a region's "
        "half-width or radius); 4 is one Maze2d-medium cell, so the value still grades windows "
        "a few cells from a region instead of saturating at -1.", kind="float", default=4.0)

    def to_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        d["dim_mults"] = list(self.dim_mults)
        if self.target == "classifier":
            del d["target"]  # absent by default: configs of earlier runs stay as they were
            del d["value_scale"]  # the classifier has no value
        return d

    def model_config(self, plan: OptionDiffusion, propositions: Sequence[str]
                     ) -> RegressorConfig:
        from doppler_cli.models.regressor import RegressorConfig

        pc = plan.config
        return RegressorConfig(obs_dim=pc.obs_dim, act_dim=pc.act_dim, horizon=pc.horizon,
                               n_diffusion_steps=pc.n_diffusion_steps,
                               propositions=tuple(propositions), dim=self.dim,
                               dim_mults=self.dim_mults, kernel_size=self.kernel_size,
                               hidden=self.hidden, gnn_hidden=self.gnn_hidden,
                               gnn_layers=self.gnn_layers, target=self.target)


PRESETS: dict[str, dict[str, Any]] = {
    # Seconds, for tests: two levels of width 8.
    "tiny": dict(batch_size=32, lr=1e-3, steps=200, dim=8, dim_mults=(1, 2), hidden=64,
                 checkpoint_every=100, log_every=10, eval_pairs=256),
    # The 2-core CPU default: LTLDoG's encoder shape (four down-sampling levels) at a quarter
    # of its width. The encoder's convolutions are nearly all of a step's cost, which halves
    # with the width, so width is what the CPU budget buys. lr and steps are not tuned.
    "small": dict(batch_size=128, lr=1e-3, steps=3000, dim=8, dim_mults=(1, 2, 4, 8),
                  hidden=256, checkpoint_every=500, log_every=100, eval_pairs=1024),
    # LTLDoG's regressor scale (dim 32, batch 512, lr 2e-4, 125k steps): for a GPU.
    "paper": dict(batch_size=512, lr=2e-4, steps=125_000, dim=32, dim_mults=(1, 2, 4, 8),
                  hidden=512, checkpoint_every=5000, log_every=100, eval_pairs=2048),
}


def resolve_config(preset: str, overrides: Mapping[str, Any] | None = None
                   ) -> RegressorTrainConfig:
    """The preset's values with the non-None ``overrides`` applied; InputError when invalid."""
    cfg: RegressorTrainConfig = resolve(RegressorTrainConfig, PRESETS, preset, overrides,
                                        "regressor training")
    check_lr(cfg.lr)
    check_holdout(cfg.holdout)
    if not (cfg.value_scale > 0 and math.isfinite(cfg.value_scale)):
        raise InputError(f"--value-scale must be a positive number, got {cfg.value_scale}")
    if cfg.dim % 8:
        raise InputError(f"--dim must be a multiple of 8 (GroupNorm groups), got {cfg.dim}")
    return cfg
