"""The option critic Q(s, φ, o) (Algorithm 1): twin MLP critics over state, option, formula.

``Q(s, φ, o) = MLP([s, flatten(o), gnn(φ)])`` with hidden layers 256-256 (ReLU) and an R-GCN
formula embedding (:mod:`.rgcn`). Two value heads form a :class:`TwinCritic`; target networks
are deep copies updated by :func:`polyak_update`.

By default the two heads share one formula encoder (``shared_encoder=True``): the embedding
is a feature of φ, not a value estimate; what the clipped double-Q minimum needs to be
independent are the value heads, which are separate networks with separate initializations
(as with the shared image encoder of SAC-AE/DrQ). Sharing halves the R-GCN work, which is
most of a CPU training step; ``shared_encoder=False`` gives each head its own encoder.

Inputs, all in the diffusion model's normalized units (its limits normalizer, stored in the
critic), so the critic sees exactly what the sampler produces and the target smoothing noise
(σ 0.02, clip 0.05) has the same meaning on every axis:

* **state** ``s``: every obs dimension (maze2d: x, y, vx, vy; PushT: agent and block pose;
  quadruped: pose and velocities). Position decides the labels; velocity decides which
  options can follow from here (the diffusion model conditions on the full obs, and a point
  mass moving fast toward a region cannot avoid it); PushT's block pose *is* the task state.
  Dropping dims would make Q average over states the planner can tell apart.
* **option** ``o``: the obs of steps 1..k of the option trajectory, flattened (k x obs_dim).
  Step 0 is the start state itself (inpainted); actions are left out by default
  (``option_actions=False``) because options are executed by tracking their *states* (DESIGN
  §6.4) and labels depend on states only; the dataset's actions carry the collector's
  exploration noise, which the critic would otherwise have to learn to ignore. With
  ``option_actions=True`` the actions of steps 0..k-1 are appended (the paper's
  ``o = (a_t, s_{t+1})``).
  ``option_dims`` keeps only some obs dims of the option's rows (the state keeps all): on
  PushT the agent's path (dims 0, 1), which is what the tracking controller executes and what
  the labels depend on. The option model's imagined block motion is not a prediction the
  critic can trust there: the candidates that really pushed most imagined no gain at all
  (``bench/decisions.py --push-rule oracle``). A critic that reads the agent's path from the
  real block pose in ``s`` must learn the push from the data's real windows instead; at the
  small preset it pushed less than the one that reads the full rows (docs/experiments/pusht.md,
  "a critic that reads only the agent's path"), so ``stages/pusht.sh`` keeps all.
* **option labels** (``option_labels``, ``train-critic --option-labels``; off by default):
  the labels of the option's imagined rows 1..k (the labelling function, a region spec, is
  stored in the config), appended to the option's features as 3 numbers per proposition p:
  the fraction of the k steps where p holds, how early it first holds ((k − j + 1) / k for
  the first row j = 1..k where it holds, 0 if never) and whether it holds at row k
  (:func:`label_features`). Why this and not the progressed formula's embedding: the reward
  the critic learns is a function of exactly these labels, and the critic otherwise has to
  infer "enters ``b``" against "stays in free space" from k flattened states, the distinction
  it misses most (docs/experiments/critic-choices.md); "first" gives the order in which an
  option enters two regions, which an Until cares about ("reach b before c"), and "last"
  which region the next option starts in. It is one function of the option's rows in every
  path (training windows, bank and fresh target proposals, held-out pairs, the previews, the
  planner's :func:`score`), because it lives in :meth:`TwinCritic.option_features`; a
  progressed-formula feature would need φ in that function (the bank's proposals would have
  to be re-labelled per drawn φ_k) and a formula progression per candidate at planning time.
  The labels are of the rows in data units (the normalized rows mapped back through the
  critic's normalizer) and are step functions: nothing flows back through them, and the
  target smoothing noise perturbs the trajectory part only.
* **formula** ``φ``: the root embedding of its graph (32 dims).

**Known reward** (``known_reward``, ``train-critic --known-reward``; off by default): the
option's LTL reward is a known function of φ and the option's labels (the paper's
r_Ψ(s, φ, o) = Σ_t γ^t r_t over the progression of φ along the labels of rows 1..k), so the
critic computes it instead of learning it: ``Q(s, φ, o) = r_Ψ + (1 − end) · H(s, φ, o)``, where
H is the network above and ``end`` is 1 when φ progressed along the option is ``false`` (or
``true`` on an env without a task reward: the episode is over and nothing follows). Algorithm
1's loss, targets and argmax are unchanged; only the function class of Q is: the part of Q that
the labelling function determines is exact, and H learns what follows the option (γ^k V at s_k,
and the task reward where there is one). Training computes r_Ψ of the data windows from the
closure's table and of the target proposals from their labels
(``learn.critic_targets.bellman_targets``); the planner's :func:`score` progresses any formula
along each candidate's imagined labels (:func:`known_progressions`). It needs ``option_labels``
(the labeller) and the option's full rows (``option_dims`` unset), from which a proposal's
labels are read back (:meth:`TwinCritic.option_truth`).

**The formula the option leaves** (``next_formula``, ``train-critic --next-formula``; off by
default; needs ``known_reward``): H also reads the embedding of φ_k, φ progressed along the
option's labels, through its own first-layer part. What follows an option is γ^k V(s_k, φ_k):
H otherwise has to infer from (φ, the labels) which formula the option leaves, which the
progression already knows, and an option that reaches a formula's intermediate region earns
no reward, so only H can tell it from one that reaches nothing. φ_k is the progression
``known_reward`` computes in every path (the table's next formula for the data windows, the
closure's progression of the target proposals' labels, :func:`known_progressions` at planning
time); where the option ends the episode (φ_k false, or true where true ends it) H is
multiplied by 0 and φ_k's embedding has no effect.

The first layer is split into state / option / formula parts (the same function as one
Linear on the concatenation, initialized like it), so scoring M options of one (s, φ)
computes the state and formula parts once and broadcasts them.

Planner API: :func:`load_critic` then :func:`score`.
"""

