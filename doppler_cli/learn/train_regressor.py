"""Training LTLDoG-R's satisfaction regressor R(x_t, t, φ) (``doppler train-regressor``).

One step, for a batch of B (window, formula) pairs:

1. candidates: ``candidates x B`` pairs, a window of ``horizon`` rows (the plan model's
   horizon) drawn uniformly from the training episodes and a formula drawn uniformly from the
   non-terminal rows of the closure (the training tasks and everything they progress to:
   the formulas the planner will hand the method);
2. labels: the EXACT finite-trace verdict of φ on the window's labels (:func:`window_labels`):
   φ is progressed through the closure's transition table along the labels of rows 1..H-1 and
   judged with final (LTLf) semantics, ``verdict(·, final=True)``, when still open;
3. balanced batch: B/2 positives and B/2 negatives drawn from the candidates (with
   replacement), because a random long window rarely satisfies a nested Until and a
   regressor trained on the raw prevalence learns to say "no" (``balance=False`` keeps the
   first B candidates as drawn);
4. noise: ``x_t = q(x_t | x_0)`` with the PLAN MODEL's own schedule (``q_sample``) at a
   uniform step t in 0..T-1, the start state inpainted from x_0 exactly as the plan model is
   trained and sampled (so R sees what the sampler's ``x_t`` looks like);
5. BCE with logits on the label, one Adam step.

Label convention (the planner's, ``learn.transitions``): a pair (s, φ) means "φ has already
been progressed by L(s)", so the plan's row 0 (the current state) is not labelled again and
the verdict is over the labels of rows 1..H-1 -- what the planner will progress φ on when it
executes the plan.

Files beside the output ``RUN/regressor.pt``: ``regressor.train.pt`` (resume state) and
``regressor.metrics.jsonl`` (provenance header, then one record per ``log_every`` steps).
Determinism: step s draws everything from a generator seeded by (seed, s), so a resumed run
repeats the uninterrupted one bit for bit (the checkpoint holds no timings). One process (no
DDP): the regressor is small next to the plan model.
"""

from __future__ import annotations

import contextlib
import dataclasses
import os
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from torch import Tensor

from doppler_cli.artifacts import make_provenance
from doppler_cli.console import log, progress
from doppler_cli.errors import InputError
from doppler_cli.ltl import Closure, verdict
from doppler_cli.models.checkpoint import save_torch_atomic
from doppler_cli.models.diffusion import OptionDiffusion
from doppler_cli.models.normalizer import LimitsNormalizer
from doppler_cli.models.regressor import (
    RegressorConfig,
    SatisfactionRegressor,
    regressor_payload,
    save_regressor,
)
from doppler_cli.models.rgcn import FormulaGraphs
from doppler_cli.runtime import StopSignals, key_generator, resolve_device, set_threads

from .run import (
    Metrics,
    RunPaths,
    StateSaves,
    apply_preset,
    check_at_least,
    check_finite_loss,
    check_holdout,
    check_lr,
    check_same_run,
    check_state_format,
    check_state_inputs,
    cpu_state,
    open_state,
    restore_progress,
    state_payload,
)
from .train_critic import CriticData, check_inputs, split_episodes
from .transitions import progress_windows, window_assignments
from .windows import masked_window_starts, transitions

__all__ = [
    "LABEL_DEFINITION",
    "PRESETS",
    "RegressorTrainConfig",
    "balanced_pick",
    "evaluate",
    "final_satisfied",
    "noisy",
    "resolve_config",
    "train",
    "window_labels",
]

TRAIN_FORMAT = "doppler.regressor-train/1"
_TAG_STEP, _TAG_EVAL = 10, 11
LABEL_DEFINITION = ("verdict(phi progressed on the labels of window rows 1..H-1, final=True) "
                    "== satisfied (learn.train_regressor)")


# -- configuration ------------------------------------------------------------------------------
@dataclass(frozen=True)
class RegressorTrainConfig:
    """A preset with its overrides applied."""

    batch_size: int
    lr: float
    steps: int
    dim: int
    dim_mults: tuple[int, ...]
    hidden: int
    checkpoint_every: int
    log_every: int
    eval_pairs: int
    candidates: int = 4
    balance: bool = True
    gnn_hidden: int = 32
    gnn_layers: int = 8
    kernel_size: int = 5
    holdout: float = 0.05

    def to_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        d["dim_mults"] = list(self.dim_mults)
        return d

    def model_config(self, plan: OptionDiffusion, propositions: Sequence[str]
                     ) -> RegressorConfig:
        pc = plan.config
        return RegressorConfig(obs_dim=pc.obs_dim, act_dim=pc.act_dim, horizon=pc.horizon,
                               n_diffusion_steps=pc.n_diffusion_steps,
                               propositions=tuple(propositions), dim=self.dim,
                               dim_mults=self.dim_mults, kernel_size=self.kernel_size,
                               hidden=self.hidden, gnn_hidden=self.gnn_hidden,
                               gnn_layers=self.gnn_layers)


