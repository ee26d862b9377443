"""Training the option diffusion model: presets, data, the loop (run control: ``learn.run``).

``train(data, config, output, ...)`` trains on k-step windows of a dataset and writes the
checkpoint (``models.checkpoint``, EMA weights) atomically to ``output``. Beside it:

- ``<stem>.train.pt``: training state for ``--resume`` (raw and EMA weights, optimizer, RNG
  state, step, configs, the dataset's content hash), written every ``checkpoint_every`` steps
  and when SIGTERM/SIGINT stops the run; loadable with ``torch.load(weights_only=True)``.
- ``<stem>.metrics.jsonl``: a provenance header, then one record per ``log_every`` steps
  (step, loss, mean loss since the last record, EMA decay, windows/s, elapsed seconds).
- ``<stem>.preview.png`` with ``preview``: dataset windows next to sampled options.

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

import contextlib
import dataclasses
import os
import time
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from doppler_cli.artifacts import (
    atomic_output,
    concat_datasets,
    find_parts,
    make_provenance,
    open_dataset,
    validate,
)
from doppler_cli.console import progress
from doppler_cli.errors import InputError, WorkError
from doppler_cli.models.checkpoint import diffusion_payload, save_diffusion, save_torch_atomic
from doppler_cli.models.diffusion import DiffusionConfig, OptionDiffusion
from doppler_cli.models.ema import EMA
from doppler_cli.models.normalizer import LimitsNormalizer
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
    check_lr,
    check_same_run,
    check_state_format,
    cpu_state,
    ddp_wrap,
    distributed,
    local_batch,
    open_state,
    restore_progress,
    state_payload,
)
from .windows import (
    WindowSampler,
    continuous_boundaries,
    merge_episodes,
    transitions,
    window_starts,
)

TRAIN_FORMAT = "doppler.diffusion-train/1"


# -- configuration ------------------------------------------------------------------------------
@dataclass(frozen=True)
class TrainConfig:
    """A preset with its overrides applied. ``horizon`` = k+1 steps per window."""

    horizon: int
    n_diffusion_steps: int
    dim: int
    dim_mults: tuple[int, ...]
    batch_size: int
    lr: float
    steps: int
    ema_decay: float
    checkpoint_every: int
    log_every: int
    kernel_size: int = 5
    inpaint: str = "obs"
    # Windows may span the cuts between physically continuous episodes (the long-horizon plan
    # model of the Diffuser / LTLDoG baselines; TrainingData.window_ends).
    cross_episodes: bool = False

    def to_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        d["dim_mults"] = list(self.dim_mults)
        if not self.cross_episodes:
            # Absent when off: configs (and so checkpoints, resume checks) of runs made
            # before the option existed stay the same.
            del d["cross_episodes"]
        return d

    def model_config(self, obs_dim: int, act_dim: int,
                     position_dims: tuple[int, ...]) -> DiffusionConfig:
        return DiffusionConfig(
            obs_dim=obs_dim, act_dim=act_dim, horizon=self.horizon,
            n_diffusion_steps=self.n_diffusion_steps, dim=self.dim, dim_mults=self.dim_mults,
            kernel_size=self.kernel_size, inpaint=self.inpaint, position_dims=position_dims,
        )


PRESETS: dict[str, dict[str, Any]] = {
    # Seconds, for tests: a toy net on 8-step windows.
    "tiny": dict(horizon=8, n_diffusion_steps=8, dim=8, dim_mults=(1, 2), batch_size=32,
                 lr=1e-3, steps=200, ema_decay=0.99, checkpoint_every=100, log_every=10),
    # The CPU default: k = 31 like the paper with a 0.25 M-parameter net (DESIGN's CPU budget:
    # ~0.08 s per step of 256 on 2 cores), ~15 minutes on a 2-core machine. lr 2e-3, not the
    # paper's 2e-4: with 12x fewer steps it reaches the quality 5e-4 reaches in 2x the steps
    # (BENCHMARKS.md, Diffusion: 99.75% vs 98.6% wall-free options after 10k steps).
    "small": dict(horizon=32, n_diffusion_steps=16, dim=16, dim_mults=(1, 2, 4),
                  batch_size=256, lr=2e-3, steps=10_000, ema_decay=0.999,
                  checkpoint_every=1000, log_every=100),
    # The reference scale (DOPPLER / Diffuser maze2d): for a GPU or a cluster. Diffuser's EMA
    # (0.995 every 10 steps) is ~0.9995 per step.
    "paper": dict(horizon=32, n_diffusion_steps=16, dim=32, dim_mults=(1, 4, 8),
                  batch_size=512, lr=2e-4, steps=125_000, ema_decay=0.9995,
                  checkpoint_every=5000, log_every=100),
}


def resolve_config(preset: str, overrides: Mapping[str, Any] | None = None) -> TrainConfig:
    """The preset's values with the non-None ``overrides`` applied; InputError when invalid."""
    values = apply_preset(PRESETS, preset, overrides, TrainConfig.__dataclass_fields__)
    values["dim_mults"] = tuple(int(m) for m in values["dim_mults"])
    cfg = TrainConfig(**values)
    check_at_least(cfg, ("horizon", "n_diffusion_steps", "dim", "batch_size", "steps",
                         "checkpoint_every", "log_every", "kernel_size"), 1)
    check_lr(cfg.lr)
    if not 0.0 <= cfg.ema_decay < 1.0:
        raise InputError(f"--ema-decay must be in [0, 1), got {cfg.ema_decay}")
    if cfg.kernel_size % 2 == 0:
        raise InputError(f"--kernel-size must be odd, got {cfg.kernel_size}")
    try:  # the model's own checks (horizon vs levels, dim vs GroupNorm) as one-line errors
        cfg.model_config(obs_dim=1, act_dim=0, position_dims=(0,))
        if cfg.dim % 8:
            raise ValueError(f"--dim must be a multiple of 8 (GroupNorm groups), got {cfg.dim}")
    except ValueError as exc:
        raise InputError(str(exc)) from None
    return cfg


