"""The critic's Bellman targets and where their proposals come from (``--targets``).

- :func:`td_targets`, :func:`bellman_targets`: step 3-4 of Algorithm 1 (``learn.train_critic``):
  the best of M proposals by the target Q1, smoothed by clipped noise, clipped double-Q;
  with ``--clip-target`` the target clipped to the reward's range (:func:`target_bound`);
- :class:`TargetSource` (:class:`FreshTargets`, :class:`BankTargets`, :func:`make_source`):
  a batch of training windows with M proposals at each end state, fresh or from a bank;
- :func:`diffusion_proposer`: proposals sampled i.i.d. from the option diffusion model.

Determinism: a bank fill j draws from a generator keyed (seed, rank, TAG_BANK, j), so a
resumed run re-samples the bank it would hold (:meth:`BankTargets.setup`).
"""

from __future__ import annotations

import math
import time
from abc import ABC, abstractmethod
from collections.abc import Callable
from typing import Any

import torch
from torch import Tensor

from doppler_cli.models.critic import TwinCritic, with_known
from doppler_cli.models.diffusion import OptionDiffusion
from doppler_cli.models.rgcn import GraphTensors
from doppler_cli.models.sampling import sample_iid
from doppler_cli.runtime import key_generator

__all__ = [
    "BankTargets",
    "FreshTargets",
    "KnownOutcomes",
    "Proposer",
    "TargetSource",
    "WindowRun",
    "bellman_targets",
    "diffusion_proposer",
    "make_source",
    "target_bound",
    "td_targets",
]

# Proposer: (start obs (B, obs_dim) data units, m, generator on the model's device) ->
# (B, m, H, D) normalized option trajectories.
Proposer = Callable[[Tensor, int, torch.Generator], Tensor]
# KnownOutcomes: (proposal features (B, M, O), φ_k closure rows (B,)) -> (r_Ψ, free, the
# closure rows each proposal leaves φ_k at) (B, M): the computed part of a ``known_reward``
# critic's target values (``learn.train_critic``), and what a ``next_formula`` H reads.
KnownOutcomes = Callable[[Tensor, Tensor], tuple[Tensor, Tensor, Tensor]]
TAG_BANK = 1  # the key of bank fills' generators (seed, rank, TAG_BANK, fill)


# -- the Bellman target -------------------------------------------------------------------------
def td_targets(reward: Tensor, done: Tensor, q1_next: Tensor, q2_next: Tensor, gamma: float,
               k: int, bound: float | None = None) -> Tensor:
    """Clipped double-Q target ``y = r + γ^k (1 − done) min(Q1', Q2')``; the bootstrap of a
    done transition is dropped (``torch.where``, so even a non-finite Q' there is ignored).

    ``bound`` (``train-critic --clip-target``): ``y`` clipped to [−bound, bound], the range
    of the returns the reward allows (:func:`target_bound`), so a bootstrap that overestimates
    can never teach a value no option has; None (the default) leaves ``y`` as Algorithm 1
    defines it."""
    boot = torch.where(done, torch.zeros_like(q1_next), torch.minimum(q1_next, q2_next))
    y = reward + (gamma ** k) * boot
    return y if bound is None else y.clamp(-bound, bound)