from __future__ import annotations

import copy
import math
import os
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass
from functools import cached_property
from typing import Any

import numpy as np
import torch
from torch import Tensor, nn

from doppler_cli.envs.regions import RegionSpec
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

__all__ = [
    "FORMAT",
    "CriticConfig",
    "LoadedCritic",
    "QNetwork",
    "TwinCritic",
    "critic_payload",
    "embed_each",
    "known_progressions",
    "label_features",
    "load_critic",
    "make_target",
    "polyak_update",
    "save_critic",
    "score",
    "with_known",
]

FORMAT = "doppler.critic/1"
SCORE_MODES = ("q1", "min", "mean")


@dataclass(frozen=True)
class CriticConfig:
    """Everything needed to rebuild a critic. ``horizon`` = k+1 rows, as the diffusion
    model's; ``propositions`` fix the formula graph's one-hot vocabulary."""

    obs_dim: int
    act_dim: int
    horizon: int
    propositions: tuple[str, ...]
    hidden: tuple[int, ...] = (256, 256)
    gnn_hidden: int = 32
    gnn_layers: int = 8
    option_actions: bool = False
    shared_encoder: bool = True
    # The obs dims of the option's rows the critic sees (None: all of them).
    option_dims: tuple[int, ...] | None = None
    # The region spec (RegionSpec.to_dict()) whose labels of the option's rows 1..k are
    # appended to its features (label_features); None: none (checkpoints of earlier runs).
    option_labels: dict[str, Any] | None = None
    # ``{"gamma": γ, "true_terminal": bool}``: Q = r_Ψ + (1 − end) H with the LTL option
    # reward computed (module docstring); None: Q is the network's output (earlier runs).
    known_reward: dict[str, Any] | None = None
    # H also reads the embedding of φ_k, φ progressed along the option (module docstring);
    # needs known_reward. False: checkpoints of earlier runs.
    next_formula: bool = False

    def __post_init__(self) -> None:
        object.__setattr__(self, "propositions", tuple(str(p) for p in self.propositions))
        object.__setattr__(self, "hidden", tuple(int(h) for h in self.hidden))
        if self.option_dims is not None:
            dims = tuple(int(d) for d in self.option_dims)
            object.__setattr__(self, "option_dims", dims)
            if not dims or len(set(dims)) != len(dims) or not all(
                    0 <= d < self.obs_dim for d in dims):
                raise ValueError(f"option_dims must be distinct obs dims in [0, "
                                 f"{self.obs_dim}), got {list(dims)}")
        if self.obs_dim < 1 or self.act_dim < 0:
            raise ValueError(f"bad obs_dim/act_dim {self.obs_dim}/{self.act_dim}")
        if self.horizon < 2:
            raise ValueError(f"horizon must be >= 2, got {self.horizon}")
        if not self.propositions:
            raise ValueError("propositions must not be empty")
        if not self.hidden or any(h < 1 for h in self.hidden):
            raise ValueError(f"hidden sizes must be positive, got {self.hidden}")
        if self.gnn_hidden < 1 or self.gnn_layers < 1:
            raise ValueError("gnn_hidden and gnn_layers must be >= 1")
        if self.option_labels is not None:
            spec = self.region_spec
            assert spec is not None
            if max(spec.position_dims) >= self.obs_dim and self.obs_dim != 2:
                raise ValueError(f"option_labels' regions read obs dims "
                                 f"{list(spec.position_dims)}, the obs has {self.obs_dim}")
        if self.known_reward is not None:
            kr = dict(self.known_reward)
            if set(kr) != {"gamma", "true_terminal"}:
                raise ValueError(f"known_reward must have gamma and true_terminal, got "
                                 f"{sorted(kr)}")
            if not 0.0 < float(kr["gamma"]) <= 1.0:
                raise ValueError(f"known_reward gamma must be in (0, 1], got {kr['gamma']}")
            if self.option_labels is None or self.option_dims is not None:
                raise ValueError("known_reward needs option_labels (the labeller) and the "
                                 "option's full rows (no option_dims)")
            object.__setattr__(self, "known_reward",
                               {"gamma": float(kr["gamma"]),
                                "true_terminal": bool(kr["true_terminal"])})
        object.__setattr__(self, "next_formula", bool(self.next_formula))
        if self.next_formula and self.known_reward is None:
            raise ValueError("next_formula needs known_reward (its progression gives φ_k)")

    @cached_property
    def region_spec(self) -> RegionSpec | None:
        """The labeller of ``option_labels`` (None without them)."""
        if self.option_labels is None:
            return None
        return RegionSpec.from_dict(dict(self.option_labels), source="critic option_labels")

    @property
    def label_dim(self) -> int:
        """Option features that are labels: 3 per proposition with ``option_labels``, else 0."""
        spec = self.region_spec
        return 0 if spec is None else 3 * len(spec.regions)

    @property
    def k(self) -> int:
        """Steps an option executes."""
        return self.horizon - 1

    @property
    def transition_dim(self) -> int:
        return self.act_dim + self.obs_dim

    @property
    def state_dim(self) -> int:
        return self.obs_dim

    @property
    def option_dim(self) -> int:
        seen = self.obs_dim if self.option_dims is None else len(self.option_dims)
        per_step = seen + (self.act_dim if self.option_actions else 0)
        return self.k * per_step + self.label_dim

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["propositions"] = list(self.propositions)
        d["hidden"] = list(self.hidden)
        if self.option_dims is None:
            del d["option_dims"]  # checkpoints from before the field rebuild as they were
        else:
            d["option_dims"] = list(self.option_dims)
        if self.option_labels is None:
            del d["option_labels"]  # checkpoints from before the field rebuild as they were
        if self.known_reward is None:
            del d["known_reward"]  # checkpoints from before the field rebuild as they were
        if not self.next_formula:
            del d["next_formula"]  # checkpoints from before the field rebuild as they were
        return d

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> CriticConfig:
        extra = set(d) - set(cls.__dataclass_fields__)
        if extra:
            raise ValueError(f"unknown critic config fields {sorted(extra)}")
        return cls(**dict(d))


