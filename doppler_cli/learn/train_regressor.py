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

``--target value`` (LTLDoG-R as its reference trains it: a regression of the continuous DTL
value with MSE) keeps steps 1-4 (the exact verdict still balances the batch and scores the
accuracy metrics) and regresses R on the window's continuous satisfaction value instead,
with MSE::

    v = tanh(rho(φ, positions of window rows 1..H-1) / value_scale)

``rho`` the smooth robustness of :class:`~doppler_cli.models.ltl_score.LTLScore` (region
margins in units of the region's size, log-sum-exp at its default temperature) over the
regions the dataset was labelled with. Why tanh and not rho itself: rho is unbounded (a
window far from every region has margins of many region sizes, and a subformula decided at
the trace's end is +-``BIG``), so MSE on it would be dominated by a few far or degenerate
windows; tanh bounds the target to (-1, 1) and keeps its sign, the verdict wherever the margins
are clear of 0, which is what the guide's stopping rule reads (R > 0: satisfied). The
reference regresses its DTL value unsquashed, in normalized position units, where it is
bounded by the map's extent; ``value_scale`` (default 4 region sizes, one Maze2d-medium cell)
keeps the squashed value graded over a few cells so the regressor's gradient still points
somewhere far from a region. The checkpoint's config records ``target: value``; the classifier's
checkpoints, states and metrics are as they were (no ``target`` key).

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

import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from torch import Tensor

from doppler_cli.console import log
from doppler_cli.envs.regions import RegionSpec
from doppler_cli.errors import InputError
from doppler_cli.ltl import Closure, Formula, verdict
from doppler_cli.models.diffusion import OptionDiffusion
from doppler_cli.models.ltl_score import LTLScore
from doppler_cli.models.normalizer import LimitsNormalizer
from doppler_cli.models.regressor import (
    RegressorConfig,
    SatisfactionRegressor,
    regressor_payload,
    save_regressor,
)
from doppler_cli.models.rgcn import FormulaGraphs
from doppler_cli.runtime import key_generator

from .data import LabelledData, check_inputs, split_episodes
from .loop import Done, RunOptions, Tick, Trainer, run
from .regressor_config import PRESETS, RegressorTrainConfig, resolve_config
from .run import Dist, check_same_run, check_state_format, check_state_inputs, cpu_state
from .transitions import progress_windows, window_assignments
from .windows import masked_window_starts, transitions

__all__ = [
    "LABEL_DEFINITION",
    "PRESETS",
    "VALUE_DEFINITION",
    "RegressorTrainConfig",
    "balanced_pick",
    "dataset_regions",
    "evaluate",
    "final_satisfied",
    "noisy",
    "resolve_config",
    "train",
    "window_labels",
    "window_values",
]

TRAIN_FORMAT = "doppler.regressor-train/1"
_TAG_STEP, _TAG_EVAL = 10, 11
LABEL_DEFINITION = ("verdict(phi progressed on the labels of window rows 1..H-1, final=True) "
                    "== satisfied (learn.train_regressor)")
VALUE_DEFINITION = ("tanh(LTLScore(phi, positions of window rows 1..H-1) / value_scale), the "
                    "smooth robustness over the dataset's regions (learn.train_regressor)")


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


def window_values(score: LTLScore, xy: Tensor, formulas: Sequence[Formula],
                  starts: np.ndarray, horizon: int, scale: float) -> Tensor:
    """(N,) the continuous satisfaction value ``tanh(rho / scale)`` of the window of
    ``horizon`` rows from ``starts[n]`` for ``formulas[n]``: ``rho`` the smooth robustness
    (``score``) of the positions ``xy`` (T, 2) of rows ``start + 1 .. start + horizon - 1``
    (the label convention of the module docstring)."""
    rows = torch.as_tensor(np.asarray(starts, dtype=np.int64))[:, None] + torch.arange(
        1, horizon)
    with torch.no_grad():
        return torch.tanh(score(list(formulas), xy[rows]) / scale)


def dataset_regions(path: str | os.PathLike[str]) -> RegionSpec | None:
    """The region spec a dataset was labelled with (its ``regions`` attr, ``doppler
    label``; of the first part for a shard directory), None when it has none."""
    from doppler_cli.artifacts import open_dataset
    from doppler_cli.envs.labeling import dataset_parts

    with open_dataset(dataset_parts(path)[0]) as ds:
        raw = ds.attrs.get("regions")
    return RegionSpec.from_dict(raw, source=str(path)) if isinstance(raw, dict) else None


def _score_regions(data: LabelledData, regions: RegionSpec | None) -> RegionSpec:
    """The regions the value target is scored over: the labelling's, else the env spec's,
    else the env's own."""
    if regions is not None:
        return regions
    raw = data.base.env_spec.get("regions") if isinstance(data.base.env_spec, dict) else None
    if isinstance(raw, dict):
        return RegionSpec.from_dict(raw, source=data.base.paths[0])
    from doppler_cli.envs.registry import make

    env = make(data.base.env_id)
    try:
        return env.region_spec
    finally:
        env.close()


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
    values: Tensor | None = None  # the value target's v of each pair (None: a classifier)


def noisy(plan: OptionDiffusion, x0: Tensor, t: Tensor, noise: Tensor) -> Tensor:
    """``x_t ~ q(x_t | x_0)`` under the plan model's schedule, start inpainted from x0 (what
    the plan model is trained on and what its sampler's x_t look like). x0 (B, D, H)."""
    return plan.inpaint(plan.q_sample(x0, t, noise), x0[:, :, :1])


@torch.no_grad()
def evaluate(model: SatisfactionRegressor, plan: OptionDiffusion, graphs: Any, pairs: _Pairs
             ) -> dict[str, float]:
    """Held-out accuracy of sign(R) at t = 0 (almost clean) and t = T/2 (and, for a value
    regressor, the mean squared error against the pairs' values)."""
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
            if pairs.values is not None:
                out[f"eval_mse_{name}"] = float(F.mse_loss(logit, pairs.values))
    finally:
        model.train(was)
    return out


# -- the trainer --------------------------------------------------------------------------------
def _check_resumable(state: Mapping[str, Any], *, path: Path, config: RegressorTrainConfig,
                     model_config: RegressorConfig, inputs: Mapping[str, Any], seed: int) -> None:
    """Refuse (InputError) a training state of another run."""
    where = str(path)
    check_state_format(state, TRAIN_FORMAT, "regressor", where)
    check_state_inputs(state, inputs, where)
    check_same_run(state, where, settings=config.to_dict(), model_key="model_config",
                   model_config=model_config.to_dict(), model_what="regressor", seed=seed)


class RegressorTrainer(Trainer):
    """train-regressor's part of the frame (one process: the regressor is small)."""

    name = "train-regressor"
    loss_name = "BCE loss"
    state_format = TRAIN_FORMAT
    columns = (("loss", "loss {task.fields[loss]}"), ("acc", "acc {task.fields[acc]}"))
    ddp = False

    def __init__(self, data: LabelledData, closure: Closure, plan: OptionDiffusion,
                 config: RegressorTrainConfig, *, plan_hash: str | None,
                 env_spec: Mapping[str, Any] | None, inputs: Mapping[str, Any] | None,
                 seed: int, closure_path: str, regions: RegionSpec | None = None) -> None:
        self.data, self.closure, self.plan, self.config = data, closure, plan, config
        self.value = config.target == "value"
        if self.value:
            self.loss_name = "MSE loss"
            spec = _score_regions(data, regions)
            self.score = LTLScore(spec)
            missing = [p for p in closure.propositions if p not in spec.propositions]
            if missing:
                raise InputError(f"--target value: proposition(s) {', '.join(missing)} have "
                                 f"no region to score (regions: {', '.join(spec.propositions)})",
                                 path=data.base.paths[0])
            self.xy = torch.as_tensor(data.obs[:, list(spec.position_dims)], dtype=torch.float32)
        self.plan_hash, self.env_spec = plan_hash, env_spec
        self.horizon = horizon = plan.config.horizon
        dataset_path = data.base.paths[0]
        self.assign = check_inputs(data, closure, closure_path=closure_path,
                                   dataset_path=dataset_path)
        train_eps, held_eps = split_episodes(data.episode_ends, config.holdout, seed)
        self.train_starts = masked_window_starts(data.episode_ends, train_eps, horizon)
        self.held_starts = masked_window_starts(data.episode_ends, held_eps, horizon)
        if len(self.train_starts) == 0:
            raise InputError(f"no training episode has {horizon} steps for one window of the "
                             f"plan model's horizon", path=dataset_path)
        self.inputs = dict(inputs or {"dataset_hash": data.base.content_hash,
                                      "plan_hash": plan_hash})
        self.last: dict[str, Any] = {}
        self.recent_pos: list[float] = []

    def build(self, dd: Dist, batch: int, seed: int) -> None:
        self.dev, self.seed = dd.device, seed
        self.plan = self.plan.to(dd.device).eval()
        self.model_cfg = self.config.model_config(self.plan, self.closure.propositions)
        self.model = self.module = SatisfactionRegressor(self.model_cfg, LimitsNormalizer
                                                         .from_state(self.plan.normalizer
                                                                     .to_state())).to(dd.device)
        self.optimizer = torch.optim.Adam(self.model.parameters(), lr=self.config.lr,
                                          foreach=True)

    def load(self, state: Mapping[str, Any], where: Path, dd: Dist, seed: int) -> None:
        _check_resumable(state, path=where, config=self.config, model_config=self.model_cfg,
                         inputs=self.inputs, seed=seed)
        self.model.load_state_dict(state["model"])
        self.last = dict(state.get("last") or {})

    def windows(self, starts: np.ndarray) -> Tensor:
        rows = torch.as_tensor(starts, device=self.dev)[:, None] + self.offsets
        return self.data_n[rows].transpose(1, 2).contiguous()

    def prepare(self, dd: Dist, step: int, seed: int) -> None:
        closure, config, dev, horizon = self.closure, self.config, self.dev, self.horizon
        self.satisfied = satisfied = final_satisfied(closure)
        self.pool = pool = np.nonzero(~closure.terminal)[0]
        self.graphs = FormulaGraphs(closure.formulas, closure.propositions, device=dev).all()
        # Windows in the plan model's units, channels layout: (T, D) rows gathered per batch.
        self.data_n = self.plan.normalizer.normalize(torch.as_tensor(
            transitions(self.data.obs, self.data.action)).to(dev))
        self.offsets = torch.arange(horizon, device=dev)
        # Prevalence of satisfaction among random pairs (what balancing corrects).
        probe = np.random.default_rng(np.random.SeedSequence([seed, _TAG_EVAL, 1]))
        pw = self.train_starts[probe.integers(0, len(self.train_starts), 4096)]
        self.positive_rate = float(window_labels(
            closure, self.assign, pw, pool[probe.integers(0, len(pool), 4096)], horizon,
            satisfied).mean())
        self.held: _Pairs | None = None
        held_starts = self.held_starts
        if config.eval_pairs and len(held_starts):
            rng = np.random.default_rng(np.random.SeedSequence([seed, _TAG_EVAL]))
            n_cand = max(8 * config.eval_pairs, 4096)
            w = held_starts[rng.integers(0, len(held_starts), n_cand)]
            f = pool[rng.integers(0, len(pool), n_cand)]
            lab = window_labels(closure, self.assign, w, f, horizon, satisfied)
            pick = balanced_pick(lab, min(config.eval_pairs, n_cand),
                                 key_generator(seed, _TAG_EVAL, 2))
            x0 = self.windows(w[pick])
            noise = torch.randn(x0.shape, generator=key_generator(seed, _TAG_EVAL, 3)).to(dev)
            values = self._values(w[pick], f[pick]).to(dev) if self.value else None
            self.held = _Pairs(x0=x0, formulas=torch.as_tensor(f[pick], device=dev),
                               labels=torch.as_tensor(lab[pick], device=dev), noise=noise,
                               values=values)
        log(f"train-regressor: {len(self.train_starts)} training windows of {horizon} steps, "
            f"{len(pool)} formulas, {self.positive_rate:.1%} of random pairs satisfied"
            + (" (balanced batches)" if config.balance else ""))

    def _values(self, starts: np.ndarray, formula_rows: np.ndarray) -> Tensor:
        """The value target v (N,) of windows from ``starts`` for closure formulas."""
        forms = [self.closure.formulas[int(j)] for j in formula_rows]
        return window_values(self.score, self.xy, forms, starts, self.horizon,
                             self.config.value_scale)

    def provenance_config(self, dd: Dist) -> dict[str, Any]:
        return {"train": self.config.to_dict(), "regressor": self.model_cfg.to_dict(),
                "device": dd.device.type, "inputs": self.inputs}

    def step(self, step: int) -> torch.Tensor:
        config, dev, plan, b = self.config, self.dev, self.plan, self.config.batch_size
        gen = key_generator(self.seed, _TAG_STEP, step)
        n_cand = b * config.candidates
        w = self.train_starts[torch.randint(len(self.train_starts), (n_cand,), generator=gen
                                            ).numpy()]
        f = self.pool[torch.randint(len(self.pool), (n_cand,), generator=gen).numpy()]
        lab = window_labels(self.closure, self.assign, w, f, self.horizon, self.satisfied)
        self.recent_pos.append(float(lab.mean()))
        pick = balanced_pick(lab, b, gen) if config.balance else np.arange(b)
        x0 = self.windows(w[pick])
        t = torch.randint(plan.n_steps, (b,), generator=gen).to(dev)
        noise = torch.randn(x0.shape, generator=gen).to(dev)
        self.y = torch.as_tensor(lab[pick], dtype=torch.float32, device=dev)
        logit = self.net(noisy(plan, x0, t, noise), t, self.graphs,
                         torch.as_tensor(f[pick], device=dev))
        if self.value:  # R regresses the continuous value (the exact label stays for metrics)
            loss = F.mse_loss(logit, self._values(w[pick], f[pick]).to(dev))
        else:
            loss = F.binary_cross_entropy_with_logits(logit, self.y)
        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        self.optimizer.step()
        self.logit = logit
        return loss

    def observe(self, tick: Tick) -> None:
        self.acc = float(((self.logit.detach() > 0) == (self.y > 0.5)).float().mean())

    def fields(self, tick: Tick) -> dict[str, str]:
        return {"loss": f"{tick.value:.4f}", "acc": f"{self.acc:.2f}"}

    def record(self, tick: Tick) -> dict[str, Any]:
        self.last = {
            "step": tick.step, "loss": tick.value, "loss_mean": tick.mean,
            "train_acc": self.acc, "batch_pos_frac": float(self.y.mean()),
            "candidate_pos_frac": sum(self.recent_pos) / len(self.recent_pos),
            "pairs_per_s": tick.rate,
            "elapsed_s": tick.elapsed_total,
        }
        if self.held is not None:
            self.last.update(evaluate(self.model, self.plan, self.graphs, self.held))
        self.recent_pos = []
        return self.last

    def state_body(self) -> dict[str, Any]:
        # One process (no DDP): no world_size.
        return {"model_config": self.model.config.to_dict(),
                "train_config": self.config.to_dict(), "inputs": dict(self.inputs),
                "model": cpu_state(self.model)}

    def state_last(self) -> tuple[str, Any]:
        return ("last", dict(self.last))

    def final_accuracy(self) -> dict[str, float]:
        """The held-out accuracy of the regressor as it is now (empty without held-out pairs)."""
        held = self.held
        return evaluate(self.model, self.plan, self.graphs, held) if held is not None else {}

    def payload(self, done: Done, final: Mapping[str, Any]) -> dict[str, Any]:
        """The checkpoint as of ``done`` with held-out accuracy ``final``: the output's, or a
        snapshot's."""
        config, data, held, last = self.config, self.data, self.held, self.last
        training = {
            "steps": done.step, "seed": done.seed, "batch_size": config.batch_size,
            "final_loss": last.get("loss"), "positive_rate": self.positive_rate,
            "balanced": config.balance, "label": LABEL_DEFINITION, "inputs": self.inputs,
            **({"target": "value", "value": VALUE_DEFINITION} if self.value else {}),
            "closure_formulas": len(self.closure),
            "eval_pairs": len(held.labels) if held else 0, **final,
        }
        pc = self.plan.config
        return regressor_payload(
            self.model, env_id=data.base.env_id, env_spec=self.env_spec or data.base.env_spec,
            plan={"content_hash": self.plan_hash, "horizon": pc.horizon,
                  "n_diffusion_steps": pc.n_diffusion_steps},
            training=training, provenance=done.provenance)

    def snapshot(self, done: Done, path: Path) -> None:
        save_regressor(path, self.payload(done, self.final_accuracy()), force=True)

    def finish(self, done: Done) -> dict[str, Any]:
        config, data, last, paths = self.config, self.data, self.last, done.paths
        final = self.final_accuracy()
        payload = self.payload(done, final)
        save_regressor(paths.output, payload, force=done.replace)
        pc = self.plan.config
        return {
            "output": str(paths.output), "content_hash": payload["content_hash"],
            "env_id": data.base.env_id, "steps": done.step, "horizon": pc.horizon,
            **({"target": "value"} if self.value else {}),
            "final_loss": last.get("loss"), "train_acc": last.get("train_acc"),
            "positive_rate": round(self.positive_rate, 4),
            "pairs_per_s": round(done.rate_of * config.batch_size, 1),
            "elapsed_s": round(done.elapsed, 2),
            "params": sum(p.numel() for p in self.model.parameters()),
            "device": done.dist.device.type,
            "state": str(paths.state), "metrics": str(paths.metrics), **final,
        }


def train(
    data: LabelledData,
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
    regions: RegionSpec | None = None,
    snapshot_every: int | None = None,
) -> dict[str, Any]:
    """Train the regressor for the long-horizon ``plan`` model and write its checkpoint;
    returns the summary dict.

    ``plan_hash`` (the plan checkpoint's content hash) is recorded so the planner can refuse
    another plan model; ``inputs`` are the content hashes a resume must match. Raises
    InputError for bad input, WorkError when the loss goes non-finite or a write fails,
    TrainingInterrupted on SIGTERM/SIGINT after saving the state. ``threads`` sets torch's CPU
    threads. ``regions``: what ``config.target == "value"`` scores positions against (the
    dataset's labelling regions, :func:`dataset_regions`; default the env spec's).
    ``snapshot_every`` N also writes the regressor as it was after every N steps
    (``learn.loop``).
    """
    trainer = RegressorTrainer(data, closure, plan, config, plan_hash=plan_hash,
                               env_spec=env_spec, inputs=inputs, seed=seed,
                               closure_path=closure_path, regions=regions)
    summary = run(trainer, RunOptions(output=output, seed=seed, device=device, resume=resume,
                                      force=force, threads=threads, argv=argv,
                                      show_progress=show_progress, input_paths=input_paths,
                                      snapshot_every=snapshot_every))
    assert summary is not None  # one process: always rank 0
    return summary
