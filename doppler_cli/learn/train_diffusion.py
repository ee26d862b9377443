"""Training the option diffusion model: presets, the loop, resume, signals, metrics, DDP.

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
import json
import math
import os
import signal
import sys
import time
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.distributed as dist

from doppler_cli.artifacts import (
    atomic_output,
    concat_datasets,
    find_parts,
    make_provenance,
    open_dataset,
    validate,
)
from doppler_cli.artifacts.jsonl import dumps_record, provenance_record
from doppler_cli.console import log, progress
from doppler_cli.errors import DopplerError, InputError, WorkError
from doppler_cli.models.checkpoint import (
    diffusion_payload,
    load_torch,
    save_diffusion,
    save_torch_atomic,
)
from doppler_cli.models.diffusion import DiffusionConfig, OptionDiffusion
from doppler_cli.models.ema import EMA
from doppler_cli.models.normalizer import LimitsNormalizer
from doppler_cli.models.sampling import sample_iid

from .windows import WindowSampler, transitions, window_starts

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

    def to_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        d["dim_mults"] = list(self.dim_mults)
        return d

    def model_config(self, obs_dim: int, act_dim: int,
                     position_dims: tuple[int, ...]) -> DiffusionConfig:
        return DiffusionConfig(
            obs_dim=obs_dim, act_dim=act_dim, horizon=self.horizon,
            n_diffusion_steps=self.n_diffusion_steps, dim=self.dim, dim_mults=self.dim_mults,
            kernel_size=self.kernel_size, inpaint=self.inpaint, position_dims=position_dims,
        )


# Fields that may change when a run is resumed (they do not change what a step computes).
RESUMABLE_CHANGES = ("steps", "checkpoint_every", "log_every")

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
    if preset not in PRESETS:
        raise InputError(f"unknown preset '{preset}' (known: {', '.join(PRESETS)})")
    values = dict(PRESETS[preset])
    for key, value in (overrides or {}).items():
        if value is None:
            continue
        if key not in TrainConfig.__dataclass_fields__:
            raise InputError(f"unknown training setting '{key}'")
        values[key] = value
    values["dim_mults"] = tuple(int(m) for m in values["dim_mults"])
    cfg = TrainConfig(**values)
    positive = ("horizon", "n_diffusion_steps", "dim", "batch_size", "steps",
                "checkpoint_every", "log_every", "kernel_size")
    for name in positive:
        if getattr(cfg, name) < 1:
            raise InputError(f"--{name.replace('_', '-')} must be >= 1, got {getattr(cfg, name)}")
    if not (cfg.lr > 0 and math.isfinite(cfg.lr)):
        raise InputError(f"--lr must be a positive number, got {cfg.lr}")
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
            content_hash=content_hash, paths=[where],
        )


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
        for part in parts:
            with open_dataset(part) as ds:
                hashes.append(ds.stored_content_hash or "")
        digest = "parts:" + ",".join(hashes)
        data = TrainingData.from_arrays({n: arrays[n] for n in names}, attrs, where=str(p),
                                        content_hash=digest)
        data.paths = [str(q) for q in parts]
        return data
    with open_dataset(p) as ds:
        validate(ds)
        attrs = ds.attrs
        arrays = {n: np.array(ds[n]) for n in names}
        digest = ds.stored_content_hash or ""
    return TrainingData.from_arrays(arrays, attrs, where=str(p), content_hash=digest)


# -- run files ----------------------------------------------------------------------------------
@dataclass(frozen=True)
class RunPaths:
    """The files of one run, all beside the output checkpoint."""

    output: Path
    state: Path
    metrics: Path
    preview: Path

    @classmethod
    def of(cls, output: str | os.PathLike[str]) -> RunPaths:
        out = Path(output)
        stem = out.name[:-3] if out.name.endswith(".pt") else out.name
        return cls(out, out.with_name(stem + ".train.pt"), out.with_name(stem + ".metrics.jsonl"),
                   out.with_name(stem + ".preview.png"))


# -- processes ----------------------------------------------------------------------------------
@dataclass
class Dist:
    """Where this process stands in a (possibly one-process) run."""

    rank: int = 0
    world: int = 1
    local_rank: int = 0
    device: torch.device = dataclasses.field(default_factory=lambda: torch.device("cpu"))

    @property
    def enabled(self) -> bool:
        return self.world > 1

    @property
    def is_main(self) -> bool:
        return self.rank == 0


def resolve_device(name: str, local_rank: int = 0) -> torch.device:
    """``cpu``, ``cuda`` (error when absent) or ``auto`` (cuda when available)."""
    if name == "auto":
        name = "cuda" if torch.cuda.is_available() else "cpu"
    if name == "cuda":
        if not torch.cuda.is_available():
            raise InputError("--device cuda: no CUDA device is available (use cpu or auto)")
        return torch.device("cuda", local_rank % torch.cuda.device_count())
    if name != "cpu":
        raise InputError(f"unknown device '{name}' (use cpu, cuda or auto)")
    return torch.device("cpu")


@contextlib.contextmanager
def distributed(device_name: str) -> Iterator[Dist]:
    """Join the torchrun process group when WORLD_SIZE > 1 (and leave it afterwards)."""
    world = int(os.environ.get("WORLD_SIZE", "1"))
    rank = int(os.environ.get("RANK", "0"))
    local_rank = int(os.environ.get("LOCAL_RANK", "0"))
    device = resolve_device(device_name, local_rank)
    if world <= 1:
        yield Dist(device=device)
        return
    if device.type == "cuda":
        torch.cuda.set_device(device)
    else:
        # Processes share the cores: one thread each unless the machine has more to give.
        local_world = int(os.environ.get("LOCAL_WORLD_SIZE", str(world)))
        torch.set_num_threads(max(1, (os.cpu_count() or 1) // local_world))
    dist.init_process_group("nccl" if device.type == "cuda" else "gloo")
    try:
        yield Dist(rank=rank, world=world, local_rank=local_rank, device=device)
    finally:
        dist.destroy_process_group()


class TrainingInterrupted(DopplerError):
    """SIGTERM/SIGINT stopped the run after saving its state (exit 128 + signal)."""

    def __init__(self, signum: int, step: int, state: Path) -> None:
        name = signal.Signals(signum).name
        super().__init__(f"{name} at step {step}: training state saved to {state} "
                         "(continue with --resume)")
        self.exit_code = 128 + int(signum)


class _StopSignals:
    """Record SIGTERM/SIGINT instead of dying, so the loop can save and exit at a step boundary.
    A second SIGINT interrupts at once (a user who really wants out)."""

    def __init__(self) -> None:
        self.signum: int | None = None
        self._old: dict[int, Any] = {}

    def _handle(self, signum: int, frame: Any) -> None:
        if self.signum is not None and signum == signal.SIGINT:
            raise KeyboardInterrupt
        self.signum = signum

    def __enter__(self) -> _StopSignals:
        import threading

        if threading.current_thread() is threading.main_thread():
            for s in (signal.SIGTERM, signal.SIGINT):
                self._old[s] = signal.signal(s, self._handle)
        return self

    def __exit__(self, *exc: object) -> None:
        for s, old in self._old.items():
            signal.signal(s, old)


def _step_generator(seed: int, rank: int, step: int) -> torch.Generator:
    """The generator of one step's batch: a function of (seed, rank, step) only."""
    state = np.random.SeedSequence([seed, rank, step]).generate_state(2, dtype=np.uint32)
    return torch.Generator().manual_seed(int(state[0]) << 32 | int(state[1]))