PRESETS: dict[str, dict[str, Any]] = {
    # Seconds, for tests: two levels of width 8.
    "tiny": dict(batch_size=32, lr=1e-3, steps=200, dim=8, dim_mults=(1, 2), hidden=64,
                 checkpoint_every=100, log_every=10, eval_pairs=256),
    # The 2-core CPU default: LTLDoG's encoder shape (four down-sampling levels) at a quarter
    # of its width. The encoder's convolutions are nearly all of a step's cost (measured for
    # 128 windows of 384 steps, one thread on a loaded 2-core machine: 1.3 s at dim 16, 0.64 s
    # at dim 8), so width is what the CPU budget buys. lr and steps are not tuned.
    "small": dict(batch_size=128, lr=1e-3, steps=3000, dim=8, dim_mults=(1, 2, 4, 8),
                  hidden=256, checkpoint_every=500, log_every=100, eval_pairs=1024),
    # LTLDoG's regressor scale (dim 32, batch 512, lr 2e-4, 125k steps): for a GPU.
    "paper": dict(batch_size=512, lr=2e-4, steps=125_000, dim=32, dim_mults=(1, 2, 4, 8),
                  hidden=512, checkpoint_every=5000, log_every=100, eval_pairs=2048),
}


def resolve_config(preset: str, overrides: Mapping[str, Any] | None = None
                   ) -> RegressorTrainConfig:
    """The preset's values with the non-None ``overrides`` applied; InputError when invalid."""
    values = apply_preset(PRESETS, preset, overrides, RegressorTrainConfig.__dataclass_fields__,
                          "regressor training")
    values["dim_mults"] = tuple(int(m) for m in values["dim_mults"])
    cfg = RegressorTrainConfig(**values)
    check_at_least(cfg, ("batch_size", "steps", "dim", "hidden", "checkpoint_every",
                         "log_every", "candidates", "gnn_hidden", "gnn_layers"), 1)
    check_at_least(cfg, ("eval_pairs",), 0)
    check_lr(cfg.lr)
    check_holdout(cfg.holdout)
    if cfg.dim % 8:
        raise InputError(f"--dim must be a multiple of 8 (GroupNorm groups), got {cfg.dim}")
    return cfg


# -- labels -------------------------------------------------------------------------------------
def final_satisfied(closure: Closure) -> np.ndarray:
    """(F,) bool: whether a run that ends with closure formula f is satisfied, i.e.
    ``verdict(f, final=True) == "satisfied"`` (``true``; open formulas by LTLf semantics)."""
    return np.asarray([verdict(f, final=True) == "satisfied" for f in closure.formulas],
                      dtype=bool)


def window_labels(closure: Closure, assign: np.ndarray, starts: np.ndarray,
                  formula_rows: np.ndarray, horizon: int,
                  satisfied: np.ndarray | None = None) -> np.ndarray:
    """(N,) bool: does the window of ``horizon`` rows from ``starts[n]`` satisfy closure formula
    ``formula_rows[n]``? φ is progressed along the assignments of rows ``start + 1 ..
    start + horizon - 1`` (the label convention of the module docstring) through the closure
    table, and judged by :func:`final_satisfied` at the end. ``satisfied`` caches that table.

    Vectorized over windows: one table lookup per step for all N (equal to step-by-step
    ``ltl.progress`` + ``verdict(final=True)``; the tests check it on hand-made sequences)."""
    ok = final_satisfied(closure) if satisfied is None else satisfied
    seq = window_assignments(assign, np.asarray(starts, dtype=np.int64), horizon - 1)
    out = progress_windows(closure, np.asarray(formula_rows, dtype=np.int64), seq, 1.0)
    return ok[out.next_formula]


