"""Training the option critic (Algorithm 1): its part of the training frame (``learn.loop``).

Settings and presets: ``learn.critic_config``; targets: ``learn.critic_targets``; held-out
evaluation: ``learn.critic_heldout``; the labelled data: ``learn.data``.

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
4. ``y = r + γ^k (1 − done) min(Q1', Q2')`` (:func:`td_targets`; with ``--clip-target``
   clipped to the reward's range of returns, :func:`target_bound`), loss
   ``(Q1 − y)² + (Q2 − y)²``, one Adam step on both critics;
5. Polyak ``τ = 0.005`` on the target networks every ``target_every`` = 2 steps.

With ``--known-reward`` every Q above is ``r_Ψ + (1 − end) H`` (``models.critic``, "Known
reward"): the windows' r_Ψ and φ_k from the table's LTL part (:meth:`TransitionTable.ltl_lookup`),
the proposals' from the labels of their rows progressed through the closure; the loss is the
same, so H regresses ``y − r_Ψ``.

Formula embeddings: the closure is one DAG of its distinct sub-formulas (``models.rgcn``),
encoded whole once per step by the online encoder (for the φ's) and once by the target
encoder (for the φ_k's); each row gathers its formula's root.

**Target sources** (``--targets``):

* ``fresh`` -- sample M options at every ``s_k`` of every batch (the reference; B x M
  diffusion samples per step, too slow for a CPU run: docs/experiments/diffusion-and-critic.md,
  "Critic").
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
``critic.preview.png`` with ``preview``, ``critic.step-<N>.pt`` with ``snapshot_every``
(the checkpoint as of step N, ``learn.loop``; its ``final_td_loss`` is the latest metrics
record's, as in a run of N steps when ``log_every`` divides N).

Determinism: step s draws everything from a generator seeded by (seed, rank, s); bank chunk
fill j from (seed, rank, j); so a resumed run (the bank is re-sampled from its seeds) repeats
the uninterrupted one. DDP under ``torchrun`` as for diffusion (the run control of
``learn.run``): every rank trains on ``batch_size / world`` transitions, keeps its
own share of the bank, and rank 0 writes.
"""

from __future__ import annotations

import dataclasses
import os
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F

from doppler_cli.console import log
from doppler_cli.envs.regions import RegionSpec
from doppler_cli.envs.registry import task_reward, task_reward_weight
from doppler_cli.errors import InputError
from doppler_cli.ltl import Closure
from doppler_cli.models.critic import (
    CriticConfig,
    TwinCritic,
    critic_payload,
    make_target,
    polyak_update,
    save_critic,
    with_known,
)
from doppler_cli.models.diffusion import OptionDiffusion
from doppler_cli.models.normalizer import LimitsNormalizer
from doppler_cli.models.rgcn import FormulaGraphs
from doppler_cli.runtime import key_generator

from .critic_config import PRESETS, TARGET_MODES, CriticTrainConfig, resolve_config
from .critic_heldout import HeldOut, build_heldout, heldout_agreement
from .critic_targets import (
    BankTargets,
    FreshTargets,
    KnownOutcomes,
    Proposer,
    TargetSource,
    WindowRun,
    bellman_targets,
    diffusion_proposer,
    make_source,
    target_bound,
    td_targets,
)
from .data import (
    CriticData,
    LabelledData,
    check_inputs,
    load_closure,
    load_critic_data,
    split_episodes,
)
from .loop import Done, RunOptions, Tick, Trainer, run
from .run import Dist, RunPaths, check_same_run, check_state_format, check_state_inputs, cpu_state
from .schedules import apply_schedule
from .transitions import TransitionTable, known_terms, progress_windows
from .windows import masked_window_starts, transitions

__all__ = [
    "PRESETS", "TARGET_MODES", "BankTargets", "CriticData", "CriticTrainConfig", "FreshTargets",
    "HeldOut", "Proposer", "TargetSource", "bellman_targets", "build_heldout", "check_inputs",
    "diffusion_proposer", "draw_formulas", "heldout_agreement", "load_closure",
    "load_critic_data", "make_source", "option_label_regions", "proposal_known_terms",
    "resolve_config", "split_episodes", "target_bound",
    "td_targets", "train", "with_task_reward",
]