# -- the loop -----------------------------------------------------------------------------------
def _state_payload(*, step: int, model: OptionDiffusion, ema: EMA, opt: torch.optim.Optimizer,
                   config: TrainConfig, data: TrainingData, seed: int, world: int,
                   elapsed: float, last_loss: float | None) -> dict[str, Any]:
    return {
        "format": TRAIN_FORMAT,
        "step": step,
        "seed": seed,
        "world_size": world,
        "model_config": model.config.to_dict(),
        "train_config": config.to_dict(),
        "dataset": {"content_hash": data.content_hash, "env_id": data.env_id,
                    "obs_dim": data.obs_dim, "act_dim": data.act_dim},
        "normalizer": model.normalizer.to_state(),
        "model": {k: v.detach().cpu() for k, v in model.net.state_dict().items()},
        "ema": ema.state_dict(),
        "optimizer": opt.state_dict(),
        "rng": {"torch": torch.get_rng_state()},
        "elapsed_s": elapsed,
        "last_loss": last_loss,
    }


def _check_resumable(state: Mapping[str, Any], *, path: Path, config: TrainConfig,
                     data: TrainingData, model_config: DiffusionConfig, seed: int,
                     world: int) -> None:
    """Refuse (InputError) a training state that belongs to another run."""
    where = str(path)
    if state.get("format") != TRAIN_FORMAT:
        raise InputError(f"not a diffusion training state (format {state.get('format')!r})",
                         path=where)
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
    old = dict(state.get("train_config") or {})
    new = config.to_dict()
    changed = sorted(k for k in set(old) | set(new)
                     if k not in RESUMABLE_CHANGES and old.get(k) != new.get(k))
    if changed:
        diffs = ", ".join(f"{k} {old.get(k)!r} -> {new.get(k)!r}" for k in changed)
        raise InputError(f"cannot resume with different settings ({diffs}); only "
                         f"{', '.join(RESUMABLE_CHANGES)} may change", path=where)
    if state.get("model_config") != model_config.to_dict():
        raise InputError("training state's model config differs from this run's", path=where)
    if state.get("seed") != seed:
        raise InputError(f"training state was seeded {state.get('seed')}, this run {seed}",
                         path=where)
    if state.get("world_size") != world:
        raise InputError(f"training state was made by {state.get('world_size')} processes, "
                         f"this run has {world} (the batches would differ)", path=where)