class QNetwork(nn.Module):
    """One value head: the MLP over [state, option, formula embedding] (and the embedding of
    φ_k with ``next_formula``)."""

    def __init__(self, config: CriticConfig) -> None:
        super().__init__()
        h = config.hidden
        self.state_in = nn.Linear(config.state_dim, h[0])
        self.option_in = nn.Linear(config.option_dim, h[0], bias=False)
        self.formula_in = nn.Linear(config.gnn_hidden, h[0], bias=False)
        self.next_in = (nn.Linear(config.gnn_hidden, h[0], bias=False)
                        if config.next_formula else None)
        # Initialize the split layer like ONE Linear over the concatenated input would be.
        parts = [self.state_in, self.option_in, self.formula_in]
        fan_in = config.state_dim + config.option_dim + config.gnn_hidden
        if self.next_in is not None:
            parts.append(self.next_in)
            fan_in += config.gnn_hidden
        bound = 1.0 / math.sqrt(fan_in)
        for lin in parts:
            nn.init.uniform_(lin.weight, -bound, bound)
        nn.init.uniform_(self.state_in.bias, -bound, bound)
        layers: list[nn.Module] = []
        for a, b in zip(h, h[1:], strict=False):
            layers += [nn.ReLU(), nn.Linear(a, b)]
        layers += [nn.ReLU(), nn.Linear(h[-1], 1)]
        self.trunk = nn.Sequential(*layers)

    def value(self, state: Tensor, option: Tensor, formula_emb: Tensor,
              next_emb: Tensor | None = None) -> Tensor:
        """Q for broadcastable ``state`` (..., S), ``option`` (..., O), ``formula_emb``
        (..., E) -> (...). E.g. (B, 1, S), (B, M, O), (B, 1, E) -> (B, M). ``next_emb``
        (..., E): φ_k's embedding, required exactly when the config has ``next_formula``."""
        z = self.state_in(state) + self.option_in(option) + self.formula_in(formula_emb)
        if (next_emb is None) != (self.next_in is None):
            raise ValueError("next_emb (φ_k's embedding) is needed exactly when the critic "
                             "has next_formula")
        if self.next_in is not None:
            z = z + self.next_in(next_emb)
        return self.trunk(z).squeeze(-1)

    forward = value


