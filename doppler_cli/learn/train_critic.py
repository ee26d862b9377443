"""Training the option critic (Algorithm 1): presets, target proposals, the loop, resume, DDP.

One step, for a batch of B transitions ``(s_0, φ, o, r, s_k, φ_k, done)``:

1. windows drawn uniformly from the training episodes (k+1 rows each; the option ``o`` is
   the window itself, see ``models.critic`` for what enters), formulas φ drawn uniformly
   from the non-terminal rows of the training closure;
2. ``r``, ``done``, ``φ_k`` from a :class:`~doppler_cli.learn.transitions.TransitionTable`
   built once at the start (label convention: ``learn.transitions``); on an env with a task
   reward (PushT) ``r`` adds ``task_reward_weight · (R(s_k) − R(s_0))``, φ = ``true`` joins
   the drawn formulas and is terminal only once the task is done (``learn.transitions``);
3. M target proposals at ``s_k`` (a :class:`TargetSource`), the best by the target Q1,
   smoothed by clipped noise (σ 0.02, clip 0.05, normalized units, then clipped to [-1, 1]);
4. ``y = r + γ^k (1 − done) min(Q1', Q2')`` (:func:`td_targets`), loss
   ``(Q1 − y)² + (Q2 − y)²``, one Adam step on both critics;
5. Polyak ``τ = 0.005`` on the target networks every ``target_every`` = 2 steps.

Formula embeddings: the closure is one DAG of its distinct sub-formulas (``models.rgcn``),
encoded whole once per step by the online encoder (for the φ's) and once by the target
encoder (for the φ_k's); each row gathers its formula's root.

**Target sources** (``--targets``):

* ``fresh`` -- sample M options at every ``s_k`` of every batch (the reference; B x M
  diffusion samples per step, tens of seconds per step on a CPU).
* ``bank`` -- a bank of M options for each of ``bank_states`` window end states, sampled
  with the (EMA) diffusion model in ``bank_chunks`` chunks; every ``bank_refresh`` steps one
  chunk is replaced by new windows with new samples, so the bank sweeps the dataset over the
  run. Training windows are the bank's windows (their end state is where the proposals
  start); the diffusion model is fixed during critic training, so a bank entry is as good a
  sample as a fresh one -- what the bank trades is the number of distinct windows in play.

Both take a *proposer* ``propose(start_obs (B, obs_dim) data units, m, generator) ->
(B, m, H, D)`` normalized trajectories: the diffusion model by default, anything else
(e.g. a fixed option set in tests) through ``train(..., proposer=...)``.

Files beside the output checkpoint ``RUN/critic.pt``: ``critic.train.pt`` (resume state),
``critic.metrics.jsonl`` (provenance header, then one record per ``log_every`` steps),
``critic.preview.png`` with ``preview``.

Determinism: step s draws everything from a generator seeded by (seed, rank, s); bank chunk
fill j from (seed, rank, j); so a resumed run (the bank is re-sampled from its seeds) repeats
the uninterrupted one. DDP under ``torchrun`` as for diffusion (the run control of
``learn.run``): every rank trains on ``batch_size / world`` transitions, keeps its
own share of the bank, and rank 0 writes.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import math
import os
import time
from abc import ABC, abstractmethod
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from torch import Tensor

from doppler_cli.artifacts import (
    concat_datasets,
    find_parts,
    make_provenance,
    open_dataset,
    validate,
)
from doppler_cli.console import log, progress
from doppler_cli.envs.registry import task_reward, task_reward_weight
from doppler_cli.errors import InputError
from doppler_cli.ltl import Closure
from doppler_cli.models.checkpoint import save_torch_atomic
from doppler_cli.models.critic import (
    CriticConfig,
    TwinCritic,
    critic_payload,
    make_target,
    polyak_update,
    save_critic,
)
from doppler_cli.models.diffusion import OptionDiffusion
from doppler_cli.models.normalizer import LimitsNormalizer
from doppler_cli.models.rgcn import FormulaGraphs, GraphTensors
from doppler_cli.models.sampling import sample_iid
from doppler_cli.runtime import StopSignals, key_generator, set_threads

from .run import (
    Metrics,
    RunPaths,
    StateSaves,
    agree,
    apply_preset,
    barrier,
    check_at_least,
    check_finite_loss,
    check_holdout,
    check_lr,
    check_same_run,
    check_state_format,
    check_state_inputs,
    cpu_state,
    ddp_wrap,
    distributed,
    local_batch,
    open_state,
    restore_progress,
    state_payload,
)
from .train_diffusion import TrainingData
from .transitions import (
    TASK_PHASES,
    TransitionTable,
    monte_carlo_outcomes,
    progress_windows,
)
from .windows import masked_window_starts, transitions

TRAIN_FORMAT = "doppler.critic-train/1"
TARGET_MODES = ("bank", "fresh")
# Proposer: (start obs (B, obs_dim) data units, m, generator on the model's device) ->
# (B, m, H, D) normalized option trajectories.
Proposer = Callable[[Tensor, int, torch.Generator], Tensor]
_TAG_STEP, _TAG_BANK, _TAG_EVAL, _TAG_SPLIT = 0, 1, 2, 3


# -- configuration ------------------------------------------------------------------------------
@dataclass(frozen=True)
class CriticTrainConfig:
    """A preset with its overrides applied."""

    batch_size: int
    lr: float
    steps: int
    n_targets: int
    targets: str
    bank_states: int
    bank_chunks: int
    bank_refresh: int
    checkpoint_every: int
    log_every: int
    gamma: float = 0.997
    tau: float = 0.005
    target_every: int = 2
    noise_std: float = 0.02
    noise_clip: float = 0.05
    hidden: tuple[int, ...] = (256, 256)
    gnn_hidden: int = 32
    gnn_layers: int = 8
    option_actions: bool = False
    shared_encoder: bool = True
    # The obs dims of the option rows the critic sees (None: all; PushT's agent path: (0, 1)).
    option_dims: tuple[int, ...] | None = None
    holdout: float = 0.02
    eval_pairs: int = 2048
    sample_batch: int = 256
    # w of the combined reward r_LTL + w (R(s_k) - R(s_0)) for envs with a task reward
    # (learn.transitions; PushT). None = the env's default (0 without a task reward), filled
    # in by train() so checkpoints record the value used.
    task_reward_weight: float | None = None
    # Share of each batch's formulas set to φ = true where the task reward is on (None: drawn
    # uniformly with the others, 1 of |pool|). The push after φ is satisfied runs on
    # Q(s, true, o) alone, and every satisfied formula bootstraps on it.
    true_share: float | None = None
    # Under which formulas the push's progress is rewarded: "always" (r_LTL + w ΔR for every
    # φ) or "satisfied" (w ΔR under φ = true only: visit the regions, then push).
    task_reward_phase: str = "always"

    def to_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        d["hidden"] = list(self.hidden)
        if self.option_dims is None:
            del d["option_dims"]  # training states from before the field resume as they were
        else:
            d["option_dims"] = list(self.option_dims)
        return d

    def critic_config(self, obs_dim: int, act_dim: int, horizon: int,
                      propositions: Sequence[str]) -> CriticConfig:
        return CriticConfig(obs_dim=obs_dim, act_dim=act_dim, horizon=horizon,
                            propositions=tuple(propositions), hidden=self.hidden,
                            gnn_hidden=self.gnn_hidden, gnn_layers=self.gnn_layers,
                            option_actions=self.option_actions,
                            shared_encoder=self.shared_encoder, option_dims=self.option_dims)


PRESETS: dict[str, dict[str, Any]] = {
    # Seconds, for tests: a small MLP, 4 proposals, a 128-state bank.
    "tiny": dict(batch_size=32, lr=1e-3, steps=200, n_targets=4, targets="bank",
                 bank_states=128, bank_chunks=4, bank_refresh=50, checkpoint_every=100,
                 log_every=10, hidden=(64, 64), eval_pairs=256, sample_batch=64),
    # The 2-core CPU default (~15 min on Maze2d-medium): the reference net and M = 16, a bank
    # of 2048 window end states swept by a 128-state chunk every 200 steps (~94k diffusion
    # samples over the run, where fresh targets would need 256 x 16 per step).
    "small": dict(batch_size=256, lr=3e-4, steps=6000, n_targets=16, targets="bank",
                  bank_states=2048, bank_chunks=16, bank_refresh=200, checkpoint_every=1000,
                  log_every=100),
    # The reference scale (fresh proposals for every transition, as DOPPLER's code does);
    # for a GPU or a cluster.
    "paper": dict(batch_size=512, lr=3e-4, steps=100_000, n_targets=16, targets="fresh",
                  bank_states=65_536, bank_chunks=64, bank_refresh=500, checkpoint_every=5000,
                  log_every=100, sample_batch=1024),
}


def resolve_config(preset: str, overrides: Mapping[str, Any] | None = None
                   ) -> CriticTrainConfig:
    """The preset's values with the non-None ``overrides`` applied; InputError when invalid."""
    values = apply_preset(PRESETS, preset, overrides, CriticTrainConfig.__dataclass_fields__,
                          "critic training")
    values["hidden"] = tuple(int(h) for h in values.get("hidden", (256, 256)))
    if values.get("option_dims") is not None:
        values["option_dims"] = tuple(int(d) for d in values["option_dims"])
    cfg = CriticTrainConfig(**values)
    check_at_least(cfg, ("batch_size", "steps", "n_targets", "bank_states", "bank_chunks",
                         "checkpoint_every", "log_every", "target_every", "gnn_hidden",
                         "gnn_layers", "sample_batch"), 1)
    check_at_least(cfg, ("bank_refresh", "eval_pairs"), 0)
    if cfg.option_dims is not None and (not cfg.option_dims or min(cfg.option_dims) < 0
                                        or len(set(cfg.option_dims)) != len(cfg.option_dims)):
        raise InputError(f"--option-dims must be distinct obs dims >= 0, got "
                         f"'{','.join(map(str, cfg.option_dims))}'")
    if cfg.targets not in TARGET_MODES:
        raise InputError(f"--targets must be one of {', '.join(TARGET_MODES)}, got "
                         f"'{cfg.targets}'")
    check_lr(cfg.lr)
    if not 0.0 < cfg.gamma <= 1.0:
        raise InputError(f"--gamma must be in (0, 1], got {cfg.gamma}")
    if not 0.0 < cfg.tau <= 1.0:
        raise InputError(f"--tau must be in (0, 1], got {cfg.tau}")
    if cfg.noise_std < 0 or cfg.noise_clip < 0:
        raise InputError("--noise-std and --noise-clip must be >= 0")
    check_holdout(cfg.holdout)
    if any(h < 1 for h in cfg.hidden):
        raise InputError(f"--hidden sizes must be positive, got {list(cfg.hidden)}")
    if cfg.task_reward_weight is not None and not (
            math.isfinite(cfg.task_reward_weight) and cfg.task_reward_weight >= 0):
        raise InputError(f"--task-reward-weight must be a number >= 0, got "
                         f"{cfg.task_reward_weight}")
    if cfg.true_share is not None and not 0.0 <= cfg.true_share <= 1.0:
        raise InputError(f"--true-share must be in [0, 1], got {cfg.true_share}")
    if cfg.task_reward_phase not in TASK_PHASES:
        raise InputError(f"--task-reward-phase must be one of {', '.join(TASK_PHASES)}, got "
                         f"'{cfg.task_reward_phase}'")
    if cfg.bank_states % cfg.bank_chunks:
        raise InputError(f"--bank-states {cfg.bank_states} must be a multiple of "
                         f"--bank-chunks {cfg.bank_chunks}")
    return cfg