class _Metrics:
    """The metrics JSON-lines file (rank 0): header + records, flushed as they come."""

    def __init__(self, path: Path, provenance: Mapping[str, Any], resume_step: int | None) -> None:
        self.path = path
        kept: list[str] = []
        if resume_step is not None and path.exists():
            # Records past the resumed step came from the part of the run that was lost.
            for line in path.read_text(encoding="utf-8").splitlines():
                try:
                    rec = json.loads(line)
                except json.JSONDecodeError:
                    continue
                if "provenance" in rec or int(rec.get("step", 0)) <= resume_step:
                    kept.append(line)
        if not kept:
            kept = [dumps_record(provenance_record(provenance))]
        path.parent.mkdir(parents=True, exist_ok=True)
        self._f = open(path, "w", encoding="utf-8")  # noqa: SIM115 - closed by close()
        self._f.write("\n".join(kept) + "\n")
        self._f.flush()

    def write(self, record: Mapping[str, Any]) -> None:
        self._f.write(dumps_record(record) + "\n")
        self._f.flush()

    def close(self) -> None:
        self._f.close()


def _draw_preview(path: Path, model: OptionDiffusion, data: TrainingData, n: int, seed: int,
                  force: bool) -> None:
    """PNG: n dataset windows (left) beside n options sampled from the same starts (right)."""
    import cv2

    from doppler_cli.envs.registry import make
    from doppler_cli.envs.schematic import compose, draw_schematic

    h = model.config.horizon
    starts = window_starts(data.episode_ends, h)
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
    starts = window_starts(data.episode_ends, config.horizon)
    if len(starts) == 0:
        longest = int(np.max(np.diff(np.concatenate([[0], data.episode_ends]))))
        raise InputError(f"no episode has {config.horizon} steps for one window "
                         f"(longest has {longest}; lower --horizon)", path=data.paths[0])
    if not resume:
        # Refuse before any work: an existing output or another run's state.
        for p in (paths.output, paths.state):
            if p.exists() and not force:
                hint = " (use --resume to continue that run, or --force)" if p == paths.state \
                    else " (use --force to overwrite)"
                raise InputError("exists" + hint, path=str(p))
    if preview and paths.preview.exists() and not (force or resume):
        raise InputError("exists (use --force to overwrite)", path=str(paths.preview))

    with distributed(device) as dd:
        if threads is not None:
            torch.set_num_threads(max(1, threads))
        if config.batch_size % dd.world:
            raise InputError(f"--batch-size {config.batch_size} is not divisible by the "
                             f"{dd.world} processes")
        local_batch = config.batch_size // dd.world
        model_cfg = config.model_config(data.obs_dim, data.act_dim, data.position_dims)
        traj = transitions(data.obs, data.action)
        normalizer = LimitsNormalizer.fit(traj)
        torch.manual_seed(seed)  # initial weights: a function of the seed only
        model = OptionDiffusion(model_cfg, normalizer).to(dd.device)
        ema = EMA(model, config.ema_decay)
        opt = make_optimizer(model, config.lr)
        step, elapsed_before = 0, 0.0

        state_obj: dict[str, Any] | None = None
        if resume and paths.state.exists():
            state_obj = load_torch(paths.state, what="training state")
            _check_resumable(state_obj, path=paths.state, config=config, data=data,
                             model_config=model_cfg, seed=seed, world=dd.world)
            model.net.load_state_dict(state_obj["model"])
            ema.load_state_dict(state_obj["ema"])
            opt.load_state_dict(state_obj["optimizer"])
            torch.set_rng_state(state_obj["rng"]["torch"])
            step = int(state_obj["step"])
            elapsed_before = float(state_obj.get("elapsed_s", 0.0))
            if dd.is_main:
                log(f"resuming {paths.state} at step {step}")
        elif resume and dd.is_main:
            log(f"no training state at {paths.state}: starting a new run")

        provenance = make_provenance(
            argv=argv, seed=seed,
            config={"train": config.to_dict(), "model": model_cfg.to_dict(),
                    "world_size": dd.world, "device": dd.device.type},
            inputs=data.paths,
        )
        sampler = WindowSampler(normalizer.normalize(torch.as_tensor(traj)).to(dd.device),
                                starts, config.horizon)
        net: torch.nn.Module = model
        if dd.enabled:
            net = torch.nn.parallel.DistributedDataParallel(
                model, device_ids=[dd.device.index] if dd.device.type == "cuda" else None)
        metrics = _Metrics(paths.metrics, provenance, step if state_obj else None) \
            if dd.is_main else None

        last_good = step if state_obj else None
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

        try:
            with _StopSignals() as stop, (bar or contextlib.nullcontext()):
                if bar is not None:
                    task = bar.add_task("train-diffusion", total=config.steps, completed=step,
                                        loss="-", wps="-")
                model.train()
                while step < config.steps:
                    loss = train_step(model, net, opt, ema, sampler, local_batch,
                                      _step_generator(seed, dd.rank, step))
                    step += 1
                    flags = torch.tensor([loss.detach().float().item(),
                                          float(stop.signum is not None)])
                    if dd.enabled:
                        dist.all_reduce(flags)
                        flags[0] /= dd.world
                    value = float(flags[0])
                    if not math.isfinite(value):
                        where = (f"the last good training state is {paths.state} (step "
                                 f"{last_good})" if last_good is not None
                                 else "no training state was saved yet")
                        raise WorkError(f"loss is {value} at step {step}; stopped ({where}; "
                                        "try a lower --lr)")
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
                    if flags[1] > 0:
                        save_state()
                        signum = stop.signum if stop.signum is not None else signal.SIGTERM
                        raise TrainingInterrupted(signum, step, paths.state)
                    if step % config.checkpoint_every == 0 and step < config.steps:
                        save_state()
                        last_good = step
                if step > first_step or state_obj is None:
                    save_state()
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
                _draw_preview(paths.preview, ema_model, data, preview, seed, force or resume)
                summary["preview"] = str(paths.preview)
        if dd.enabled:
            dist.barrier()
        return summary


def print_summary(summary: Mapping[str, Any]) -> None:
    """The one JSON line on stdout."""
    sys.stdout.write(dumps_record(summary) + "\n")
    sys.stdout.flush()