class TwinCritic(nn.Module):
    """Q1 and Q2 plus the normalizer (the diffusion model's) that defines their units."""

    def __init__(self, config: CriticConfig, normalizer: LimitsNormalizer) -> None:
        super().__init__()
        if normalizer.dim != config.transition_dim:
            raise ValueError(f"normalizer has {normalizer.dim} dims, the critic expects "
                             f"{config.transition_dim} (act_dim + obs_dim)")
        self.config = config
        self.normalizer = normalizer
        vocab = len(OPERATOR_VOCABULARY) + len(config.propositions)
        self.encoders = nn.ModuleList(
            FormulaEncoder(vocab, config.gnn_hidden, config.gnn_layers)
            for _ in range(1 if config.shared_encoder else 2))
        self.q1 = QNetwork(config)
        self.q2 = QNetwork(config)

    # -- units --------------------------------------------------------------------------------
    def normalize_obs(self, obs: Tensor) -> Tensor:
        """Obs (..., obs_dim) in data units -> the critic's state input."""
        a = self.config.act_dim
        lo, hi = self.normalizer.mins[a:], self.normalizer.maxs[a:]
        return (obs - lo) / (hi - lo) * 2.0 - 1.0

    def option_features(self, traj_n: Tensor) -> Tensor:
        """Normalized option trajectories (..., H, D) -> (..., option_dim): obs of steps
        1..k flattened, only ``option_dims`` of them where set (plus actions of steps 0..k-1
        with ``option_actions``)."""
        cfg = self.config
        if traj_n.shape[-2:] != (cfg.horizon, cfg.transition_dim):
            raise ValueError(f"options must be (..., {cfg.horizon}, {cfg.transition_dim}), got "
                             f"{tuple(traj_n.shape)}")
        obs = traj_n[..., 1:, cfg.act_dim:]
        if cfg.option_dims is not None:
            obs = obs[..., list(cfg.option_dims)]
        lead = traj_n.shape[:-2]
        if not cfg.option_actions:
            feats = obs.reshape(*lead, -1)
        else:
            act = traj_n[..., :-1, :cfg.act_dim]
            feats = torch.cat([obs.reshape(*lead, -1), act.reshape(*lead, -1)], dim=-1)
        if cfg.region_spec is None:
            return feats
        rows = self.unnormalize_obs(traj_n[..., 1:, cfg.act_dim:].detach())
        return torch.cat([feats, label_features(label_rows(cfg.region_spec, rows))], dim=-1)

    def option_truth(self, feats: Tensor) -> Tensor:
        """The labels (..., k, P) bool of the rows 1..k inside option features (..., O): the
        rows read back from the features (``option_dims`` unset, so every obs dim is there) in
        data units, labelled by ``option_labels``' regions, as :meth:`option_features` labels
        them."""
        cfg = self.config
        if cfg.region_spec is None or cfg.option_dims is not None:
            raise ValueError("option_truth needs option_labels and the option's full rows")
        rows = feats[..., :cfg.k * cfg.obs_dim].detach()
        rows = rows.reshape(*feats.shape[:-1], cfg.k, cfg.obs_dim)
        # Only the position dims are labelled: map just those back to data units (the same
        # elementwise arithmetic as unnormalize_obs), then label them as 2-D rows.
        dims = list(cfg.region_spec.position_dims) if cfg.obs_dim != 2 else [0, 1]
        a = cfg.act_dim
        lo = self.normalizer.mins[a:][dims]
        hi = self.normalizer.maxs[a:][dims]
        return label_rows(cfg.region_spec, (rows[..., dims] + 1.0) * 0.5 * (hi - lo) + lo)

    def unnormalize_obs(self, obs_n: Tensor) -> Tensor:
        """The critic's normalized obs (..., obs_dim) -> data units (the normalizer's
        inverse)."""
        a = self.config.act_dim
        lo, hi = self.normalizer.mins[a:], self.normalizer.maxs[a:]
        return (obs_n + 1.0) * 0.5 * (hi - lo) + lo

    # -- values -------------------------------------------------------------------------------
    def forward(self, state: Tensor, option: Tensor, graph: GraphTensors,
                formula_pos: Tensor, next_pos: Tensor | None = None) -> tuple[Tensor, Tensor]:
        """(Q1, Q2) of normalized states (B, S), option features (B, O), formulas as a graph
        batch with each row's graph number ``formula_pos`` (B,) (and φ_k's, ``next_pos``,
        with ``next_formula``)."""
        e1, e2 = self.embed(graph)
        # e[formula_pos] as index_select: rows repeat, and its backward (index_add_) sums
        # them in row order at any thread count (advanced indexing's sums in thread order).
        n1 = n2 = None
        if next_pos is not None:
            n1, n2 = e1.index_select(0, next_pos), e2.index_select(0, next_pos)
        return (self.q1.value(state, option, e1.index_select(0, formula_pos), n1),
                self.q2.value(state, option, e2.index_select(0, formula_pos), n2))

    def embed(self, graph: GraphTensors) -> tuple[Tensor, Tensor]:
        """Formula embeddings (G, E) for Q1 and Q2 (the same tensor when shared)."""
        e1 = self.encoders[0](graph)
        return e1, (e1 if len(self.encoders) == 1 else self.encoders[1](graph))

    def embed1(self, graph: GraphTensors) -> Tensor:
        """Formula embeddings (G, E) for Q1 only."""
        return self.encoders[0](graph)