# -- data ---------------------------------------------------------------------------------------
@dataclass
class TrainingData:
    """The arrays and attrs training needs, from one dataset or a directory of shard parts."""

    obs: np.ndarray
    action: np.ndarray
    episode_ends: np.ndarray
    env_id: str
    env_spec: dict[str, Any]
    content_hash: str
    paths: list[str]
    # Whether the collector declares its episodes one continuous stream (each starts where the
    # last ended: the Maze2d collector's chain=True, D4RL's never-reset maze2d stream), and
    # the row ends of the shard parts read as one (each part starts afresh).
    chained: bool = False
    part_ends: np.ndarray | None = None

    def window_ends(self, cross_episodes: bool = False) -> np.ndarray:
        """The row ends windows are cut at: the episode ends, or with ``cross_episodes`` the
        ends of the stretches of continuous episodes (cuts declared continuous by the
        collector AND physically continuous, never a shard part's start)."""
        if not cross_episodes:
            return self.episode_ends
        if not self.chained:
            raise InputError("--cross-episodes: this dataset's episodes are not one "
                             "continuous stream (its collector does not chain them: attrs "
                             "collector.chain is not true)", path=self.paths[0])
        ends = self.episode_ends
        cont = continuous_boundaries(self.obs[:, list(self.position_dims)], ends)
        if self.part_ends is not None and len(cont):
            cont &= ~np.isin(ends[:-1], np.asarray(self.part_ends))
        return merge_episodes(ends, cont)

    @property
    def obs_dim(self) -> int:
        return int(self.obs.shape[1])

    @property
    def act_dim(self) -> int:
        return int(self.action.shape[1])

    @property
    def position_dims(self) -> tuple[int, ...]:
        """Obs dims of the robot position, from the env spec's region spec (default x, y)."""
        regions = self.env_spec.get("regions") if isinstance(self.env_spec, dict) else None
        dims = regions.get("position_dims") if isinstance(regions, dict) else None
        if isinstance(dims, list) and len(dims) == 2 and all(isinstance(d, int) for d in dims):
            return (dims[0], dims[1])
        return (0, 1)

    @classmethod
    def from_arrays(cls, arrays: Mapping[str, np.ndarray], attrs: Mapping[str, Any],
                    *, where: str = "<arrays>", content_hash: str = "") -> TrainingData:
        """From in-memory dataset arrays and attrs (tests, benchmarks)."""
        env_id = attrs.get("env_id")
        if not isinstance(env_id, str) or not env_id:
            raise InputError("dataset has no env_id attr (not made by `doppler collect`?)",
                             path=where)
        env_spec = attrs.get("env_spec")
        obs = np.asarray(arrays["data/obs"], dtype=np.float32)
        action = np.asarray(arrays["data/action"], dtype=np.float32)
        if not (np.isfinite(obs).all() and np.isfinite(action).all()):
            raise InputError("data/obs or data/action holds NaN or inf", path=where)
        return cls(
            obs=obs, action=action,
            episode_ends=np.asarray(arrays["meta/episode_ends"], dtype=np.int64),
            env_id=env_id, env_spec=dict(env_spec) if isinstance(env_spec, dict) else {},
            content_hash=content_hash, paths=[where], chained=_chained(attrs),
        )


