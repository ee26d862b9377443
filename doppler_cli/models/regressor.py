"""LTLDoG-R's satisfaction regressor ``R(x_t, t, φ)`` over noisy long-horizon trajectories.

What ``R`` returns is its config's ``target`` (training: :mod:`doppler_cli.learn.
train_regressor`), for ``x_t ~ q(x_t | x_0)`` under the plan model's own DDPM schedule at
diffusion step ``t``:

* ``classifier`` (the default): the logit of "the CLEAN trajectory x_0 behind the noisy
  ``x_t`` satisfies φ" (BCE on the exact verdict); the ``ltldog-r`` baseline guides with
  ``∇_{x_t} log σ(R(x_t, t, φ))``;
* ``value``: a regression (MSE) of x_0's continuous satisfaction value, the smooth robustness
  score of :mod:`.ltl_score` squashed by tanh (> 0: satisfied), as LTLDoG's reference trains
  its regressor on its DTL value; ``ltldog-r`` then climbs ``∇_{x_t} R`` and stops once R > 0
  (:mod:`doppler_cli.planning.baselines.ltldog_r`).

Either way ``R > 0`` reads as "satisfied".

Architecture (after LTLDoG's ``ValueClassifier``, the down-sampling half of Diffuser's U-Net):

* trajectory encoder: the noisy trajectory in the plan model's normalized units, channels
  layout ``(B, D, H)``, through one level per ``dim_mults`` entry of two residual temporal
  blocks (Conv1d(5) -> GroupNorm -> Mish, the diffusion-time bias added between them; the
  blocks of :mod:`.unet`) and a stride-2 Conv1d down-sampling, then flattened. Flattening
  (not pooling) keeps WHERE in time each feature sits: satisfaction of ``~a U b`` depends on
  the order in which regions are visited, which a pooled feature would lose;
* diffusion-time embedding: sinusoidal -> MLP (the U-Net's), ``dim`` wide;
* formula embedding: the R-GCN root embedding of φ (:class:`.rgcn.FormulaEncoder`, 32 wide, 8
  applications), over the regressor's propositions;
* head: ``Linear([traj, formula, time] -> hidden) -> Mish -> Linear(hidden -> 1)``.

Checkpoint (format ``doppler.regressor/1``, ``torch.load(weights_only=True)``-safe)::

    format, config (RegressorConfig.to_dict()), state_dict, normalizer {"mins", "maxs"} (the
    plan model's), env_id, env_spec, plan {"content_hash", "horizon", "n_diffusion_steps"},
    training (steps, loss, accuracy, inputs with their content hashes), provenance (not
    hashed), content_hash

A regressor is only meaningful for the plan model whose schedule noised its training data and
whose normalizer defines its units: :meth:`LoadedRegressor.check_plan` refuses any other.
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import torch
from torch import Tensor, nn

from doppler_cli.errors import InputError
from doppler_cli.ltl import OPERATOR_VOCABULARY, Formula, parse

from .checkpoint import (
    LoadedCheckpoint,
    build_model,
    checkpoint_payload,
    load_checkpoint,
    rebuild_checkpoint,
    save_checkpoint,
)
from .normalizer import LimitsNormalizer
from .rgcn import FormulaEncoder, FormulaGraphs, GraphTensors
from .unet import N_GROUPS, ResidualTemporalBlock, sinusoidal_embedding

__all__ = [
    "FORMAT",
    "TARGETS",
    "LoadedRegressor",
    "RegressorConfig",
    "SatisfactionRegressor",
    "load_regressor",
    "load_regressor_role",
    "regressor_payload",
    "save_regressor",
]

FORMAT = "doppler.regressor/1"
# What a regressor is trained on (module docstring); learn.regressor_config mirrors it
# without importing torch (a test checks they agree).
TARGETS = ("classifier", "value")


@dataclass(frozen=True)
class RegressorConfig:
    """Everything needed to rebuild a regressor. ``horizon`` and ``n_diffusion_steps`` are the
    plan model's; ``propositions`` fix the formula graph's one-hot vocabulary; ``target`` is
    what the output means (:data:`TARGETS`, module docstring)."""

    obs_dim: int
    act_dim: int
    horizon: int
    n_diffusion_steps: int
    propositions: tuple[str, ...]
    dim: int = 16
    dim_mults: tuple[int, ...] = (1, 2, 4, 8)
    kernel_size: int = 5
    hidden: int = 256
    gnn_hidden: int = 32
    gnn_layers: int = 8
    target: str = "classifier"

    def __post_init__(self) -> None:
        object.__setattr__(self, "propositions", tuple(str(p) for p in self.propositions))
        object.__setattr__(self, "dim_mults", tuple(int(m) for m in self.dim_mults))
        if self.obs_dim < 1 or self.act_dim < 0:
            raise ValueError(f"bad obs_dim/act_dim {self.obs_dim}/{self.act_dim}")
        if self.horizon < 2 or self.n_diffusion_steps < 1:
            raise ValueError("horizon must be >= 2 and n_diffusion_steps >= 1")
        if not self.propositions:
            raise ValueError("propositions must not be empty")
        if self.dim < N_GROUPS or self.dim % N_GROUPS:
            raise ValueError(f"dim must be a multiple of {N_GROUPS} (GroupNorm groups), "
                             f"got {self.dim}")
        if not self.dim_mults or any(m < 1 for m in self.dim_mults):
            raise ValueError(f"dim_mults must be positive, got {list(self.dim_mults)}")
        if self.kernel_size < 1 or self.kernel_size % 2 == 0:
            raise ValueError(f"kernel_size must be odd, got {self.kernel_size}")
        if self.hidden < 1 or self.gnn_hidden < 1 or self.gnn_layers < 1:
            raise ValueError("hidden, gnn_hidden and gnn_layers must be >= 1")
        if self.target not in TARGETS:
            raise ValueError(f"target must be one of {list(TARGETS)}, got {self.target!r}")

    @property
    def transition_dim(self) -> int:
        return self.act_dim + self.obs_dim

    @property
    def encoded_length(self) -> int:
        """Steps left after the down-sampling levels (each halves, rounding up)."""
        n = self.horizon
        for _ in self.dim_mults:
            n = (n + 1) // 2
        return n

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        for key in ("propositions", "dim_mults"):
            d[key] = list(d[key])
        if self.target == "classifier":
            del d["target"]  # absent by default: classifier checkpoints stay as they were
        return d

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> RegressorConfig:
        extra = set(d) - set(cls.__dataclass_fields__)
        if extra:
            raise ValueError(f"unknown regressor config fields {sorted(extra)}")
        return cls(**dict(d))


class SatisfactionRegressor(nn.Module):
    """``R(x_t, t, φ)`` -> logit; see the module docstring. ``normalizer`` (the plan model's)
    defines the input units and travels with the weights."""

    def __init__(self, config: RegressorConfig, normalizer: LimitsNormalizer) -> None:
        super().__init__()
        if normalizer.dim != config.transition_dim:
            raise ValueError(f"normalizer has {normalizer.dim} dims, the regressor expects "
                             f"{config.transition_dim} (act_dim + obs_dim)")
        self.config = config
        self.normalizer = normalizer
        dim = config.dim
        self.time_mlp = nn.Sequential(nn.Linear(dim, dim * 4), nn.Mish(), nn.Linear(dim * 4, dim))
        dims = [config.transition_dim, *(dim * m for m in config.dim_mults)]
        self.levels = nn.ModuleList()
        for c_in, c_out in zip(dims[:-1], dims[1:], strict=True):
            self.levels.append(nn.ModuleList([
                ResidualTemporalBlock(c_in, c_out, dim, config.kernel_size),
                ResidualTemporalBlock(c_out, c_out, dim, config.kernel_size),
                nn.Conv1d(c_out, c_out, 3, stride=2, padding=1),
            ]))
        self.traj_dim = dims[-1] * config.encoded_length
        vocab = len(OPERATOR_VOCABULARY) + len(config.propositions)
        self.encoder = FormulaEncoder(vocab, config.gnn_hidden, config.gnn_layers)
        self.head = nn.Sequential(
            nn.Linear(self.traj_dim + config.gnn_hidden + dim, config.hidden), nn.Mish(),
            nn.Linear(config.hidden, 1))

    def embed(self, graph: GraphTensors) -> Tensor:
        """Formula root embeddings (G, gnn_hidden)."""
        return self.encoder(graph)

    def logits(self, x_t: Tensor, t: Tensor, formula_emb: Tensor) -> Tensor:
        """R (B,) of noisy trajectories ``x_t`` (B, D, H) (normalized, channels layout) at
        diffusion steps ``t`` (B,) or (1,), for formula embeddings (B, E) or (1, E): a logit
        for a classifier, the predicted value for a value regressor."""
        cfg = self.config
        if x_t.ndim != 3 or x_t.shape[1:] != (cfg.transition_dim, cfg.horizon):
            raise ValueError(f"x_t must be (B, {cfg.transition_dim}, {cfg.horizon}), got "
                             f"{tuple(x_t.shape)}")
        b = x_t.shape[0]
        first = self.time_mlp[0].weight
        t_emb = self.time_mlp(sinusoidal_embedding(t.to(x_t.device), cfg.dim).to(first.dtype))
        h = x_t
        for r1, r2, down in self.levels:
            h = r1(h, r1.time_bias(t_emb))
            h = r2(h, r2.time_bias(t_emb))
            h = down(h)
        feats = torch.cat([h.reshape(b, -1), formula_emb.expand(b, -1), t_emb.expand(b, -1)],
                          dim=1)
        return self.head(feats).squeeze(-1)

    def forward(self, x_t: Tensor, t: Tensor, graph: GraphTensors, formula_pos: Tensor
                ) -> Tensor:
        """Logits (B,) for formulas given as a graph batch and each row's graph ``formula_pos``
        (gathered with ``index_select``: its backward sums repeated rows in index order, so
        training is the same bytes at any thread count, as the critic's)."""
        return self.logits(x_t, t, self.embed(graph).index_select(0, formula_pos))

    @torch.no_grad()
    def predict(self, traj_n: Tensor, formulas: Sequence[Formula | str], t: int = 0) -> Tensor:
        """R of normalized trajectories (B, H, D) at step ``t`` (0: clean), one formula per
        row (text or Formula over the regressor's propositions)."""
        dev = self.normalizer.mins.device
        items = [parse(f, self.config.propositions) for f in formulas]
        emb = self.embed(FormulaGraphs(items, self.config.propositions, device=dev).all())
        x = traj_n.to(dev).transpose(1, 2)
        steps = torch.full((x.shape[0],), int(t), dtype=torch.long, device=dev)
        return self.logits(x, steps, emb)

    @torch.no_grad()
    def probability(self, traj_n: Tensor, formulas: Sequence[Formula | str],
                    t: int = 0) -> Tensor:
        """σ(R) of normalized trajectories (B, H, D) at step ``t`` (0: clean), one formula per
        row: a classifier's satisfaction probability."""
        return torch.sigmoid(self.predict(traj_n, formulas, t))


# -- checkpoints --------------------------------------------------------------------------------
def regressor_payload(
    model: SatisfactionRegressor,
    *,
    env_id: str,
    env_spec: Mapping[str, Any],
    plan: Mapping[str, Any],
    training: Mapping[str, Any],
    provenance: Mapping[str, Any] | None,
) -> dict[str, Any]:
    """The checkpoint dict (format ``doppler.regressor/1``) with its content hash. ``plan``:
    ``{"content_hash", "horizon", "n_diffusion_steps"}`` of the plan model it was trained for."""
    return checkpoint_payload(FORMAT, config=model.config.to_dict(),
                              state_dict=model.state_dict(),
                              normalizer=model.normalizer.to_state(), env_id=env_id,
                              env_spec=env_spec, extra={"plan": dict(plan)}, training=training,
                              provenance=provenance)


# Kept by name: what the trainer and the tests call.
save_regressor = save_checkpoint


@dataclass(kw_only=True)
class LoadedRegressor(LoadedCheckpoint):
    """A loaded regressor checkpoint: the model (eval mode), the plan model it was trained
    for (``{"content_hash", "horizon", "n_diffusion_steps"}``) and its metadata."""

    model: SatisfactionRegressor
    plan: dict[str, Any]

    @property
    def config(self) -> RegressorConfig:
        return self.model.config

    @property
    def target(self) -> str:
        """What the regressor was trained on: ``classifier`` or ``value`` (:data:`TARGETS`)."""
        return self.model.config.target

    @property
    def trained_with(self) -> dict[str, str | None]:
        """``{role: content hash}`` of the models this one is only valid with."""
        return {"plan": self.plan.get("content_hash")}

    def check_compatible(self, loaded: Mapping[str, Any]) -> None:
        """``planning.methods.load_models``' hook: refuse a run folder whose plan model is
        not this regressor's (:meth:`check_plan`)."""
        if "plan" in loaded:
            self.check_plan(loaded["plan"])

    def check_plan(self, plan: Any) -> None:
        """Refuse (InputError, exit 2) a plan model (a ``LoadedDiffusion``) other than the one
        this regressor was trained for: its schedule noised the training data and its
        normalizer defines the units, so any other model would be guided by noise."""
        cfg, pc = self.config, plan.model.config
        if plan.env_id != self.env_id:
            raise InputError(f"regressor is for env '{self.env_id}', the plan model for "
                             f"'{plan.env_id}'", path=str(self.path))
        if (pc.horizon, pc.n_diffusion_steps, pc.obs_dim, pc.act_dim) != (
                cfg.horizon, cfg.n_diffusion_steps, cfg.obs_dim, cfg.act_dim):
            raise InputError(
                f"regressor expects plans of horizon {cfg.horizon} with {cfg.n_diffusion_steps} "
                f"diffusion steps (obs_dim {cfg.obs_dim}, act_dim {cfg.act_dim}); the plan model "
                f"has horizon {pc.horizon}, {pc.n_diffusion_steps} steps ({pc.obs_dim}, "
                f"{pc.act_dim})", path=str(self.path))
        want = self.plan.get("content_hash")
        if want and plan.content_hash and want != plan.content_hash:
            raise InputError(f"regressor was trained for plan model {want}, not "
                             f"{plan.content_hash} (retrain it with --plan on this model)",
                             path=str(self.path))


def _build_regressor(payload: Mapping[str, Any]) -> SatisfactionRegressor:
    model = build_model(payload, RegressorConfig, SatisfactionRegressor)
    if not isinstance(payload.get("plan"), Mapping):
        raise KeyError("plan")
    return model


def regressor_from_payload(payload: Mapping[str, Any], *, where: str = "<checkpoint>"
                           ) -> SatisfactionRegressor:
    """Rebuild the regressor of a checkpoint dict (CPU, eval mode)."""
    return rebuild_checkpoint(payload, fmt=FORMAT, what="regressor", build=_build_regressor,
                              where=where)


def load_regressor(path: str | os.PathLike[str], *, device: str | torch.device = "cpu",
                   env_id: str | None = None) -> LoadedRegressor:
    """Load a regressor checkpoint (``torch.load(weights_only=True)``); with ``env_id`` given,
    refuse (InputError, exit 2) one trained for another env."""
    model, payload, meta = load_checkpoint(path, fmt=FORMAT, what="regressor",
                                           build=_build_regressor, env_id=env_id,
                                           env_noun="regressor")
    for prm in model.parameters():  # guidance differentiates the input, never the weights
        prm.requires_grad_(False)
    return LoadedRegressor(model=model.to(device), plan=dict(payload["plan"]), **meta)


def load_regressor_role(path: Path, device: str, env_id: str | None) -> LoadedRegressor:
    """The model-role loader (``planning.methods.register_model_role``)."""
    return load_regressor(path, device=device, env_id=env_id)