def target_bound(task_weight: float) -> float:
    """The largest |return| of a chain of options, the bound of ``--clip-target``.

    The LTL reward is ±1 once, at the step φ resolves (then true/false absorb with reward 0),
    so its discounted return lies in [−1, 1]. A task reward of weight w adds w (R(s_k) − R(s_0))
    per option with R in [0, 1]; discounted along a chain those differences sum to
    Σ_j c_j R(s_jk) − R(s_0) with c_j >= 0 and Σ c_j <= 1 (γ <= 1), i.e. into [−w, w]. So a
    return lies in [−(1 + w), 1 + w]; with w = 0 that is the LTL's [−1, 1]."""
    w = float(task_weight)
    if not (math.isfinite(w) and w >= 0):
        raise ValueError(f"task weight must be >= 0, got {task_weight}")
    return 1.0 + w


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
    embeddings: tuple[Tensor, Tensor] | None = None,
    bound: float | None = None,
    known: KnownOutcomes | None = None,
) -> tuple[Tensor, Tensor]:
    """Targets of Algorithm 1 for a batch: the proposal (B, M, O) with the highest target Q1
    at (s_k, φ_k), plus clipped Gaussian noise, scored by both target critics; returns
    ``(y (B,), index of the chosen proposal (B,))``. ``embeddings``: ``target.embed(graph)``
    when the caller already holds it (the target networks change only at a Polyak update);
    ``bound``: clip ``y`` to [−bound, bound] (:func:`td_targets`); ``known`` (a critic with
    ``known_reward``): the proposals' ``(r_Ψ, free)`` (B, M) under φ_k, so each target value is
    ``r_Ψ + free · H'`` (``models.critic.with_known``) of the proposal as sampled, H' reading
    the formula each proposal leaves where the critic has ``next_formula``."""
    e1, e2 = target.embed(graph) if embeddings is None else embeddings
    f1, f2 = e1[next_pos], e2[next_pos]
    after = None  # closure rows the proposals leave φ_k at (B, M), for a next_formula H'
    if known is not None:
        r_p, free_p, after = known(proposals, next_pos)
    nf = target.config.next_formula
    q_all = target.q1.value(next_state[:, None, :], proposals, f1[:, None, :],
                            e1[after] if nf else None)
    if known is not None:
        q_all = with_known(q_all, r_p, free_p)
    best = q_all.argmax(dim=1)
    batch_rows = torch.arange(proposals.shape[0], device=proposals.device)
    chosen = proposals[batch_rows, best]
    if noise_std > 0:
        # The smoothing perturbs the option's rows; its label features (``--option-labels``,
        # the last ``label_dim`` features) stay the labels of the proposal as sampled.
        n_labels = target.config.label_dim
        if n_labels == 0:
            noise = torch.randn(chosen.shape, generator=generator).to(chosen.device) * noise_std
            chosen = (chosen + noise.clamp(-noise_clip, noise_clip)).clamp(-1.0, 1.0)
        else:
            rows, labels = chosen[:, :-n_labels], chosen[:, -n_labels:]
            noise = torch.randn(rows.shape, generator=generator).to(chosen.device) * noise_std
            rows = (rows + noise.clamp(-noise_clip, noise_clip)).clamp(-1.0, 1.0)
            chosen = torch.cat([rows, labels], dim=-1)
    after_b = after[batch_rows, best] if nf else None
    q1n = target.q1.value(next_state, chosen, f1, e1[after_b] if nf else None)
    q2n = target.q2.value(next_state, chosen, f2, e2[after_b] if nf else None)
    if known is not None:
        r_b, free_b = r_p[batch_rows, best], free_p[batch_rows, best]
        q1n, q2n = with_known(q1n, r_b, free_b), with_known(q2n, r_b, free_b)
    return td_targets(reward, done, q1n, q2n, gamma, k, bound), best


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


class WindowRun:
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
        """(B,) window numbers -> (B, H, D) normalized windows (one ``index_select``: the
        same copy as ``data_n[rows]``, without advanced indexing's slower general path)."""
        rows = self.starts[which][:, None] + self.offsets
        return self.data_n.index_select(0, rows.reshape(-1)).view(*rows.shape, -1)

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

    def setup(self, run: WindowRun, seed: int, rank: int, step: int) -> None:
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

    def setup(self, run: WindowRun, seed: int, rank: int, step: int) -> None:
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
        gen = key_generator(self.seed, self.rank, TAG_BANK, j)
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
        # index_select: the rows ``options[slots]`` copies, several times faster on a CPU.
        return self.which.index_select(0, slots), self.options.index_select(0, slots)


def make_source(config: Any, world: int = 1) -> TargetSource:
    """The source of ``config.targets`` (a ``CriticTrainConfig``; a bank holds
    ``bank_states / world`` per rank)."""
    if config.targets == "fresh":
        return FreshTargets()
    per_rank = max(config.bank_chunks, config.bank_states // world)
    per_rank -= per_rank % config.bank_chunks
    return BankTargets(per_rank, config.bank_chunks, config.bank_refresh)
