"""Training the option diffusion model: its settings and presets, and its part of the training
frame (``learn.loop``; the data: ``learn.data``).

``train(data, config, output, ...)`` trains on k-step windows of a dataset and writes the
checkpoint (``models.checkpoint``, EMA weights) atomically to ``output``. Beside it:

- ``<stem>.train.pt``: training state for ``--resume`` (raw and EMA weights, optimizer, RNG
  state, step, configs, the dataset's content hash), written every ``checkpoint_every`` steps
  and when SIGTERM/SIGINT stops the run; loadable with ``torch.load(weights_only=True)``.
- ``<stem>.metrics.jsonl``: a provenance header, then one record per ``log_every`` steps
  (step, loss, mean loss since the last record, EMA decay, windows/s, elapsed seconds).
- ``<stem>.preview.png`` with ``preview``: dataset windows next to sampled options.
- ``<stem>.step-<N>.pt`` with ``snapshot_every``: the checkpoint as of step N, every
  ``snapshot_every`` steps (``learn.loop``).

Determinism: the batch of step s (window choice, diffusion steps, noise) is drawn from a
generator seeded by (seed, rank, s), not from a running stream, so a run resumed at any step
continues with exactly the batches an uninterrupted run would have used, and the loss curve
is the same number for number (on the same device and thread count).

DDP: under ``torchrun`` with WORLD_SIZE > 1 every process trains on ``batch_size / world``
windows per step (so the global batch, and the preset's meaning, stay the same), gradients are
all-reduced by DistributedDataParallel (gloo on CPU, nccl on CUDA), and rank 0 alone writes
checkpoints, metrics, the preview and the stdout summary. A stop signal is agreed on by an
all-reduce each step, so every rank stops at the same step.
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import torch

from doppler_cli.errors import InputError
from doppler_cli.models.checkpoint import diffusion_payload, save_diffusion
from doppler_cli.models.diffusion import DiffusionConfig, OptionDiffusion
from doppler_cli.models.ema import EMA
from doppler_cli.models.normalizer import LimitsNormalizer
from doppler_cli.runtime import key_generator

from .data import TrainingData, load_training_data
from .diffusion_config import PRESETS, TrainConfig, resolve_config
from .loop import Done, RunOptions, Tick, Trainer, run
from .run import Dist, RunPaths, check_same_run, check_state_format, cpu_state
from .schedules import apply_schedule
from .windows import WindowSampler, transitions, window_starts

__all__ = ["PRESETS", "TrainConfig", "TrainingData", "load_training_data", "make_optimizer",
           "resolve_config", "train", "train_step"]

TRAIN_FORMAT = "doppler.diffusion-train/1"


def _step_generator(seed: int, rank: int, step: int) -> torch.Generator:
    """The generator of one step's batch: a function of (seed, rank, step) only."""
    return key_generator(seed, rank, step)


# -- one step -----------------------------------------------------------------------------------
def train_step(
    model: OptionDiffusion,
    net: torch.nn.Module,
    opt: torch.optim.Optimizer,
    ema: EMA,
    sampler: WindowSampler,
    batch_size: int,
    gen: torch.Generator,
) -> torch.Tensor:
    """One optimizer step on a batch drawn from ``gen``: windows, diffusion steps and noise
    (all on the CPU generator, then moved), x0-prediction loss, backward, Adam, EMA.
    ``net`` is ``model`` or its DDP wrapper. Returns the loss (a 0-d tensor)."""
    cfg = model.config
    device = model.mask.device
    which = sampler.indices(batch_size, gen)
    t = torch.randint(cfg.n_diffusion_steps, (batch_size,), generator=gen)
    noise = torch.randn((batch_size, cfg.transition_dim, cfg.horizon), generator=gen)
    x0 = sampler.gather(which).transpose(1, 2).contiguous()
    loss = net(x0, t.to(device), noise.to(device))
    opt.zero_grad(set_to_none=True)
    loss.backward()
    opt.step()
    ema.update(model)
    return loss


def make_optimizer(model: OptionDiffusion, lr: float) -> torch.optim.Optimizer:
    """Adam over the net's parameters (Diffuser's optimizer: no weight decay, no clipping)."""
    # foreach: one kernel per op over all tensors instead of one per parameter (the small net's
    # many small tensors make per-parameter Adam ops a large share of a CPU step otherwise;
    # docs/experiments/training-speed.md, "Where a step's time goes").
    return torch.optim.Adam(model.net.parameters(), lr=lr, foreach=True)