def with_task_reward(config: CriticTrainConfig, env_id: str) -> CriticTrainConfig:
    """``config`` with ``task_reward_weight`` resolved for ``env_id`` (None -> the env's
    default); InputError for a weight > 0 on an env without a task reward, and for a
    ``true_share`` where no task reward is on."""
    w = config.task_reward_weight
    if w is None:
        w = task_reward_weight(env_id)
    elif w > 0 and task_reward(env_id) is None:
        raise InputError(f"--task-reward-weight {w:g}: env '{env_id}' has no task reward "
                         "besides the formula (only pusht has one)")
    if config.true_share is not None and not w > 0:
        raise InputError(f"--true-share {config.true_share:g}: env '{env_id}' trains without a "
                         "task reward, where the formula true is terminal and never drawn")
    if config.task_reward_phase != "always" and not w > 0:
        raise InputError(f"--task-reward-phase {config.task_reward_phase}: env '{env_id}' "
                         "trains without a task reward")
    return dataclasses.replace(config, task_reward_weight=float(w))


def draw_formulas(pool: np.ndarray, n: int, generator: torch.Generator, *,
                  true_index: int | None = None, true_share: float | None = None
                  ) -> np.ndarray:
    """``n`` closure rows drawn uniformly from ``pool``; with ``true_share`` the rows are
    ``true_index`` with that probability instead (and uniform over the rest of the pool
    otherwise)."""
    if true_share is None or true_index is None:
        return pool[torch.randint(len(pool), (n,), generator=generator).numpy()]
    rest = pool[pool != true_index]
    phi = rest[torch.randint(len(rest), (n,), generator=generator).numpy()] if len(rest) \
        else np.full(n, true_index, dtype=pool.dtype)
    is_true = torch.rand(n, generator=generator).numpy() < true_share
    phi[is_true] = true_index
    return phi