# -- option labels (``option_labels``) ------------------------------------------------------------
def label_rows(spec: RegionSpec, obs: Tensor) -> Tensor:
    """Truth (..., P) bool of obs rows (..., obs_dim) in data units: ``spec.label`` in torch,
    on the rows' device (the same tests, in float64: boxes ``|d| <= half`` per axis, circles
    ``|d|² <= r²``; the position is ``position_dims``, or the rows themselves when they are 2-D
    positions)."""
    xy = obs if obs.shape[-1] == 2 else obs[..., list(spec.position_dims)]
    xy = xy.to(torch.float64)
    # Per axis, not a reduction over the last dim of 2 (several times slower in torch; a
    # two-term sum is the same float either way).
    x, y = xy[..., 0], xy[..., 1]
    out = []
    for r in spec.regions:
        dx, dy = x - float(r.center[0]), y - float(r.center[1])
        if r.kind == "box":
            assert r.half is not None
            out.append((dx.abs() <= r.half[0]) & (dy.abs() <= r.half[1]))
        else:
            assert r.radius is not None
            out.append(dx * dx + dy * dy <= r.radius ** 2)
    return torch.stack(out, dim=-1)


def label_features(truth: Tensor) -> Tensor:
    """Per-proposition features of an option's labels: truth (..., k, P) of rows 1..k ->
    (..., 3P) float32 ``[fraction (P), first (P), last (P)]``: the fraction of the k rows where
    p holds; (k − j + 1) / k for the first row j where it holds (1 at row 1, 1/k at row k, 0 if
    never); 1 where it holds at row k (the module docstring says why these)."""
    t = truth.to(torch.float32)
    k = t.shape[-2]
    early = torch.arange(k, 0, -1, dtype=torch.float32, device=t.device) / k  # row j: (k-j+1)/k
    first = (t * early[:, None]).amax(dim=-2)
    return torch.cat([t.mean(dim=-2), first, t[..., -1, :]], dim=-1)