TRAIN_FORMAT = "doppler.critic-train/1"
_TAG_STEP = 0  # the key of a step's generator (seed, rank, _TAG_STEP, step)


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


def option_label_regions(data: LabelledData) -> dict[str, Any]:
    """The labelling function of ``--option-labels`` as a region spec dict: the dataset's env
    spec regions, which must be over the dataset's propositions and reproduce its
    ``data/labels`` row for row (the critic's features must be the labels its rewards come
    from); InputError otherwise."""
    where = data.base.paths[0]
    spec_d = data.base.env_spec.get("regions") if isinstance(data.base.env_spec, dict) \
        else None
    if not isinstance(spec_d, dict):
        raise InputError("--option-labels: the dataset's env_spec has no regions (the "
                         "labelling function the critic's features need)", path=where)
    spec = RegionSpec.from_dict(spec_d, source=f"{where} env_spec.regions")
    if spec.propositions != list(data.propositions):
        raise InputError(f"--option-labels: the env spec's regions are over "
                         f"{spec.propositions}, data/labels over {list(data.propositions)}",
                         path=where)
    if not np.array_equal(spec.label(data.obs), np.asarray(data.labels, dtype=np.uint8)):
        raise InputError("--option-labels: the env spec's regions do not reproduce "
                         "data/labels (labelled with other regions?)", path=where)
    return spec.to_dict()