def task_rewards_of(env_id: str, obs: np.ndarray, chunk: int = 65536) -> np.ndarray | None:
    """Per-row task reward R(s) (T,) float64 of a dataset's obs, None without one (chunked:
    the vectorized coverage holds a few (chunk, 9, 2) temporaries)."""
    fn = task_reward(env_id)
    if fn is None:
        return None
    o = np.asarray(obs)
    return np.concatenate([fn(o[i:i + chunk]) for i in range(0, len(o), chunk)]) \
        if len(o) else np.zeros(0)


# -- inputs -------------------------------------------------------------------------------------
@dataclass
class CriticData:
    """A labelled dataset: the diffusion trainer's arrays plus ``labels`` (T, P) and their
    ``propositions`` (the label columns' names)."""

    base: TrainingData
    labels: np.ndarray
    propositions: list[str]

    @property
    def obs(self) -> np.ndarray:
        return self.base.obs

    @property
    def action(self) -> np.ndarray:
        return self.base.action

    @property
    def episode_ends(self) -> np.ndarray:
        return self.base.episode_ends

    @classmethod
    def from_arrays(cls, arrays: Mapping[str, np.ndarray], attrs: Mapping[str, Any], *,
                    where: str = "<arrays>", content_hash: str = "") -> CriticData:
        """From in-memory arrays (``data/obs``, ``data/action``, ``meta/episode_ends``,
        ``data/labels``) and attrs (``env_id``, ``propositions``)."""
        if "data/labels" not in arrays:
            raise InputError("dataset has no data/labels: label it first with "
                             f"`doppler label {where}`", path=where)
        props = attrs.get("propositions")
        if not isinstance(props, list) or not all(isinstance(p, str) for p in props):
            raise InputError("dataset has data/labels but no 'propositions' attr (relabel "
                             f"with `doppler label --force {where}`)", path=where)
        labels = np.asarray(arrays["data/labels"])
        if labels.ndim != 2 or labels.shape[1] != len(props):
            raise InputError(f"data/labels has shape {labels.shape}, expected (T, "
                             f"{len(props)}) for propositions {props}", path=where)
        base = TrainingData.from_arrays(arrays, attrs, where=where, content_hash=content_hash)
        if labels.shape[0] != base.obs.shape[0]:
            raise InputError(f"data/labels has {labels.shape[0]} rows, data/obs "
                             f"{base.obs.shape[0]}", path=where)
        return cls(base=base, labels=labels, propositions=list(props))


_NAMES = ("data/obs", "data/action", "meta/episode_ends")


def load_critic_data(path: str | os.PathLike[str]) -> CriticData:
    """Open and validate a labelled dataset (zarr / zarr.zip / HDF5) or a directory of
    ``part-IIII-of-NNNN`` datasets (read as one)."""
    p = Path(path)
    if not p.exists():
        raise InputError("no such file or directory", path=str(p))
    if p.is_dir() and not p.name.lower().endswith(".zarr"):
        parts = find_parts(p)
        with open_dataset(parts[0]) as ds:
            attrs = ds.attrs
            if "data/labels" not in ds:
                raise InputError("dataset has no data/labels: label it first with "
                                 f"`doppler label {p}`", path=str(p))
        arrays = concat_datasets(parts)
        hashes = []
        for part in parts:
            with open_dataset(part) as ds:
                hashes.append(ds.stored_content_hash or "")
        data = CriticData.from_arrays(arrays, attrs, where=str(p),
                                      content_hash="parts:" + ",".join(hashes))
        data.base.paths = [str(q) for q in parts]
        return data
    with open_dataset(p) as ds:
        if "data/labels" not in ds:
            raise InputError(f"dataset has no data/labels: label it first with `doppler label "
                             f"{p}`", path=str(p))
        validate(ds)
        attrs = ds.attrs
        arrays = {n: np.array(ds[n]) for n in (*_NAMES, "data/labels")}
        digest = ds.stored_content_hash or ""
    return CriticData.from_arrays(arrays, attrs, where=str(p), content_hash=digest)