def _chained(attrs: Mapping[str, Any]) -> bool:
    """Whether the dataset's collector declares its episodes one continuous stream."""
    from doppler_cli.artifacts.importers import D4RL_FORMAT

    col = attrs.get("collector")
    if not isinstance(col, dict):
        return False
    # D4RL's maze2d generator never resets the point mass: a new goal is only a new target.
    return col.get("chain") is True or col.get("source_format") == D4RL_FORMAT


def load_training_data(path: str | os.PathLike[str]) -> TrainingData:
    """Open and validate a dataset (zarr / zarr.zip / HDF5) or a directory of
    ``part-IIII-of-NNNN`` datasets (read as one, in part order)."""
    p = Path(path)
    if not p.exists():
        raise InputError("no such file or directory", path=str(p))
    names = ("data/obs", "data/action", "meta/episode_ends")
    if p.is_dir() and not p.name.lower().endswith(".zarr"):
        parts = find_parts(p)
        arrays = concat_datasets(parts)
        with open_dataset(parts[0]) as ds:
            attrs = ds.attrs
        hashes = []
        part_episodes = []
        for part in parts:
            with open_dataset(part) as ds:
                hashes.append(ds.stored_content_hash or "")
                part_episodes.append(ds.n_episodes)
        digest = "parts:" + ",".join(hashes)
        data = TrainingData.from_arrays({n: arrays[n] for n in names}, attrs, where=str(p),
                                        content_hash=digest)
        data.paths = [str(q) for q in parts]
        # each part is collected on its own (a fresh start): a window never spans two
        data.part_ends = np.asarray(arrays["meta/episode_ends"])[np.cumsum(part_episodes) - 1]
        return data
    with open_dataset(p) as ds:
        validate(ds)
        attrs = ds.attrs
        arrays = {n: np.array(ds[n]) for n in names}
        digest = ds.stored_content_hash or ""
    return TrainingData.from_arrays(arrays, attrs, where=str(p), content_hash=digest)


def _step_generator(seed: int, rank: int, step: int) -> torch.Generator:
    """The generator of one step's batch: a function of (seed, rank, step) only."""
    return key_generator(seed, rank, step)


# -- the loop -----------------------------------------------------------------------------------
def _state_payload(*, step: int, model: OptionDiffusion, ema: EMA, opt: torch.optim.Optimizer,
                   config: TrainConfig, data: TrainingData, seed: int, world: int,
                   elapsed: float, last_loss: float | None) -> dict[str, Any]:
    return state_payload(
        format=TRAIN_FORMAT, step=step, seed=seed, world=world, body={
            "model_config": model.config.to_dict(),
            "train_config": config.to_dict(),
            "dataset": {"content_hash": data.content_hash, "env_id": data.env_id,
                        "obs_dim": data.obs_dim, "act_dim": data.act_dim},
            "normalizer": model.normalizer.to_state(),
            "model": cpu_state(model.net),
            "ema": ema.state_dict(),
        }, optimizer=opt, elapsed=elapsed, last=("last_loss", last_loss))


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