def proposal_known_terms(critic: TwinCritic, closure: Closure, gamma: float,
                         true_terminal: bool) -> KnownOutcomes:
    """The ``known`` of :func:`bellman_targets` for a ``known_reward`` critic: (r_Ψ, free,
    the closure row each proposal leaves) (B, M) of proposal features (B, M, O) under φ_k
    rows (B,), from the labels of the proposals' rows (``TwinCritic.option_truth``)
    progressed through the closure."""

    def known(feats: torch.Tensor, next_pos: torch.Tensor
              ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        assign = closure.assignment_indices(critic.option_truth(feats).cpu().numpy())
        tr = progress_windows(closure, next_pos.cpu().numpy()[:, None], assign, gamma)
        r_np, free_np = known_terms(closure, tr.reward, tr.next_formula, true_terminal)
        return (torch.as_tensor(r_np, device=feats.device),
                torch.as_tensor(free_np, device=feats.device),
                torch.as_tensor(tr.next_formula, dtype=torch.long, device=feats.device))

    return known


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


# -- the state ----------------------------------------------------------------------------------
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


class CriticTrainer(Trainer):
    """train-critic's part of the frame: the twin critic, its targets, held-out agreement."""

    name = "train-critic"
    loss_name = "TD loss"
    state_format = TRAIN_FORMAT
    columns = (("td", "td {task.fields[td]}"), ("q", "Q {task.fields[q]}"),
               ("tps", "{task.fields[tps]} tr/s"))

    def __init__(self, data: LabelledData, closure: Closure, config: CriticTrainConfig, *,
                 proposer: Proposer, horizon: int, normalizer: LimitsNormalizer | None,
                 diffusion: OptionDiffusion | None, inputs: Mapping[str, Any] | None,
                 seed: int, preview: bool, preview_formula: str | None,
                 closure_path: str) -> None:
        self.config = config = with_task_reward(config, data.base.env_id)
        self.weight = float(config.task_reward_weight or 0.0)
        # --clip-target: the range of returns of this reward (None: Algorithm 1's target)
        self.bound = target_bound(self.weight) if config.clip_target else None
        self.data, self.closure, self.proposer, self.horizon = data, closure, proposer, horizon
        self.k = horizon - 1
        self.normalizer, self.diffusion = normalizer, diffusion
        self.preview, self.preview_formula = preview, preview_formula
        self.assign = check_inputs(data, closure, closure_path=closure_path,
                                   dataset_path=data.base.paths[0])
        train_eps, held_eps = split_episodes(data.episode_ends, config.holdout, seed)
        self.train_starts = masked_window_starts(data.episode_ends, train_eps, horizon)
        self.held_starts = masked_window_starts(data.episode_ends, held_eps, horizon)
        if len(self.train_starts) == 0:
            raise InputError(f"no training episode has {horizon} steps for one window",
                             path=data.base.paths[0])
        self.inputs = dict(inputs or {"dataset_hash": data.base.content_hash})
        self.regions = option_label_regions(data) if config.option_labels else None
        self.last: dict[str, Any] = {}

    def check_output(self, paths: RunPaths, opts: RunOptions) -> None:
        paths.refuse_existing(resume=opts.resume, force=opts.force, preview=self.preview)
        if self.preview and self.preview_formula is not None:  # a typo must not cost a run
            from doppler_cli.ltl import LTLSyntaxError, parse

            try:
                parse(self.preview_formula, self.closure.propositions)
            except LTLSyntaxError as exc:
                raise InputError(f"--preview-formula: {exc}") from None
        dims, obs_dim = self.config.option_dims, self.data.base.obs_dim
        if dims is not None and max(dims) >= obs_dim:
            raise InputError(f"--option-dims {','.join(map(str, dims))}: the dataset's obs "
                             f"has {obs_dim} dims (0..{obs_dim - 1})")

    def build(self, dd: Dist, batch: int, seed: int) -> None:
        data, config = self.data, self.config
        self.dd, self.batch, self.seed = dd, batch, seed
        if self.diffusion is not None:
            self.diffusion.to(dd.device).eval()  # proposals are sampled where the critic trains
        self.traj = transitions(data.obs, data.action)
        if self.normalizer is None:
            self.normalizer = LimitsNormalizer.fit(self.traj)
        self.critic_cfg = config.critic_config(data.base.obs_dim, data.base.act_dim,
                                               self.horizon, self.closure.propositions,
                                               self.regions, true_terminal=self.weight == 0)
        critic = TwinCritic(self.critic_cfg,
                            LimitsNormalizer.from_state(self.normalizer.to_state()))
        self.critic = self.module = critic.to(dd.device)
        self.target = make_target(self.critic)
        self._target_emb: tuple[torch.Tensor, torch.Tensor] | None = None
        self.optimizer = torch.optim.Adam(self.critic.parameters(), lr=config.lr, foreach=True)

    def load(self, state: Mapping[str, Any], where: Path, dd: Dist, seed: int) -> None:
        _check_resumable(state, path=where, config=self.config, critic_config=self.critic_cfg,
                         inputs=self.inputs, seed=seed, world=dd.world)
        self.critic.load_state_dict(state["critic"])
        self.target.load_state_dict(state["target"])
        self._target_emb = None
        self.last = dict(state.get("last") or {})

    def prepare(self, dd: Dist, step: int, seed: int) -> None:
        closure, config, data, weight = self.closure, self.config, self.data, self.weight
        t_table = time.perf_counter()
        task_rows = task_rewards_of(data.base.env_id, data.obs) if weight > 0 else None
        self.table = TransitionTable.build(closure, self.assign, self.train_starts, self.k,
                                           config.gamma, task_rewards=task_rows,
                                           task_weight=weight,
                                           task_phase=config.task_reward_phase)
        self.table_s = time.perf_counter() - t_table
        pool = np.nonzero(~closure.terminal)[0]
        if weight > 0:
            # The task goes on after the formula is satisfied (learn.transitions): the critic
            # must know Q(s, true, o), which every satisfied formula bootstraps on.
            pool = np.sort(np.append(pool, closure.true_index))
        self.pool = pool
        self.true_row = int(closure.true_index) if weight > 0 else None
        # Held-out sign agreement stays an LTL-only measure (Monte-Carlo LTL outcomes).
        held_pool = np.nonzero(~closure.terminal)[0]
        self.graphs = FormulaGraphs(closure.formulas, closure.propositions, device=dd.device)
        self.all_graphs = self.graphs.all()
        data_n = self.normalizer.normalize(torch.as_tensor(self.traj)).to(dd.device)
        self.run = WindowRun(data_n, torch.as_tensor(data.obs, device=dd.device),
                             torch.as_tensor(self.train_starts, device=dd.device), self.horizon,
                             self.critic, self.proposer, config.n_targets, config.sample_batch)
        self.held: HeldOut | None = None
        if dd.is_main:
            held_run = WindowRun(data_n, self.run.obs,
                                 torch.as_tensor(self.held_starts, device=dd.device),
                                 self.horizon, self.critic, self.proposer, 1, 1)
            self.held = build_heldout(
                closure, self.assign, data.episode_ends, self.held_starts, held_pool, self.k,
                config.gamma, config.eval_pairs, seed,
                lambda w: held_run.windows(torch.as_tensor(w, device=dd.device)), self.critic)
        self.source = make_source(config, dd.world)
        if dd.is_main:
            log(f"train-critic: {len(self.train_starts)} training windows, {len(pool)} "
                f"formulas, {self.table.n_sequences} distinct label sequences (table "
                f"{self.table_s:.1f} s); targets {self.source.mode}"
                + (f" (bank of {config.bank_states} x {config.n_targets})"
                   if self.source.mode == "bank" else "")
                + (f"; reward r_LTL + {weight:g} x task progress"
                   + (" under true only" if config.task_reward_phase == "satisfied" else "")
                   + ", true open until the task is done" if weight > 0 else "")
                + ("; target clipped to the reward's range" if self.bound is not None else "")
                + ("; option labels as critic input" if self.regions is not None else "")
                + ("; option reward computed (Q = r + (1 - end) H)"
                   if config.known_reward else "")
                + ("; H reads the formula the option leaves" if config.next_formula else ""))
        self.gamma_k = float(config.gamma) ** self.k
        known = self.critic_cfg.known_reward
        # The targets' computed part (bellman_targets' known), built once for the run.
        self.known_proposals = (None if known is None else proposal_known_terms(
            self.critic, closure, config.gamma, known["true_terminal"]))

    def start(self, step: int) -> None:
        self.source.setup(self.run, self.seed, self.dd.rank, step)  # the bank's first fill

    def provenance_config(self, dd: Dist) -> dict[str, Any]:
        return {"train": self.config.to_dict(), "critic": self.critic_cfg.to_dict(),
                "world_size": dd.world, "device": dd.device.type, "inputs": self.inputs}

    def target_embeddings(self) -> tuple[torch.Tensor, torch.Tensor]:
        """The target encoder's closure embeddings, computed once per Polyak update: between
        two updates the target weights and the graph are the same, so is the embedding."""
        if self._target_emb is None:
            with torch.no_grad():
                self._target_emb = self.target.embed(self.all_graphs)
        return self._target_emb

    def step(self, step: int) -> torch.Tensor:
        config, critic, k, dev = self.config, self.critic, self.k, self.dd.device
        self.source.maintain(step)
        apply_schedule(self.optimizer, config.lr_schedule, config.lr, step, config.steps)
        gen = key_generator(self.seed, self.dd.rank, _TAG_STEP, step)
        which, proposals = self.source.batch(self.batch, gen, step)
        phi = draw_formulas(self.pool, self.batch, gen, true_index=self.true_row,
                            true_share=config.true_share)
        r_np, d_np, nxt_np = self.table.lookup(which.cpu().numpy(), phi)
        win = self.run.windows(which)
        act = self.critic_cfg.act_dim
        s0, sk = win[:, 0, act:], win[:, k, act:]
        option = critic.option_features(win)
        self.reward = torch.as_tensor(r_np, device=dev)
        self.done = torch.as_tensor(d_np, device=dev)
        # The closure's shared-subtree DAG is small (models.rgcn): encode it whole, once per
        # encoder, and gather each row's formula.
        self.y, _ = bellman_targets(
            self.target, sk, self.all_graphs, torch.as_tensor(nxt_np, device=dev), proposals,
            self.reward, self.done, gamma=config.gamma, k=k, noise_std=config.noise_std,
            noise_clip=config.noise_clip, generator=gen, embeddings=self.target_embeddings(),
            bound=self.bound, known=self.known_proposals)
        known = None
        if self.critic_cfg.known_reward is not None:
            known = self._known_windows(which.cpu().numpy(), phi)
        after = known[2] if known is not None and self.critic_cfg.next_formula else None
        q1, q2 = self.net(s0, option, self.all_graphs, torch.as_tensor(phi, device=dev), after)
        if known is not None:
            r_own, free_own, _ = known
            q1, q2 = with_known(q1, r_own, free_own), with_known(q2, r_own, free_own)
        loss = F.mse_loss(q1, self.y) + F.mse_loss(q2, self.y)
        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        self.optimizer.step()
        if (step + 1) % config.target_every == 0:
            polyak_update(self.target, critic, config.tau)
            self._target_emb = None
        self.qd = q1.detach()
        return loss

    # -- the known reward (models.critic, "Known reward") ----------------------------------------
    def _known_windows(self, which: np.ndarray, phi: np.ndarray
                       ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """(r_Ψ, free, φ_k's closure row) of the batch's data windows under their formulas,
        from the table."""
        assert self.critic_cfg.known_reward is not None
        r, nxt = self.table.ltl_lookup(which, phi)
        r_np, free_np = known_terms(self.closure, r, nxt,
                                    self.critic_cfg.known_reward["true_terminal"])
        dev = self.dd.device
        return (torch.as_tensor(r_np, device=dev), torch.as_tensor(free_np, device=dev),
                torch.as_tensor(nxt, dtype=torch.long, device=dev))

    def fields(self, tick: Tick) -> dict[str, str]:
        qd = self.qd
        return {"td": f"{tick.value:.4f}",
                "q": f"{float(qd.mean()):+.3f} [{float(qd.min()):+.2f}, {float(qd.max()):+.2f}]",
                "tps": f"{tick.rate:.0f}"}

    def record(self, tick: Tick) -> dict[str, Any]:
        qd = self.qd
        self.last = {
            "step": tick.step, "td_loss": tick.value, "td_loss_mean": tick.mean,
            "q1_mean": float(qd.mean()), "q1_std": float(qd.std()),
            "q1_min": float(qd.min()), "q1_max": float(qd.max()),
            "target_mean": float(self.y.mean()),
            "reward_mean": float(self.reward.mean()),
            "done_frac": float(self.done.float().mean()),
            "gamma_k": self.gamma_k,
            "transitions_per_s": tick.rate,
            "proposal_samples": self.source.samples,
            "proposal_s": self.source.seconds,
            "elapsed_s": tick.elapsed_total,
        }
        if self.held is not None:
            self.last.update(heldout_agreement(self.critic, self.graphs, self.held))
        return self.last

    def state_body(self) -> dict[str, Any]:
        return {
            "critic_config": self.critic.config.to_dict(),
            "train_config": self.config.to_dict(),
            "inputs": dict(self.inputs),
            "critic": cpu_state(self.critic),
            "target": cpu_state(self.target),
        }

    def state_last(self) -> tuple[str, Any]:
        return ("last", dict(self.last))

    def final_agreement(self) -> dict[str, Any]:
        """The held-out agreement of the critic as it is now (empty without held-out pairs)."""
        return heldout_agreement(self.critic, self.graphs, self.held) \
            if self.held is not None else {}

    def payload(self, done: Done, final: Mapping[str, Any]) -> dict[str, Any]:
        """The checkpoint as of ``done`` with held-out agreement ``final``: the output's, or a
        snapshot's."""
        config, data, dd, weight = self.config, self.data, done.dist, self.weight
        last = self.last
        training = {
            "steps": done.step, "final_td_loss": last.get("td_loss"), "seed": done.seed,
            "batch_size": config.batch_size, "targets": config.targets,
            "world_size": dd.world, "k": self.k, "gamma": config.gamma,
            "task_reward_weight": weight, "true_share": config.true_share,
            "task_reward_phase": config.task_reward_phase,
            "reward": ("r_LTL + w (R(s_k) - R(s_0))"
                       + (" under phi = true only" if config.task_reward_phase == "satisfied"
                          else "")
                       + ", R = clip(coverage / 0.95, 0, 1); true is terminal only once "
                       "R = 1" if weight > 0 else "r_LTL"),
            "label_convention": "option from row i is charged with labels of rows "
                                "i+1..i+k (learn.transitions)",
            # absent = Algorithm 1's unclipped target (checkpoints of earlier runs)
            **({"target_clip": [-self.bound, self.bound]} if self.bound is not None else {}),
            "inputs": self.inputs, "closure_formulas": len(self.closure),
            **{key: v for key, v in final.items() if v is not None},
        }
        return critic_payload(self.critic, env_id=data.base.env_id,
                              env_spec=data.base.env_spec, training=training,
                              provenance=done.provenance)

    def snapshot(self, done: Done, path: Path) -> None:
        save_critic(path, self.payload(done, self.final_agreement()), force=True)

    def finish(self, done: Done) -> dict[str, Any]:
        config, data, dd, paths, weight = self.config, self.data, done.dist, done.paths, \
            self.weight
        critic, last = self.critic, self.last
        final = self.final_agreement()
        payload = self.payload(done, final)
        save_critic(paths.output, payload, force=done.replace)
        summary = {
            "output": str(paths.output), "content_hash": payload["content_hash"],
            "env_id": data.base.env_id, "steps": done.step, "targets": config.targets,
            "final_td_loss": last.get("td_loss"),
            "transitions_per_s": round(done.rate_of * config.batch_size, 1),
            "elapsed_s": round(done.elapsed, 2),
            "table_s": round(self.table_s, 3), "label_sequences": self.table.n_sequences,
            "task_reward_weight": weight,
            "proposal_samples": self.source.samples,
            "proposal_s": round(self.source.seconds, 2),
            "params": sum(p.numel() for p in critic.parameters()), "world_size": dd.world,
            "device": dd.device.type, "state": str(paths.state), "metrics": str(paths.metrics),
            **{key: v for key, v in final.items() if v is not None},
        }
        if self.preview:
            from .previews import write_critic_map

            write_critic_map(paths.preview, critic, self.proposer, data.base.env_id,
                             self.closure, obs=data.obs, formula=self.preview_formula,
                             seed=done.seed, force=done.replace)
            summary["preview"] = str(paths.preview)
        return summary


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
    snapshot_every: int | None = None,
) -> dict[str, Any] | None:
    """Train the twin critic and write its checkpoint; the summary dict on rank 0.

    ``diffusion`` gives the proposer, the normalizer and the horizon; without it (tests)
    pass ``proposer``, ``horizon`` and optionally ``normalizer`` (default: fitted on the
    data). ``inputs`` are the content hashes a resume must match (dataset, closure,
    diffusion). Raises InputError for bad input, WorkError when the TD loss goes non-finite or a
    write fails,
    TrainingInterrupted on SIGTERM/SIGINT after saving the state. ``threads`` sets torch's
    CPU threads (per process): the critic's ops are small (graphs of a few hundred nodes,
    256-wide MLPs), so one thread per process is often faster than two, and much faster
    when the cores are shared with other jobs. ``snapshot_every`` N also writes the
    checkpoint as of steps N, 2N, ... beside the output (``<stem>.step-<N>.pt``).
    """
    if diffusion is not None:
        horizon = diffusion.config.horizon
        normalizer = normalizer or diffusion.normalizer
        proposer = proposer or diffusion_proposer(diffusion)
    if horizon is None or proposer is None:
        raise ValueError("train() needs a diffusion model, or a proposer and a horizon")
    trainer = CriticTrainer(data, closure, config, proposer=proposer, horizon=horizon,
                            normalizer=normalizer, diffusion=diffusion, inputs=inputs, seed=seed,
                            preview=preview, preview_formula=preview_formula,
                            closure_path=closure_path)
    return run(trainer, RunOptions(output=output, seed=seed, device=device, resume=resume,
                                   force=force, threads=threads, argv=argv,
                                   show_progress=show_progress, input_paths=input_paths,
                                   snapshot_every=snapshot_every))