# -- the trainer --------------------------------------------------------------------------------
def _check_resumable(state: Mapping[str, Any], *, path: Path, config: TrainConfig,
                     data: TrainingData, model_config: DiffusionConfig, seed: int,
                     world: int) -> None:
    """Refuse (InputError) a training state that belongs to another run."""
    where = str(path)
    check_state_format(state, TRAIN_FORMAT, "diffusion", where)
    ds = state.get("dataset") or {}
    if ds.get("env_id") != data.env_id:
        raise InputError(f"training state is for env '{ds.get('env_id')}', the dataset is "
                         f"'{data.env_id}'", path=where)
    if (ds.get("obs_dim"), ds.get("act_dim")) != (data.obs_dim, data.act_dim):
        raise InputError(f"training state has obs/act dims {ds.get('obs_dim')}/"
                         f"{ds.get('act_dim')}, the dataset {data.obs_dim}/{data.act_dim}",
                         path=where)
    if ds.get("content_hash") != data.content_hash:
        raise InputError("training state was made from another dataset (content hash "
                         "differs); use --force to start over", path=where)
    check_same_run(state, where, settings=config.to_dict(), model_key="model_config",
                   model_config=model_config.to_dict(), model_what="model", seed=seed,
                   world=world, world_note=" (the batches would differ)")