def load_closure(path: str | os.PathLike[str]) -> tuple[Closure, str]:
    """Read a closure JSON (``doppler closure``), verified entry by entry; returns the closure
    and its content hash."""
    from doppler_cli.artifacts.hashing import json_content_hash

    p = Path(path)
    if not p.exists():
        raise InputError("no such file or directory", path=str(p))
    try:
        body = json.loads(p.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(f"cannot read closure ({exc})", path=str(p)) from None
    except json.JSONDecodeError as exc:
        raise InputError(f"not a closure JSON ({exc.msg})", path=str(p), line=exc.lineno,
                         col=exc.colno) from None
    try:
        closure = Closure.from_json_dict(body)
    except ValueError as exc:
        raise InputError(str(exc), path=str(p)) from None
    digest = body.get("content_hash") if isinstance(body.get("content_hash"), str) else None
    return closure, digest or json_content_hash(
        {k: v for k, v in body.items() if k != "content_hash"})


def check_inputs(data: CriticData, closure: Closure, *, closure_path: str = "<closure>",
                 dataset_path: str = "<dataset>") -> np.ndarray:
    """Refuse a closure whose propositions are not the dataset's label columns (in order) or
    labels the closure's assignments cannot express; returns per-row assignment indices."""
    if list(closure.propositions) != list(data.propositions):
        raise InputError(f"closure propositions {list(closure.propositions)} are not the "
                         f"dataset's label propositions {data.propositions} (build the closure "
                         f"with `doppler closure --env {data.base.env_id}`)", path=closure_path)
    try:
        assign = closure.assignment_indices(data.labels)
    except ValueError as exc:
        raise InputError(f"labels do not fit the closure: {exc}", path=dataset_path) from None
    if not (~closure.terminal).any():
        raise InputError("closure has no formula besides true and false", path=closure_path)
    return assign.astype(np.int8 if len(closure.assignments) < 128 else np.int32)


# -- the Bellman target -------------------------------------------------------------------------
def td_targets(reward: Tensor, done: Tensor, q1_next: Tensor, q2_next: Tensor, gamma: float,
               k: int) -> Tensor:
    """Clipped double-Q target ``y = r + γ^k (1 − done) min(Q1', Q2')``; the bootstrap of a
    done transition is dropped (``torch.where``, so even a non-finite Q' there is ignored)."""
    boot = torch.where(done, torch.zeros_like(q1_next), torch.minimum(q1_next, q2_next))
    return reward + (gamma ** k) * boot


@torch.no_grad()
def bellman_targets(
    target: TwinCritic,
    next_state: Tensor,
    graph: GraphTensors,
    next_pos: Tensor,
    proposals: Tensor,
    reward: Tensor,
    done: Tensor,
    *,
    gamma: float,
    k: int,
    noise_std: float,
    noise_clip: float,
    generator: torch.Generator | None = None,
) -> tuple[Tensor, Tensor]:
    """Targets of Algorithm 1 for a batch: the proposal (B, M, O) with the highest target Q1
    at (s_k, φ_k), plus clipped Gaussian noise, scored by both target critics; returns
    ``(y (B,), index of the chosen proposal (B,))``."""
    e1, e2 = target.embed(graph)
    f1, f2 = e1[next_pos], e2[next_pos]
    q_all = target.q1.value(next_state[:, None, :], proposals, f1[:, None, :])
    best = q_all.argmax(dim=1)
    chosen = proposals[torch.arange(proposals.shape[0], device=proposals.device), best]
    if noise_std > 0:
        noise = torch.randn(chosen.shape, generator=generator).to(chosen.device) * noise_std
        chosen = (chosen + noise.clamp(-noise_clip, noise_clip)).clamp(-1.0, 1.0)
    q1n = target.q1.value(next_state, chosen, f1)
    q2n = target.q2.value(next_state, chosen, f2)
    return td_targets(reward, done, q1n, q2n, gamma, k), best


# -- target sources -----------------------------------------------------------------------------
def diffusion_proposer(model: OptionDiffusion) -> Proposer:
    """i.i.d. options from the diffusion model (normalized units)."""

    def propose(start_obs: Tensor, m: int, generator: torch.Generator) -> Tensor:
        return sample_iid(model, start_obs, m, generator=generator, normalized=True)

    return propose


def _device_generator(gen: torch.Generator, device: torch.device) -> torch.Generator:
    """A generator on ``device`` seeded from ``gen`` (samplers draw on the model's device)."""
    seed = int(torch.randint(0, 2**62, (1,), generator=gen))
    return torch.Generator(device=device).manual_seed(seed)


class _Run:
    """What the sources need of the run: the windows, the normalized data, the critic."""

    def __init__(self, data_n: Tensor, obs: Tensor, starts: Tensor, horizon: int,
                 critic: TwinCritic, proposer: Proposer, m: int, sample_batch: int) -> None:
        self.data_n = data_n  # (T, D) normalized [action, obs]
        self.obs = obs  # (T, obs_dim) data units, on the device
        self.starts = starts  # (N,) training window starts, on the device
        self.horizon = horizon
        self.offsets = torch.arange(horizon, device=data_n.device)
        self.critic = critic
        self.proposer = proposer
        self.m = m
        self.sample_batch = sample_batch

    def windows(self, which: Tensor) -> Tensor:
        rows = self.starts[which][:, None] + self.offsets
        return self.data_n[rows]

    def propose_at_ends(self, which: Tensor, gen: torch.Generator) -> Tensor:
        """Proposal features (B, M, O) at the end states of windows ``which``."""
        end_obs = self.obs[self.starts[which] + self.horizon - 1]
        out = []
        for i in range(0, len(which), self.sample_batch):
            traj = self.proposer(end_obs[i:i + self.sample_batch], self.m,
                                 _device_generator(gen, self.obs.device))
            out.append(self.critic.option_features(traj.to(self.obs.device)))
        return torch.cat(out, dim=0)


class TargetSource(ABC):
    """Draws a batch of training windows with M target proposals at each end state."""

    mode = "base"

    def setup(self, run: _Run, seed: int, rank: int, step: int) -> None:
        self.run = run

    @abstractmethod
    def batch(self, batch_size: int, gen: torch.Generator, step: int
              ) -> tuple[Tensor, Tensor]:
        """``(window numbers (B,), proposal features (B, M, O))``."""

    def maintain(self, step: int) -> None:  # noqa: B027 - optional hook
        """Called before each step (the bank refreshes here)."""

    seconds = 0.0  # time spent sampling proposals (bank fills, or fresh sampling per batch)
    samples = 0  # proposals sampled so far


class FreshTargets(TargetSource):
    """M new proposals at every end state of every batch (the reference)."""

    mode = "fresh"

    def batch(self, batch_size: int, gen: torch.Generator, step: int
              ) -> tuple[Tensor, Tensor]:
        which = torch.randint(len(self.run.starts), (batch_size,), generator=gen)
        which = which.to(self.run.starts.device)
        t0 = time.perf_counter()
        props = self.run.propose_at_ends(which, gen)
        self.seconds += time.perf_counter() - t0
        self.samples += batch_size * self.run.m
        return which, props


class BankTargets(TargetSource):
    """A bank of M proposals for each of ``states`` window end states (this rank's share),
    filled chunk by chunk; one chunk is re-drawn every ``refresh`` steps (0 = never)."""

    mode = "bank"

    def __init__(self, states: int, chunks: int, refresh: int) -> None:
        if states % chunks:
            raise ValueError("states must be a multiple of chunks")
        self.states, self.chunks, self.refresh = states, chunks, refresh
        self.chunk_size = states // chunks
        self.fills = 0  # chunk fills done (fill j goes to chunk j % chunks)

    def setup(self, run: _Run, seed: int, rank: int, step: int) -> None:
        self.run, self.seed, self.rank = run, seed, rank
        dev = run.starts.device
        self.which = torch.zeros(self.states, dtype=torch.long, device=dev)
        self.options = torch.zeros(self.states, run.m, run.critic.config.option_dim,
                                   device=dev)
        # Replay the fills an uninterrupted run would hold at `step`: the latest fill of each
        # chunk (fills are functions of their seeds, so the bank comes back exactly).
        last = self._fills_due(step) - 1
        for c in range(self.chunks):
            j = last - ((last - c) % self.chunks)
            self._fill(max(j, c))
        self.fills = max(last + 1, self.chunks)

    def _fills_due(self, step: int) -> int:
        extra = step // self.refresh if self.refresh > 0 else 0
        return self.chunks + extra

    def _fill(self, j: int) -> None:
        t0 = time.perf_counter()
        gen = key_generator(self.seed, self.rank, _TAG_BANK, j)
        c = j % self.chunks
        lo = c * self.chunk_size
        which = torch.randint(len(self.run.starts), (self.chunk_size,), generator=gen)
        which = which.to(self.run.starts.device)
        self.which[lo:lo + self.chunk_size] = which
        self.options[lo:lo + self.chunk_size] = self.run.propose_at_ends(which, gen)
        self.samples += self.chunk_size * self.run.m
        self.seconds += time.perf_counter() - t0

    def maintain(self, step: int) -> None:  # noqa: B027 - optional hook
        due = self._fills_due(step)
        while self.fills < due:
            self._fill(self.fills)
            self.fills += 1

    def batch(self, batch_size: int, gen: torch.Generator, step: int
              ) -> tuple[Tensor, Tensor]:
        slots = torch.randint(self.states, (batch_size,), generator=gen)
        slots = slots.to(self.which.device)
        return self.which[slots], self.options[slots]


def make_source(config: CriticTrainConfig, world: int = 1) -> TargetSource:
    """The source of ``config.targets`` (a bank holds ``bank_states / world`` per rank)."""
    if config.targets == "fresh":
        return FreshTargets()
    per_rank = max(config.bank_chunks, config.bank_states // world)
    per_rank -= per_rank % config.bank_chunks
    return BankTargets(per_rank, config.bank_chunks, config.bank_refresh)


# -- held-out evaluation ------------------------------------------------------------------------
@dataclass
class HeldOut:
    """(window, formula) pairs from held-out episodes whose outcome the dataset decides:
    ``outcome`` ±1 (sign of the Monte-Carlo return of the window and the rest of its
    episode), ``in_window`` (decided by the option itself)."""

    states: Tensor
    options: Tensor
    formulas: np.ndarray
    outcome: np.ndarray
    in_window: np.ndarray

    def __len__(self) -> int:
        return len(self.outcome)


def build_heldout(closure: Closure, assign: np.ndarray, episode_ends: np.ndarray,
                  starts: np.ndarray, pool: np.ndarray, k: int, gamma: float, n_pairs: int,
                  seed: int, windows_fn: Callable[[np.ndarray], Tensor], critic: TwinCritic
                  ) -> HeldOut | None:
    """Draw candidate pairs, keep up to ``n_pairs`` decided ones (balanced draw order)."""
    if n_pairs == 0 or len(starts) == 0:
        return None
    rng = np.random.default_rng(np.random.SeedSequence([seed, _TAG_EVAL]))
    n_cand = max(8 * n_pairs, 4096)
    w = rng.integers(0, len(starts), size=n_cand)
    f = pool[rng.integers(0, len(pool), size=n_cand)]
    mc = monte_carlo_outcomes(closure, assign, episode_ends, starts[w], f, gamma)
    keep = np.nonzero(mc.done & (mc.reward != 0))[0][:n_pairs]
    if len(keep) == 0:
        return None
    w, f = w[keep], f[keep]
    rows = np.lib.stride_tricks.sliding_window_view(assign, k)[starts[w] + 1]
    own = progress_windows(closure, f, rows, gamma)
    win = windows_fn(w)
    return HeldOut(states=win[:, 0, critic.config.act_dim:], options=critic.option_features(win),
                   formulas=f, outcome=np.sign(mc.reward[keep]).astype(np.int8),
                   in_window=own.done)


@torch.no_grad()
def heldout_agreement(critic: TwinCritic, graphs: FormulaGraphs, held: HeldOut
                      ) -> dict[str, Any]:
    """Share of held-out pairs where sign(Q1) equals the Monte-Carlo outcome: overall, for
    pairs decided inside the option window, and for pairs decided later (positive/negative)."""
    pos = torch.as_tensor(held.formulas, dtype=torch.long, device=held.states.device)
    emb = critic.embed1(graphs.all())[pos]
    q1 = critic.q1.value(held.states, held.options, emb).cpu().numpy()
    agree = np.sign(q1) == held.outcome
    later = ~held.in_window
    out = {"heldout_agree": float(agree.mean()), "heldout_pairs": len(held)}
    for name, mask in (("in_window", held.in_window), ("later_pos", later & (held.outcome > 0)),
                       ("later_neg", later & (held.outcome < 0))):
        out[f"heldout_agree_{name}"] = float(agree[mask].mean()) if mask.any() else None
        out[f"heldout_n_{name}"] = int(mask.sum())
    return out


# -- state files --------------------------------------------------------------------------------
def _state_payload(*, step: int, critic: TwinCritic, target: TwinCritic,
                   opt: torch.optim.Optimizer, config: CriticTrainConfig, seed: int, world: int,
                   inputs: Mapping[str, Any], elapsed: float, last: Mapping[str, Any]
                   ) -> dict[str, Any]:
    return state_payload(
        format=TRAIN_FORMAT, step=step, seed=seed, world=world, body={
            "critic_config": critic.config.to_dict(),
            "train_config": config.to_dict(),
            "inputs": dict(inputs),
            "critic": cpu_state(critic),
            "target": cpu_state(target),
        }, optimizer=opt, elapsed=elapsed, last=("last", dict(last)))


def _check_resumable(state: Mapping[str, Any], *, path: Path, config: CriticTrainConfig,
                     critic_config: CriticConfig, inputs: Mapping[str, Any], seed: int,
                     world: int) -> None:
    """Refuse (InputError) a training state of another run."""
    where = str(path)
    check_state_format(state, TRAIN_FORMAT, "critic", where)
    check_state_inputs(state, inputs, where)
    check_same_run(state, where, settings=config.to_dict(), model_key="critic_config",
                   model_config=critic_config.to_dict(), model_what="critic", seed=seed,
                   world=world,
                   # states written before the setting existed trained without a task reward
                   defaults={"task_reward_weight": 0.0, "true_share": None,
                             "task_reward_phase": "always"})


# -- the loop -----------------------------------------------------------------------------------
def split_episodes(episode_ends: np.ndarray, holdout: float, seed: int
                   ) -> tuple[np.ndarray, np.ndarray]:
    """(train, held-out) episode masks: ``round(holdout * E)`` episodes drawn by the seed."""
    n = len(episode_ends)
    held = np.zeros(n, dtype=bool)
    n_held = int(round(holdout * n))
    if n_held:
        rng = np.random.default_rng(np.random.SeedSequence([seed, _TAG_SPLIT]))
        held[rng.choice(n, size=min(n_held, n - 1), replace=False)] = True
    return ~held, held


def train(
    data: CriticData,
    closure: Closure,
    config: CriticTrainConfig,
    output: str | os.PathLike[str],
    *,
    diffusion: OptionDiffusion | None = None,
    proposer: Proposer | None = None,
    normalizer: LimitsNormalizer | None = None,
    horizon: int | None = None,
    inputs: Mapping[str, Any] | None = None,
    input_paths: Sequence[str] = (),
    seed: int = 0,
    device: str = "cpu",
    resume: bool = False,
    force: bool = False,
    preview: bool = False,
    preview_formula: str | None = None,
    argv: list[str] | None = None,
    show_progress: bool = True,
    closure_path: str = "<closure>",
    threads: int | None = None,
) -> dict[str, Any] | None:
    """Train the twin critic and write its checkpoint; the summary dict on rank 0.

    ``diffusion`` gives the proposer, the normalizer and the horizon; without it (tests)
    pass ``proposer``, ``horizon`` and optionally ``normalizer`` (default: fitted on the
    data). ``inputs`` are the content hashes a resume must match (dataset, closure,
    diffusion). Raises InputError for bad input, WorkError when the TD loss goes non-finite,
    TrainingInterrupted on SIGTERM/SIGINT after saving the state. ``threads`` sets torch's
    CPU threads (per process): the critic's ops are small (graphs of a few hundred nodes,
    256-wide MLPs), so one thread per process is often faster than two, and much faster
    when the cores are shared with other jobs.
    """
    paths = RunPaths.of(output)
    if diffusion is not None:
        horizon = diffusion.config.horizon
        normalizer = normalizer or diffusion.normalizer
        proposer = proposer or diffusion_proposer(diffusion)
    if horizon is None or proposer is None:
        raise ValueError("train() needs a diffusion model, or a proposer and a horizon")
    k = horizon - 1
    config = with_task_reward(config, data.base.env_id)
    weight = float(config.task_reward_weight or 0.0)
    assign = check_inputs(data, closure, closure_path=closure_path,
                          dataset_path=data.base.paths[0])
    train_eps, held_eps = split_episodes(data.episode_ends, config.holdout, seed)
    train_starts = masked_window_starts(data.episode_ends, train_eps, horizon)
    held_starts = masked_window_starts(data.episode_ends, held_eps, horizon)
    if len(train_starts) == 0:
        raise InputError(f"no training episode has {horizon} steps for one window",
                         path=data.base.paths[0])
    paths.refuse_existing(resume=resume, force=force, preview=preview)
    if preview and preview_formula is not None:  # a typo must not cost a training run
        from doppler_cli.ltl import LTLSyntaxError, parse

        try:
            parse(preview_formula, closure.propositions)
        except LTLSyntaxError as exc:
            raise InputError(f"--preview-formula: {exc}") from None
    inputs = dict(inputs or {"dataset_hash": data.base.content_hash})
    if config.option_dims is not None and max(config.option_dims) >= data.base.obs_dim:
        raise InputError(f"--option-dims {','.join(map(str, config.option_dims))}: the "
                         f"dataset's obs has {data.base.obs_dim} dims (0..{data.base.obs_dim - 1})")

    with distributed(device) as dd:
        set_threads(threads)
        batch = local_batch(config.batch_size, dd)
        if diffusion is not None:
            diffusion.to(dd.device).eval()  # proposals are sampled where the critic trains
        traj = transitions(data.obs, data.action)
        if normalizer is None:
            normalizer = LimitsNormalizer.fit(traj)
        critic_cfg = config.critic_config(data.base.obs_dim, data.base.act_dim, horizon,
                                          closure.propositions)
        torch.manual_seed(seed)  # initial weights: a function of the seed only
        critic = TwinCritic(critic_cfg, LimitsNormalizer.from_state(normalizer.to_state()))
        critic = critic.to(dd.device)
        target = make_target(critic)
        opt = torch.optim.Adam(critic.parameters(), lr=config.lr, foreach=True)
        step, elapsed_before = 0, 0.0
        last: dict[str, Any] = {}
        state_obj = open_state(paths, resume=resume, is_main=dd.is_main)
        if state_obj is not None:
            _check_resumable(state_obj, path=paths.state, config=config,
                             critic_config=critic_cfg, inputs=inputs, seed=seed,
                             world=dd.world)
            critic.load_state_dict(state_obj["critic"])
            target.load_state_dict(state_obj["target"])
            last = dict(state_obj.get("last") or {})
            step, elapsed_before = restore_progress(state_obj, opt, paths, is_main=dd.is_main)

        t_table = time.perf_counter()
        task_rows = task_rewards_of(data.base.env_id, data.obs) if weight > 0 else None
        table = TransitionTable.build(closure, assign, train_starts, k, config.gamma,
                                      task_rewards=task_rows, task_weight=weight,
                                      task_phase=config.task_reward_phase)
        table_s = time.perf_counter() - t_table
        pool = np.nonzero(~closure.terminal)[0]
        if weight > 0:
            # The task goes on after the formula is satisfied (learn.transitions): the critic
            # must know Q(s, true, o), which every satisfied formula bootstraps on.
            pool = np.sort(np.append(pool, closure.true_index))
        true_row = int(closure.true_index) if weight > 0 else None
        # Held-out sign agreement stays an LTL-only measure (Monte-Carlo LTL outcomes).
        held_pool = np.nonzero(~closure.terminal)[0]
        graphs = FormulaGraphs(closure.formulas, closure.propositions, device=dd.device)
        all_graphs = graphs.all()
        data_n = normalizer.normalize(torch.as_tensor(traj)).to(dd.device)
        run = _Run(data_n, torch.as_tensor(data.obs, device=dd.device),
                   torch.as_tensor(train_starts, device=dd.device), horizon, critic, proposer,
                   config.n_targets, config.sample_batch)
        held = None
        if dd.is_main:
            held_run = _Run(data_n, run.obs, torch.as_tensor(held_starts, device=dd.device),
                            horizon, critic, proposer, 1, 1)
            held = build_heldout(closure, assign, data.episode_ends, held_starts, held_pool, k,
                                 config.gamma, config.eval_pairs, seed,
                                 lambda w: held_run.windows(torch.as_tensor(w,
                                                            device=dd.device)), critic)
        source = make_source(config, dd.world)
        if dd.is_main:
            log(f"train-critic: {len(train_starts)} training windows, {len(pool)} formulas, "
                f"{table.n_sequences} distinct label sequences (table {table_s:.1f} s); "
                f"targets {source.mode}"
                + (f" (bank of {config.bank_states} x {config.n_targets})"
                   if source.mode == "bank" else "")
                + (f"; reward r_LTL + {weight:g} x task progress"
                   + (" under true only" if config.task_reward_phase == "satisfied" else "")
                   + ", true open until the task is done" if weight > 0 else ""))
        t_start = time.perf_counter()  # the bank's first fill counts as training time
        source.setup(run, seed, dd.rank, step)
        provenance = make_provenance(
            argv=argv, seed=seed,
            config={"train": config.to_dict(), "critic": critic_cfg.to_dict(),
                    "world_size": dd.world, "device": dd.device.type, "inputs": inputs},
            inputs=list(input_paths),
        )
        net = ddp_wrap(critic, dd)
        metrics = Metrics(paths.metrics, provenance, step if state_obj else None) \
            if dd.is_main else None

        gamma_k = float(config.gamma) ** k
        recent: list[float] = []
        first_step = step
        bar = None
        if dd.is_main and show_progress:
            from rich.progress import TextColumn

            bar = progress(TextColumn("td {task.fields[td]}"), TextColumn("Q {task.fields[q]}"),
                           TextColumn("{task.fields[tps]} tr/s"))
        task = None

        def save_state() -> None:
            if dd.is_main:
                save_torch_atomic(paths.state, _state_payload(
                    step=step, critic=critic, target=target, opt=opt, config=config,
                    seed=seed, world=dd.world, inputs=inputs,
                    elapsed=elapsed_before + time.perf_counter() - t_start, last=last),
                    force=True)

        saves = StateSaves(save_state, paths.state, every=config.checkpoint_every,
                           steps=config.steps, resumed_at=step if state_obj else None)

        try:
            with StopSignals() as stop, (bar or contextlib.nullcontext()):
                if bar is not None:
                    task = bar.add_task("train-critic", total=config.steps, completed=step,
                                        td="-", q="-", tps="-")
                critic.train()
                while step < config.steps:
                    source.maintain(step)
                    gen = key_generator(seed, dd.rank, _TAG_STEP, step)
                    which, proposals = source.batch(batch, gen, step)
                    phi = draw_formulas(pool, batch, gen, true_index=true_row,
                                        true_share=config.true_share)
                    w_np = which.cpu().numpy()
                    r_np, d_np, nxt_np = table.lookup(w_np, phi)
                    win = run.windows(which)
                    act = critic_cfg.act_dim
                    s0, sk = win[:, 0, act:], win[:, k, act:]
                    option = critic.option_features(win)
                    reward = torch.as_tensor(r_np, device=dd.device)
                    done = torch.as_tensor(d_np, device=dd.device)
                    # The closure's shared-subtree DAG is small (models.rgcn): encode it
                    # whole, once per encoder, and gather each row's formula.
                    y, _ = bellman_targets(
                        target, sk, all_graphs, torch.as_tensor(nxt_np, device=dd.device),
                        proposals, reward, done, gamma=config.gamma, k=k,
                        noise_std=config.noise_std, noise_clip=config.noise_clip,
                        generator=gen)
                    q1, q2 = net(s0, option, all_graphs, torch.as_tensor(phi, device=dd.device))
                    loss = F.mse_loss(q1, y) + F.mse_loss(q2, y)
                    opt.zero_grad(set_to_none=True)
                    loss.backward()
                    opt.step()
                    step += 1
                    if step % config.target_every == 0:
                        polyak_update(target, critic, config.tau)
                    value, stopping = agree(loss, stop, dd)
                    check_finite_loss(value, step=step, what="TD loss", state=paths.state,
                                      last_good=saves.last_good)
                    recent.append(value)
                    elapsed = time.perf_counter() - t_start
                    tps = (step - first_step) * config.batch_size / max(elapsed, 1e-9)
                    qd = q1.detach()
                    if bar is not None and task is not None:
                        bar.update(task, completed=step, td=f"{value:.4f}",
                                   q=f"{float(qd.mean()):+.3f} [{float(qd.min()):+.2f}, "
                                     f"{float(qd.max()):+.2f}]", tps=f"{tps:.0f}")
                    if metrics is not None and (step % config.log_every == 0
                                                or step == config.steps):
                        last = {
                            "step": step, "td_loss": value,
                            "td_loss_mean": sum(recent) / len(recent),
                            "q1_mean": float(qd.mean()), "q1_std": float(qd.std()),
                            "q1_min": float(qd.min()), "q1_max": float(qd.max()),
                            "target_mean": float(y.mean()),
                            "reward_mean": float(reward.mean()),
                            "done_frac": float(done.float().mean()),
                            "gamma_k": gamma_k,
                            "transitions_per_s": tps,
                            "proposal_samples": source.samples,
                            "proposal_s": source.seconds,
                            "elapsed_s": elapsed_before + elapsed,
                        }
                        if held is not None:
                            last.update(heldout_agreement(critic, graphs, held))
                        metrics.write(last)
                        recent = []
                    saves.after_step(step, stopping=stopping, signum=stop.signum)
                saves.finish(step)
        finally:
            if metrics is not None:
                metrics.close()

        elapsed = time.perf_counter() - t_start
        summary: dict[str, Any] | None = None
        if dd.is_main:
            tps = (step - first_step) * config.batch_size / elapsed if step > first_step else 0.0
            final = heldout_agreement(critic, graphs, held) if held is not None else {}
            training = {
                "steps": step, "final_td_loss": last.get("td_loss"), "seed": seed,
                "batch_size": config.batch_size, "targets": config.targets,
                "world_size": dd.world, "k": k, "gamma": config.gamma,
                "task_reward_weight": weight, "true_share": config.true_share,
                "task_reward_phase": config.task_reward_phase,
                "reward": ("r_LTL + w (R(s_k) - R(s_0))"
                           + (" under phi = true only" if config.task_reward_phase == "satisfied"
                              else "")
                           + ", R = clip(coverage / 0.95, 0, 1); true is terminal only once "
                           "R = 1" if weight > 0 else "r_LTL"),
                "label_convention": "option from row i is charged with labels of rows "
                                    "i+1..i+k (learn.transitions)",
                "inputs": inputs, "closure_formulas": len(closure),
                **{key: v for key, v in final.items() if v is not None},
            }
            payload = critic_payload(critic, env_id=data.base.env_id,
                                     env_spec=data.base.env_spec, training=training,
                                     provenance=provenance)
            save_critic(paths.output, payload, force=force or resume)
            n_params = sum(p.numel() for p in critic.parameters())
            summary = {
                "output": str(paths.output), "content_hash": payload["content_hash"],
                "env_id": data.base.env_id, "steps": step, "targets": config.targets,
                "final_td_loss": last.get("td_loss"),
                "transitions_per_s": round(tps, 1), "elapsed_s": round(elapsed, 2),
                "table_s": round(table_s, 3), "label_sequences": table.n_sequences,
                "task_reward_weight": weight,
                "proposal_samples": source.samples, "proposal_s": round(source.seconds, 2),
                "params": n_params, "world_size": dd.world, "device": dd.device.type,
                "state": str(paths.state), "metrics": str(paths.metrics),
                **{key: v for key, v in final.items() if v is not None},
            }
            if preview:
                from doppler_cli.evaluation.critic_map import write_critic_map

                write_critic_map(paths.preview, critic, proposer, data.base.env_id, closure,
                                 obs=data.obs, formula=preview_formula, seed=seed,
                                 force=force or resume)
                summary["preview"] = str(paths.preview)
        barrier(dd)
        return summary