# -- the known reward (``known_reward``) --------------------------------------------------------
def with_known(h: Tensor, reward: Tensor, free: Tensor) -> Tensor:
    """Q = r_Ψ + free · H: the network's output ``h`` completed by the computed option reward
    and ``free`` = 1 − end (module docstring), all broadcastable."""
    return reward + free * h


def known_progressions(config: CriticConfig, formulas: Sequence[Formula], truth: np.ndarray
                       ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(r_Ψ, free, φ_k)`` of options under their formulas, by LTL progression: ``truth``
    (N, ..., k, P) bool labels of each option's rows 1..k, ``formulas`` N (one per leading
    row, any formula over the critic's propositions); ``r_Ψ = Σ_t γ^t r_t``
    (:func:`doppler_cli.ltl.option_reward`) float32, ``free`` float32 0 where φ progressed
    along the option ends the episode (``false``, or ``true`` where ``true_terminal``), else 1,
    and φ_k an object array of the formulas φ progressed along each option (all shaped
    (N, ...))."""
    from doppler_cli.ltl import FALSE, TRUE, option_reward

    kr = config.known_reward
    if kr is None:
        raise ValueError("the critic has no known_reward")
    gamma, true_end = float(kr["gamma"]), bool(kr["true_terminal"])
    props = np.asarray(config.propositions)
    t = np.asarray(truth, dtype=bool)
    if t.ndim < 3 or len(formulas) != t.shape[0] or t.shape[-1] != len(props):
        raise ValueError(f"truth must be (N={len(formulas)}, ..., k, {len(props)}), got "
                         f"{t.shape}")
    lead = t.shape[:-2]
    flat = t.reshape(t.shape[0], -1, *t.shape[-2:])
    reward = np.zeros(flat.shape[:2], dtype=np.float32)
    free = np.ones(flat.shape[:2], dtype=np.float32)
    nxt = np.empty(flat.shape[:2], dtype=object)
    memo: dict[tuple[Formula, bytes], tuple[float, float, Formula]] = {}
    for i, phi in enumerate(formulas):
        for j in range(flat.shape[1]):
            rows = flat[i, j]
            key = (phi, np.packbits(rows).tobytes())
            if key not in memo:
                r, _, last = option_reward(phi, [props[row].tolist() for row in rows], gamma)
                end = last is FALSE or (last is TRUE and true_end)
                memo[key] = (r, 0.0 if end else 1.0, last)
            reward[i, j], free[i, j], nxt[i, j] = memo[key]
    return reward.reshape(lead), free.reshape(lead), nxt.reshape(lead)


@torch.no_grad()
def embed_each(critic: TwinCritic, formulas: Sequence[Formula] | np.ndarray) -> Tensor:
    """Q1's formula embeddings (*shape, E) of ``formulas`` (a sequence, or an object array of
    any shape), on the critic's device; each distinct formula is encoded once."""
    shape = formulas.shape if isinstance(formulas, np.ndarray) else (len(formulas),)
    flat = list(formulas.reshape(-1)) if isinstance(formulas, np.ndarray) else list(formulas)
    number: dict[Formula, int] = {}
    rows = [number.setdefault(f, len(number)) for f in flat]
    dev = critic.normalizer.mins.device
    emb = critic.embed1(FormulaGraphs(list(number), critic.config.propositions,
                                      device=dev).all())
    return emb[torch.as_tensor(rows, dtype=torch.long, device=dev)].view(*shape, -1)