class DiffusionTrainer(Trainer):
    """train-diffusion's part of the frame: the EMA model, its state and checkpoint."""

    name = "train-diffusion"
    loss_name = "loss"
    state_format = TRAIN_FORMAT
    columns = (("loss", "loss {task.fields[loss]}"), ("wps", "{task.fields[wps]} win/s"))

    def __init__(self, data: TrainingData, config: TrainConfig, preview: int) -> None:
        self.data, self.config, self.preview = data, config, preview
        window_ends = data.window_ends(config.cross_episodes)
        self.starts = window_starts(window_ends, config.horizon)
        if len(self.starts) == 0:
            longest = int(np.max(np.diff(np.concatenate([[0], window_ends]))))
            what = "continuous stretch of episodes" if config.cross_episodes else "episode"
            raise InputError(f"no {what} has {config.horizon} steps for one window "
                             f"(longest has {longest}; lower --horizon)", path=data.paths[0])
        self.last_loss: float | None = None

    def check_output(self, paths: RunPaths, opts: RunOptions) -> None:
        paths.refuse_existing(resume=opts.resume, force=opts.force, preview=bool(self.preview))

    def build(self, dd: Dist, batch: int, seed: int) -> None:
        data, config = self.data, self.config
        self.dd, self.batch, self.seed = dd, batch, seed
        self.model_cfg = config.model_config(data.obs_dim, data.act_dim, data.position_dims)
        self.traj = transitions(data.obs, data.action)
        self.normalizer = LimitsNormalizer.fit(self.traj)
        self.model = OptionDiffusion(self.model_cfg, self.normalizer).to(dd.device)
        self.module = self.model
        self.ema = EMA(self.model, config.ema_decay)
        self.optimizer = make_optimizer(self.model, config.lr)

    def load(self, state: Mapping[str, Any], where: Path, dd: Dist, seed: int) -> None:
        _check_resumable(state, path=where, config=self.config, data=self.data,
                         model_config=self.model_cfg, seed=seed, world=dd.world)
        self.model.net.load_state_dict(state["model"])
        self.ema.load_state_dict(state["ema"])
        self.last_loss = state.get("last_loss")

    def provenance_config(self, dd: Dist) -> dict[str, Any]:
        return {"train": self.config.to_dict(), "model": self.model_cfg.to_dict(),
                "world_size": dd.world, "device": dd.device.type}

    def prepare(self, dd: Dist, step: int, seed: int) -> None:
        self.sampler = WindowSampler(
            self.normalizer.normalize(torch.as_tensor(self.traj)).to(dd.device), self.starts,
            self.config.horizon)

    def step(self, step: int) -> torch.Tensor:
        config = self.config
        apply_schedule(self.optimizer, config.lr_schedule, config.lr, step, config.steps)
        return train_step(self.model, self.net, self.optimizer, self.ema, self.sampler,
                          self.batch, _step_generator(self.seed, self.dd.rank, step))

    def observe(self, tick: Tick) -> None:
        self.last_loss = tick.value

    def fields(self, tick: Tick) -> dict[str, str]:
        return {"loss": f"{tick.value:.4f}", "wps": f"{tick.rate:.0f}"}

    def record(self, tick: Tick) -> dict[str, Any]:
        return {"step": tick.step, "loss": tick.value, "loss_mean": tick.mean,
                "ema_decay": self.ema.current_decay(), "windows_per_s": tick.rate,
                "elapsed_s": tick.elapsed_total}

    def state_body(self) -> dict[str, Any]:
        data = self.data
        return {
            "model_config": self.model.config.to_dict(),
            "train_config": self.config.to_dict(),
            "dataset": {"content_hash": data.content_hash, "env_id": data.env_id,
                        "obs_dim": data.obs_dim, "act_dim": data.act_dim},
            "normalizer": self.model.normalizer.to_state(),
            "model": cpu_state(self.model.net),
            "ema": self.ema.state_dict(),
        }

    def state_last(self) -> tuple[str, Any]:
        return ("last_loss", self.last_loss)

    def payload(self, done: Done) -> dict[str, Any]:
        """The checkpoint (EMA weights) as of ``done``: the output's, or a snapshot's."""
        data, config, dd = self.data, self.config, done.dist
        training = {
            "steps": done.step, "final_loss": self.last_loss, "batch_size": config.batch_size,
            "lr": config.lr, "seed": done.seed, "world_size": dd.world,
            # Content only: paths and times live in the provenance.
            "dataset": {"content_hash": data.content_hash},
        }
        ema_model: OptionDiffusion = self.ema.shadow  # type: ignore[assignment]
        return diffusion_payload(self.model, env_id=data.env_id, env_spec=data.env_spec,
                                 training=training, provenance=done.provenance,
                                 state_dict=ema_model.net.state_dict())

    def snapshot(self, done: Done, path: Path) -> None:
        save_diffusion(path, self.payload(done), force=True)

    def finish(self, done: Done) -> dict[str, Any]:
        data, config, dd, paths = self.data, self.config, done.dist, done.paths
        payload = self.payload(done)
        save_diffusion(paths.output, payload, force=done.replace)
        summary = {
            "output": str(paths.output), "content_hash": payload["content_hash"],
            "env_id": data.env_id, "steps": done.step, "final_loss": self.last_loss,
            "windows_per_s": round(done.rate_of * config.batch_size, 1),
            "elapsed_s": round(done.elapsed, 2),
            "params": self.model.n_parameters(), "world_size": dd.world,
            "device": dd.device.type, "state": str(paths.state),
            "metrics": str(paths.metrics),
        }
        if self.preview:
            from .previews import write_diffusion_preview

            ema_model: OptionDiffusion = self.ema.shadow  # type: ignore[assignment]
            write_diffusion_preview(paths.preview, ema_model, data, self.preview, done.seed,
                                    done.replace, config.cross_episodes)
            summary["preview"] = str(paths.preview)
        return summary


def train(
    data: TrainingData,
    config: TrainConfig,
    output: str | os.PathLike[str],
    *,
    seed: int = 0,
    device: str = "cpu",
    resume: bool = False,
    force: bool = False,
    preview: int = 0,
    argv: list[str] | None = None,
    show_progress: bool = True,
    threads: int | None = None,
    snapshot_every: int | None = None,
) -> dict[str, Any] | None:
    """Train and write the checkpoint; returns the summary dict on rank 0 (None elsewhere).

    Raises InputError for unusable data or a foreign training state, WorkError when the loss
    goes non-finite (the last good training state is kept) or a write fails,
    TrainingInterrupted on SIGTERM/SIGINT after saving the state. ``threads`` sets torch's CPU
    threads (per process). ``snapshot_every`` N also writes the checkpoint as of steps N,
    2N, ... beside the output (``<stem>.step-<N>.pt``).
    """
    return run(DiffusionTrainer(data, config, preview),
               RunOptions(output=output, seed=seed, device=device, resume=resume, force=force,
                          threads=threads, argv=argv, show_progress=show_progress,
                          input_paths=data.paths, snapshot_every=snapshot_every))