def _draw_preview(path: Path, model: OptionDiffusion, data: TrainingData, n: int, seed: int,
                  force: bool, cross_episodes: bool = False) -> None:
    """PNG: n dataset windows (left) beside n options sampled from the same starts (right)."""
    import cv2

    from doppler_cli.envs.registry import make
    from doppler_cli.envs.schematic import compose, draw_schematic

    h = model.config.horizon
    starts = window_starts(data.window_ends(cross_episodes), h)
    rng = np.random.default_rng(seed)
    pick = np.sort(rng.choice(len(starts), size=min(n, len(starts)), replace=False))
    rows = starts[pick][:, None] + np.arange(h)
    real = data.obs[rows]  # (n, H, obs_dim)
    gen = torch.Generator(device=model.mask.device).manual_seed(seed)
    with torch.no_grad():
        opts = sample_iid(model.eval(), torch.as_tensor(real[:, 0]).to(model.mask.device), 1,
                          generator=gen)
    sampled = opts[:, 0, :, model.config.act_dim:].cpu().numpy()
    env = make(data.env_id)
    try:
        sch = env.schematic()
    finally:
        env.close()
    left = draw_schematic(sch, trajectories=list(real),
                          title=f"{len(real)} dataset windows ({h} steps)")
    right = draw_schematic(sch, trajectories=list(sampled),
                           title=f"{len(real)} sampled options, same starts (EMA model)")
    image = compose([left, right])
    ok, png = cv2.imencode(".png", cv2.cvtColor(image, cv2.COLOR_RGB2BGR))
    if not ok:
        raise WorkError("could not encode the preview PNG")
    with atomic_output(path, force=force) as tmp:
        tmp.write_bytes(png.tobytes())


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
    # foreach: one kernel per op over all tensors instead of one per parameter (~30% of a
    # small-preset CPU step otherwise goes to the per-parameter Adam ops).
    return torch.optim.Adam(model.net.parameters(), lr=lr, foreach=True)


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
) -> dict[str, Any] | None:
    """Train and write the checkpoint; returns the summary dict on rank 0 (None elsewhere).

    Raises InputError for unusable data or a foreign training state, WorkError when the loss
    goes non-finite (the last good training state is kept), TrainingInterrupted on
    SIGTERM/SIGINT after saving the state. ``threads`` sets torch's CPU threads (per process).
    """
    paths = RunPaths.of(output)
    window_ends = data.window_ends(config.cross_episodes)
    starts = window_starts(window_ends, config.horizon)
    if len(starts) == 0:
        longest = int(np.max(np.diff(np.concatenate([[0], window_ends]))))
        what = "continuous stretch of episodes" if config.cross_episodes else "episode"
        raise InputError(f"no {what} has {config.horizon} steps for one window "
                         f"(longest has {longest}; lower --horizon)", path=data.paths[0])
    paths.refuse_existing(resume=resume, force=force, preview=bool(preview))

    with distributed(device) as dd:
        set_threads(threads)
        batch = local_batch(config.batch_size, dd)
        model_cfg = config.model_config(data.obs_dim, data.act_dim, data.position_dims)
        traj = transitions(data.obs, data.action)
        normalizer = LimitsNormalizer.fit(traj)
        torch.manual_seed(seed)  # initial weights: a function of the seed only
        model = OptionDiffusion(model_cfg, normalizer).to(dd.device)
        ema = EMA(model, config.ema_decay)
        opt = make_optimizer(model, config.lr)
        step, elapsed_before = 0, 0.0

        state_obj = open_state(paths, resume=resume, is_main=dd.is_main)
        if state_obj is not None:
            _check_resumable(state_obj, path=paths.state, config=config, data=data,
                             model_config=model_cfg, seed=seed, world=dd.world)
            model.net.load_state_dict(state_obj["model"])
            ema.load_state_dict(state_obj["ema"])
            step, elapsed_before = restore_progress(state_obj, opt, paths, is_main=dd.is_main)

        provenance = make_provenance(
            argv=argv, seed=seed,
            config={"train": config.to_dict(), "model": model_cfg.to_dict(),
                    "world_size": dd.world, "device": dd.device.type},
            inputs=data.paths,
        )
        sampler = WindowSampler(normalizer.normalize(torch.as_tensor(traj)).to(dd.device),
                                starts, config.horizon)
        net = ddp_wrap(model, dd)
        metrics = Metrics(paths.metrics, provenance, step if state_obj else None) \
            if dd.is_main else None

        recent: list[float] = []
        last_loss: float | None = state_obj.get("last_loss") if state_obj else None
        t_start = time.perf_counter()
        first_step = step
        bar = None
        if dd.is_main and show_progress:
            from rich.progress import TextColumn

            bar = progress(TextColumn("loss {task.fields[loss]}"),
                           TextColumn("{task.fields[wps]} win/s"))
        task = None

        def save_state() -> None:
            if dd.is_main:
                save_torch_atomic(paths.state, _state_payload(
                    step=step, model=model, ema=ema, opt=opt, config=config, data=data,
                    seed=seed, world=dd.world,
                    elapsed=elapsed_before + time.perf_counter() - t_start,
                    last_loss=last_loss), force=True)

        saves = StateSaves(save_state, paths.state, every=config.checkpoint_every,
                           steps=config.steps, resumed_at=step if state_obj else None)

        try:
            with StopSignals() as stop, (bar or contextlib.nullcontext()):
                if bar is not None:
                    task = bar.add_task("train-diffusion", total=config.steps, completed=step,
                                        loss="-", wps="-")
                model.train()
                while step < config.steps:
                    loss = train_step(model, net, opt, ema, sampler, batch,
                                      _step_generator(seed, dd.rank, step))
                    step += 1
                    value, stopping = agree(loss, stop, dd)
                    check_finite_loss(value, step=step, what="loss", state=paths.state,
                                      last_good=saves.last_good)
                    last_loss = value
                    recent.append(value)
                    done = step - first_step
                    wps = done * config.batch_size / max(time.perf_counter() - t_start, 1e-9)
                    if bar is not None and task is not None:
                        bar.update(task, completed=step, loss=f"{value:.4f}", wps=f"{wps:.0f}")
                    if metrics is not None and (step % config.log_every == 0
                                                or step == config.steps):
                        metrics.write({
                            "step": step, "loss": value,
                            "loss_mean": sum(recent) / len(recent),
                            "ema_decay": ema.current_decay(), "windows_per_s": wps,
                            "elapsed_s": elapsed_before + time.perf_counter() - t_start,
                        })
                        recent = []
                    saves.after_step(step, stopping=stopping, signum=stop.signum)
                saves.finish(step)
        finally:
            if metrics is not None:
                metrics.close()

        elapsed = time.perf_counter() - t_start
        summary: dict[str, Any] | None = None
        if dd.is_main:
            wps = (step - first_step) * config.batch_size / elapsed if step > first_step else 0.0
            training = {
                "steps": step, "final_loss": last_loss, "batch_size": config.batch_size,
                "lr": config.lr, "seed": seed, "world_size": dd.world,
                # Content only: paths and times live in the provenance.
                "dataset": {"content_hash": data.content_hash},
            }
            ema_model: OptionDiffusion = ema.shadow  # type: ignore[assignment]
            payload = diffusion_payload(model, env_id=data.env_id, env_spec=data.env_spec,
                                        training=training, provenance=provenance,
                                        state_dict=ema_model.net.state_dict())
            save_diffusion(paths.output, payload, force=force or resume)
            summary = {
                "output": str(paths.output), "content_hash": payload["content_hash"],
                "env_id": data.env_id, "steps": step, "final_loss": last_loss,
                "windows_per_s": round(wps, 1), "elapsed_s": round(elapsed, 2),
                "params": model.n_parameters(), "world_size": dd.world,
                "device": dd.device.type, "state": str(paths.state),
                "metrics": str(paths.metrics),
            }
            if preview:
                _draw_preview(paths.preview, ema_model, data, preview, seed, force or resume,
                              config.cross_episodes)
                summary["preview"] = str(paths.preview)
        barrier(dd)
        return summary