def make_target(critic: TwinCritic) -> TwinCritic:
    """A frozen copy for the target networks."""
    target = copy.deepcopy(critic)
    for p in target.parameters():
        p.requires_grad_(False)
    return target.eval()


@torch.no_grad()
def polyak_update(target: nn.Module, online: nn.Module, tau: float) -> None:
    """target <- tau * online + (1 - tau) * target, for parameters (buffers copied)."""
    t_params = [p for p in target.parameters()]
    o_params = [p.detach() for p in online.parameters()]
    torch._foreach_lerp_(t_params, o_params, float(tau))
    for tb, ob in zip(target.buffers(), online.buffers(), strict=True):
        tb.copy_(ob)


# -- scoring (the planner's entry point) ---------------------------------------------------------
@torch.no_grad()
def score(
    critic: TwinCritic,
    states: Tensor | np.ndarray,
    formulas: Formula | str | Sequence[Formula | str],
    options: Tensor | np.ndarray,
    *,
    normalized: bool = False,
    which: str = "q1",
) -> Tensor:
    """Q(s, φ, o) of options, on the critic's device.

    ``states`` (N, obs_dim); ``formulas`` one formula for all rows or a sequence of N
    (Formula or text over the critic's propositions; any formula, not only closure rows);
    ``options`` (N, H, D) or (N, M, H, D) trajectories of ``[action, obs]`` steps as the
    diffusion sampler returns them. Data units unless ``normalized`` (then states and options
    are both in the normalizer's [-1, 1] units). Returns (N,) or (N, M). ``which``: ``q1``
    (what Algorithm 1 returns), ``min`` (the clipped double-Q value) or ``mean``.
    """
    if which not in SCORE_MODES:
        raise ValueError(f"which must be one of {SCORE_MODES}, got {which!r}")
    dev = critic.normalizer.mins.device
    s = torch.as_tensor(states, dtype=torch.float32, device=dev)
    o = torch.as_tensor(options, dtype=torch.float32, device=dev)
    if s.ndim != 2 or s.shape[1] != critic.config.obs_dim:
        raise ValueError(f"states must be (N, {critic.config.obs_dim}), got {tuple(s.shape)}")
    multi = o.ndim == 4
    if o.ndim not in (3, 4) or o.shape[0] != s.shape[0]:
        raise ValueError(f"options must be (N, H, D) or (N, M, H, D) with N = {s.shape[0]}, "
                         f"got {tuple(o.shape)}")
    if not normalized:
        s = critic.normalize_obs(s)
        o = critic.normalizer.normalize(o)
    feats = critic.option_features(o)
    props = critic.config.propositions
    if isinstance(formulas, (str, Formula)):
        items = [parse(formulas, props)] * s.shape[0]
    else:
        items = [parse(f, props) for f in formulas]
        if len(items) != s.shape[0]:
            raise ValueError(f"got {len(items)} formulas for {s.shape[0]} states")
    cfg = critic.config
    nxt_f = None
    if cfg.known_reward is not None:
        r_np, free_np, nxt_f = known_progressions(cfg, items,
                                                  critic.option_truth(feats).cpu().numpy())
        reward, free = torch.as_tensor(r_np, device=dev), torch.as_tensor(free_np, device=dev)
    number: dict[Formula, int] = {}
    rows = [number.setdefault(f, len(number)) for f in items]  # each distinct formula once
    nxt_pos = None
    if cfg.next_formula:  # φ_k's embeddings come from the same graph batch
        assert nxt_f is not None
        nxt_rows = [number.setdefault(f, len(number)) for f in nxt_f.reshape(-1)]
        nxt_pos = torch.as_tensor(nxt_rows, dtype=torch.long, device=dev).view(nxt_f.shape)
    distinct = list(number)
    pos = torch.as_tensor(rows, dtype=torch.long, device=dev)
    graph = FormulaGraphs(distinct, props, device=dev).all()
    was_training = critic.training
    critic.eval()
    try:
        e1, e2 = critic.embed(graph) if which != "q1" else (critic.embed1(graph), None)
        if multi:
            s, f1 = s[:, None, :], e1[pos][:, None, :]
        else:
            f1 = e1[pos]
        q1 = critic.q1.value(s, feats, f1, None if nxt_pos is None else e1[nxt_pos])
        if cfg.known_reward is not None:
            q1 = with_known(q1, reward, free)
        if which == "q1":
            return q1
        assert e2 is not None
        q2 = critic.q2.value(s, feats, e2[pos][:, None, :] if multi else e2[pos],
                             None if nxt_pos is None else e2[nxt_pos])
        if cfg.known_reward is not None:
            q2 = with_known(q2, reward, free)
        return torch.minimum(q1, q2) if which == "min" else 0.5 * (q1 + q2)
    finally:
        critic.train(was_training)