def balanced_pick(labels: np.ndarray, batch: int, gen: torch.Generator) -> np.ndarray:
    """Indices of ``batch`` candidates, half positive and half negative (with replacement);
    the first ``batch`` when one class is missing."""
    pos = np.nonzero(labels)[0]
    neg = np.nonzero(~labels)[0]
    if len(pos) == 0 or len(neg) == 0:
        return np.arange(batch)
    n_pos = batch // 2
    ip = torch.randint(len(pos), (n_pos,), generator=gen).numpy()
    ineg = torch.randint(len(neg), (batch - n_pos,), generator=gen).numpy()
    return np.concatenate([pos[ip], neg[ineg]])


@dataclass
class _Pairs:
    """Labelled (window, formula) pairs with fixed noise: the held-out evaluation set."""

    x0: Tensor
    formulas: Tensor
    labels: Tensor
    noise: Tensor


def noisy(plan: OptionDiffusion, x0: Tensor, t: Tensor, noise: Tensor) -> Tensor:
    """``x_t ~ q(x_t | x_0)`` under the plan model's schedule, start inpainted from x0 (what
    the plan model is trained on and what its sampler's x_t look like). x0 (B, D, H)."""
    return plan.inpaint(plan.q_sample(x0, t, noise), x0[:, :, :1])