# -- checkpoints --------------------------------------------------------------------------------
def critic_payload(
    critic: TwinCritic,
    *,
    env_id: str,
    env_spec: Mapping[str, Any],
    training: Mapping[str, Any],
    provenance: Mapping[str, Any] | None,
) -> dict[str, Any]:
    """The checkpoint dict (format ``doppler.critic/1``) with its content hash::

        format, config (CriticConfig.to_dict()), state_dict (online Q1, Q2 and the normalizer),
        normalizer {"mins", "maxs"}, env_id, env_spec, training (steps, losses, the closure,
        diffusion checkpoint and dataset with their content hashes), provenance, content_hash
    """
    return checkpoint_payload(FORMAT, config=critic.config.to_dict(),
                              state_dict=critic.state_dict(),
                              normalizer=critic.normalizer.to_state(), env_id=env_id,
                              env_spec=env_spec, training=training, provenance=provenance)


# Kept by name: what the trainer and the tests call.
save_critic = save_checkpoint


@dataclass(kw_only=True)
class LoadedCritic(LoadedCheckpoint):
    """A loaded critic checkpoint: the twin critic (eval mode) and its metadata."""

    critic: TwinCritic

    @property
    def config(self) -> CriticConfig:
        return self.critic.config


def _build_critic(payload: Mapping[str, Any]) -> TwinCritic:
    return build_model(payload, CriticConfig, TwinCritic)


def critic_from_payload(payload: Mapping[str, Any], *, where: str = "<checkpoint>"
                        ) -> TwinCritic:
    """Rebuild the twin critic of a checkpoint dict (CPU, eval mode)."""
    return rebuild_checkpoint(payload, fmt=FORMAT, what="critic", build=_build_critic,
                              where=where)


def load_critic(path: str | os.PathLike[str], *, device: str | torch.device = "cpu",
                env_id: str | None = None) -> LoadedCritic:
    """Load a critic checkpoint (``torch.load(weights_only=True)``); with ``env_id`` given,
    refuse (InputError, exit 2) a critic trained for another env."""
    critic, _, meta = load_checkpoint(path, fmt=FORMAT, what="critic", build=_build_critic,
                                      env_id=env_id, env_noun="critic")
    return LoadedCritic(critic=critic.to(device), **meta)