@torch.no_grad()
def evaluate(model: SatisfactionRegressor, plan: OptionDiffusion, graphs: Any, pairs: _Pairs
             ) -> dict[str, float]:
    """Held-out accuracy of sign(R) at t = 0 (almost clean) and t = T/2."""
    was = model.training
    model.eval()
    out: dict[str, float] = {}
    try:
        emb = model.embed(graphs)[pairs.formulas]
        n = len(pairs.labels)
        for name, step in (("t0", 0), ("mid", plan.n_steps // 2)):
            t = torch.full((n,), step, dtype=torch.long, device=pairs.x0.device)
            logit = model.logits(noisy(plan, pairs.x0, t, pairs.noise), t, emb)
            out[f"eval_acc_{name}"] = float(((logit > 0) == pairs.labels).float().mean())
    finally:
        model.train(was)
    return out


# -- state files --------------------------------------------------------------------------------
def _state_payload(*, step: int, model: SatisfactionRegressor, opt: torch.optim.Optimizer,
                   config: RegressorTrainConfig, seed: int, inputs: Mapping[str, Any],
                   elapsed: float, last: Mapping[str, Any]) -> dict[str, Any]:
    # One process (no DDP): no world_size.
    return state_payload(
        format=TRAIN_FORMAT, step=step, seed=seed, world=None, body={
            "model_config": model.config.to_dict(), "train_config": config.to_dict(),
            "inputs": dict(inputs), "model": cpu_state(model),
        }, optimizer=opt, elapsed=elapsed, last=("last", dict(last)))


def _check_resumable(state: Mapping[str, Any], *, path: Path, config: RegressorTrainConfig,
                     model_config: RegressorConfig, inputs: Mapping[str, Any], seed: int) -> None:
    """Refuse (InputError) a training state of another run."""
    where = str(path)
    check_state_format(state, TRAIN_FORMAT, "regressor", where)
    check_state_inputs(state, inputs, where)
    check_same_run(state, where, settings=config.to_dict(), model_key="model_config",
                   model_config=model_config.to_dict(), model_what="regressor", seed=seed)


# -- the loop -----------------------------------------------------------------------------------
def train(
    data: CriticData,
    closure: Closure,
    plan: OptionDiffusion,
    config: RegressorTrainConfig,
    output: str | os.PathLike[str],
    *,
    plan_hash: str | None = None,
    env_spec: Mapping[str, Any] | None = None,
    inputs: Mapping[str, Any] | None = None,
    input_paths: Sequence[str] = (),
    seed: int = 0,
    device: str = "cpu",
    resume: bool = False,
    force: bool = False,
    argv: list[str] | None = None,
    show_progress: bool = True,
    closure_path: str = "<closure>",
    threads: int | None = None,
) -> dict[str, Any]:
    """Train the regressor for the long-horizon ``plan`` model and write its checkpoint;
    returns the summary dict.

    ``plan_hash`` (the plan checkpoint's content hash) is recorded so the planner can refuse
    another plan model; ``inputs`` are the content hashes a resume must match. Raises
    InputError for bad input, WorkError when the loss goes non-finite, TrainingInterrupted on
    SIGTERM/SIGINT after saving the state. ``threads`` sets torch's CPU threads.
    """
    paths = RunPaths.of(output)
    horizon = plan.config.horizon
    dataset_path = data.base.paths[0]
    assign = check_inputs(data, closure, closure_path=closure_path, dataset_path=dataset_path)
    train_eps, held_eps = split_episodes(data.episode_ends, config.holdout, seed)
    train_starts = masked_window_starts(data.episode_ends, train_eps, horizon)
    held_starts = masked_window_starts(data.episode_ends, held_eps, horizon)
    if len(train_starts) == 0:
        raise InputError(f"no training episode has {horizon} steps for one window of the plan "
                         f"model's horizon", path=dataset_path)
    paths.refuse_existing(resume=resume, force=force)
    inputs = dict(inputs or {"dataset_hash": data.base.content_hash, "plan_hash": plan_hash})
    dev = resolve_device(device)
    set_threads(threads)

    plan = plan.to(dev).eval()
    model_cfg = config.model_config(plan, closure.propositions)
    torch.manual_seed(seed)  # initial weights: a function of the seed only
    model = SatisfactionRegressor(model_cfg, LimitsNormalizer.from_state(
        plan.normalizer.to_state())).to(dev)
    opt = torch.optim.Adam(model.parameters(), lr=config.lr, foreach=True)
    step, elapsed_before = 0, 0.0
    last: dict[str, Any] = {}
    state_obj = open_state(paths, resume=resume)
    if state_obj is not None:
        _check_resumable(state_obj, path=paths.state, config=config, model_config=model_cfg,
                         inputs=inputs, seed=seed)
        model.load_state_dict(state_obj["model"])
        last = dict(state_obj.get("last") or {})
        step, elapsed_before = restore_progress(state_obj, opt, paths)

    satisfied = final_satisfied(closure)
    pool = np.nonzero(~closure.terminal)[0]
    graphs = FormulaGraphs(closure.formulas, closure.propositions, device=dev).all()
    # Windows in the plan model's units, channels layout: (T, D) rows gathered per batch.
    data_n = plan.normalizer.normalize(torch.as_tensor(
        transitions(data.obs, data.action)).to(dev))
    offsets = torch.arange(horizon, device=dev)

    def windows(starts: np.ndarray) -> Tensor:
        rows = torch.as_tensor(starts, device=dev)[:, None] + offsets
        return data_n[rows].transpose(1, 2).contiguous()

    # Prevalence of satisfaction among random pairs (what balancing corrects).
    probe = np.random.default_rng(np.random.SeedSequence([seed, _TAG_EVAL, 1]))
    pw = train_starts[probe.integers(0, len(train_starts), 4096)]
    positive_rate = float(window_labels(closure, assign, pw,
                                        pool[probe.integers(0, len(pool), 4096)], horizon,
                                        satisfied).mean())
    held: _Pairs | None = None
    if config.eval_pairs and len(held_starts):
        rng = np.random.default_rng(np.random.SeedSequence([seed, _TAG_EVAL]))
        n_cand = max(8 * config.eval_pairs, 4096)
        w = held_starts[rng.integers(0, len(held_starts), n_cand)]
        f = pool[rng.integers(0, len(pool), n_cand)]
        lab = window_labels(closure, assign, w, f, horizon, satisfied)
        pick = balanced_pick(lab, min(config.eval_pairs, n_cand),
                             key_generator(seed, _TAG_EVAL, 2))
        x0 = windows(w[pick])
        held = _Pairs(x0=x0, formulas=torch.as_tensor(f[pick], device=dev),
                      labels=torch.as_tensor(lab[pick], device=dev),
                      noise=torch.randn(x0.shape, generator=key_generator(seed, _TAG_EVAL, 3)
                                        ).to(dev))
    log(f"train-regressor: {len(train_starts)} training windows of {horizon} steps, "
        f"{len(pool)} formulas, {positive_rate:.1%} of random pairs satisfied"
        + (" (balanced batches)" if config.balance else ""))

    provenance = make_provenance(
        argv=argv, seed=seed,
        config={"train": config.to_dict(), "regressor": model_cfg.to_dict(),
                "device": dev.type, "inputs": inputs},
        inputs=list(input_paths))
    metrics = Metrics(paths.metrics, provenance, step if state_obj else None)
    t_start = time.perf_counter()
    first_step = step
    recent: list[float] = []
    cand_pos: list[float] = []
    bar = None
    if show_progress:
        from rich.progress import TextColumn

        bar = progress(TextColumn("loss {task.fields[loss]}"),
                       TextColumn("acc {task.fields[acc]}"))

    def save_state() -> None:
        save_torch_atomic(paths.state, _state_payload(
            step=step, model=model, opt=opt, config=config, seed=seed, inputs=inputs,
            elapsed=elapsed_before + time.perf_counter() - t_start, last=last), force=True)

    saves = StateSaves(save_state, paths.state, every=config.checkpoint_every,
                       steps=config.steps, resumed_at=step if state_obj else None)

    try:
        with StopSignals() as stop, (bar or contextlib.nullcontext()):
            task = bar.add_task("train-regressor", total=config.steps, completed=step,
                                loss="-", acc="-") if bar is not None else None
            model.train()
            b = config.batch_size
            while step < config.steps:
                gen = key_generator(seed, _TAG_STEP, step)
                n_cand = b * config.candidates
                w = train_starts[torch.randint(len(train_starts), (n_cand,), generator=gen
                                               ).numpy()]
                f = pool[torch.randint(len(pool), (n_cand,), generator=gen).numpy()]
                lab = window_labels(closure, assign, w, f, horizon, satisfied)
                cand_pos.append(float(lab.mean()))
                pick = balanced_pick(lab, b, gen) if config.balance else np.arange(b)
                x0 = windows(w[pick])
                t = torch.randint(plan.n_steps, (b,), generator=gen).to(dev)
                noise = torch.randn(x0.shape, generator=gen).to(dev)
                y = torch.as_tensor(lab[pick], dtype=torch.float32, device=dev)
                logit = model(noisy(plan, x0, t, noise), t, graphs,
                              torch.as_tensor(f[pick], device=dev))
                loss = F.binary_cross_entropy_with_logits(logit, y)
                opt.zero_grad(set_to_none=True)
                loss.backward()
                opt.step()
                step += 1
                value = float(loss.detach())
                check_finite_loss(value, step=step, what="BCE loss", state=paths.state,
                                  last_good=saves.last_good)
                recent.append(value)
                acc = float(((logit.detach() > 0) == (y > 0.5)).float().mean())
                if bar is not None and task is not None:
                    bar.update(task, completed=step, loss=f"{value:.4f}", acc=f"{acc:.2f}")
                if step % config.log_every == 0 or step == config.steps:
                    elapsed = time.perf_counter() - t_start
                    last = {
                        "step": step, "loss": value, "loss_mean": sum(recent) / len(recent),
                        "train_acc": acc, "batch_pos_frac": float(y.mean()),
                        "candidate_pos_frac": sum(cand_pos) / len(cand_pos),
                        "pairs_per_s": (step - first_step) * b / max(elapsed, 1e-9),
                        "elapsed_s": elapsed_before + elapsed,
                    }
                    if held is not None:
                        last.update(evaluate(model, plan, graphs, held))
                    metrics.write(last)
                    recent, cand_pos = [], []
                saves.after_step(step, stopping=stop.signum is not None, signum=stop.signum)
            saves.finish(step)
    finally:
        metrics.close()

    elapsed = time.perf_counter() - t_start
    final = evaluate(model, plan, graphs, held) if held is not None else {}
    training = {
        "steps": step, "seed": seed, "batch_size": config.batch_size,
        "final_loss": last.get("loss"), "positive_rate": positive_rate,
        "balanced": config.balance, "label": LABEL_DEFINITION, "inputs": inputs,
        "closure_formulas": len(closure), "eval_pairs": len(held.labels) if held else 0,
        **final,
    }
    pc = plan.config
    payload = regressor_payload(
        model, env_id=data.base.env_id, env_spec=env_spec or data.base.env_spec,
        plan={"content_hash": plan_hash, "horizon": pc.horizon,
              "n_diffusion_steps": pc.n_diffusion_steps},
        training=training, provenance=provenance)
    save_regressor(paths.output, payload, force=force or resume)
    pps = (step - first_step) * config.batch_size / elapsed if step > first_step else 0.0
    return {
        "output": str(paths.output), "content_hash": payload["content_hash"],
        "env_id": data.base.env_id, "steps": step, "horizon": pc.horizon,
        "final_loss": last.get("loss"), "train_acc": last.get("train_acc"),
        "positive_rate": round(positive_rate, 4), "pairs_per_s": round(pps, 1),
        "elapsed_s": round(elapsed, 2),
        "params": sum(p.numel() for p in model.parameters()), "device": dev.type,
        "state": str(paths.state), "metrics": str(paths.metrics), **final,
    }

