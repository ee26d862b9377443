"""The training frame: the run control every trainer shares, written once (:func:`run`).

A trainer (:class:`Trainer`: ``train_diffusion``, ``train_critic``, ``train_regressor``)
supplies what differs -- its models (``build``), how it resumes (``load``), one optimizer step
(``step``), its metrics records, its state's body and its checkpoint and summary
(``finish``); :func:`run` does the rest, in this order:

1. refuse existing outputs (:meth:`RunPaths.refuse_existing`: ``--resume`` never replaces a
   finished model unless ``--force``);
2. join the torchrun process group (trainers with ``ddp``), set the CPU threads, split the
   batch, seed torch's generator (initial weights are a function of the seed), ``build``;
3. with ``--resume`` and a state: ``load`` it (the trainer's refusals, its weights), then
   the optimizer and torch's RNG state;
4. ``prepare`` (tables, held-out sets), start the clock, ``start`` (what counts as training
   time), the provenance, the DDP wrapper, the metrics file and the progress bar;
5. the steps: ``step``, the loss agreed over the processes, the finite-loss check, the
   progress bar, a metrics record every ``log_every`` steps, a snapshot every
   ``snapshot_every`` steps (``snapshot``, rank 0), the state saves and the stop signals
   (:class:`~doppler_cli.learn.run.StateSaves`);
6. ``finish`` on rank 0 (checkpoint and summary), then a barrier.

A snapshot is the checkpoint ``finish`` would write had the run stopped at that step
(``RUN/x.step-<step>.pt``, :meth:`RunPaths.snapshot`): it reads the models and draws
nothing, so the run's arithmetic and its final checkpoint are the same with or without
them. It is written before the state save of its step, so a run stopped there has it, and
a resumed run writes only the snapshots of the steps it takes. How a run is observed, not
what it trains: ``snapshot_every`` is a run option, outside the settings ``--resume``
compares.

A write that fails (a full disk) is one error naming the file and the reason (exit 1); the
metrics file of a run left with nothing to resume from is removed with it.
"""

from __future__ import annotations

import contextlib
import errno
import os
import shutil
import time
from abc import ABC, abstractmethod
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar

import torch

from doppler_cli.artifacts import make_provenance
from doppler_cli.console import progress
from doppler_cli.errors import InputError, WorkError
from doppler_cli.models.checkpoint import save_torch_atomic
from doppler_cli.runtime import StopSignals, resolve_device, set_threads

from .run import (
    Dist,
    Metrics,
    RunPaths,
    StateSaves,
    agree,
    barrier,
    check_finite_loss,
    ddp_wrap,
    distributed,
    local_batch,
    open_state,
    restore_progress,
    state_payload,
)


@dataclass(frozen=True)
class RunOptions:
    """How to run a training (the trainer-independent flags)."""

    output: str | os.PathLike[str]
    seed: int = 0
    device: str = "cpu"
    resume: bool = False
    force: bool = False
    threads: int | None = None
    argv: list[str] | None = None
    show_progress: bool = True
    input_paths: Sequence[str] = ()
    snapshot_every: int | None = None  # also write the model every N steps (None: never)


@dataclass(frozen=True)
class Tick:
    """One finished step as the frame saw it: ``value`` the (agreed) loss, ``mean`` the mean
    loss since the last metrics record, ``rate`` items per second this session, ``elapsed``
    this session's seconds and ``elapsed_total`` with the resumed run's."""

    step: int
    value: float
    mean: float
    rate: float
    elapsed: float
    elapsed_total: float


@dataclass(frozen=True)
class Done:
    """What ``finish`` is told: the step reached, the step this session began at, its
    seconds, the provenance, the files and whether the output may be replaced."""

    step: int
    first_step: int
    elapsed: float
    provenance: Mapping[str, Any]
    paths: RunPaths
    seed: int
    replace: bool
    dist: Dist

    @property
    def rate_of(self) -> float:
        """Steps per second of this session (0 when it took none)."""
        return (self.step - self.first_step) / self.elapsed if self.step > self.first_step \
            else 0.0


class Trainer(ABC):
    """One model's training, as :func:`run` drives it (hooks in the order called)."""

    name: ClassVar[str]  # the command, shown on the progress bar
    loss_name: ClassVar[str]  # what the non-finite-loss error calls the loss
    state_format: ClassVar[str]  # the training state's ``format``
    columns: ClassVar[tuple[tuple[str, str], ...]]  # progress fields: (name, column template)
    ddp: ClassVar[bool] = True  # whether torchrun processes train one model together

    config: Any  # has steps, batch_size, checkpoint_every, log_every
    optimizer: torch.optim.Optimizer
    module: torch.nn.Module  # what DDP wraps (``net``: it, or its wrapper)
    net: torch.nn.Module

    def check_output(self, paths: RunPaths, opts: RunOptions) -> None:
        """Refuse existing outputs (before any work)."""
        paths.refuse_existing(resume=opts.resume, force=opts.force)

    @abstractmethod
    def build(self, dd: Dist, batch: int, seed: int) -> None:
        """Models and optimizer (torch's generator was just seeded); ``batch`` this
        process's share of the batch."""

    @abstractmethod
    def load(self, state: Mapping[str, Any], where: Path, dd: Dist, seed: int) -> None:
        """Refuse a state of another run (InputError), then load its weights."""

    def prepare(self, dd: Dist, step: int, seed: int) -> None:  # noqa: B027 - optional hook
        """What training needs beyond the models, after the resume and before the clock."""

    def start(self, step: int) -> None:  # noqa: B027 - optional hook
        """Work that counts as training time, before the first step (a target bank)."""

    @abstractmethod
    def provenance_config(self, dd: Dist) -> dict[str, Any]:
        """The ``config`` of the provenance."""

    @abstractmethod
    def step(self, step: int) -> torch.Tensor:
        """One optimizer step after ``step`` steps; returns the loss (0-d tensor)."""

    def observe(self, tick: Tick) -> None:  # noqa: B027 - optional hook
        """Called with each checked step (every process)."""

    @abstractmethod
    def fields(self, tick: Tick) -> dict[str, str]:
        """The progress bar's fields for this step."""

    @abstractmethod
    def record(self, tick: Tick) -> dict[str, Any]:
        """The metrics record of this step (rank 0, every ``log_every`` steps)."""

    @abstractmethod
    def state_body(self) -> dict[str, Any]:
        """The trainer's part of the training state (configs, inputs, weights)."""

    @abstractmethod
    def state_last(self) -> tuple[str, Any]:
        """The last entry of the state (``("last_loss", x)`` or ``("last", record)``)."""

    @abstractmethod
    def finish(self, done: Done) -> dict[str, Any]:
        """Write the checkpoint (and a preview); returns the summary (rank 0)."""

    @abstractmethod
    def snapshot(self, done: Done, path: Path) -> None:
        """Write to ``path`` (atomically, replacing it) the checkpoint ``finish`` would write
        as of ``done``, without preview or summary (rank 0)."""


@contextlib.contextmanager
def _one_process(device: str) -> Iterator[Dist]:
    yield Dist(device=resolve_device(device))


@contextlib.contextmanager
def writing(path: Path, what: str) -> Iterator[None]:
    """WorkError naming ``path`` and the reason when writing it fails (OSError, or torch's
    stream writer, which says only that the write failed)."""
    try:
        yield
    except OSError as exc:
        reason = exc.strerror or str(exc) or type(exc).__name__
        raise WorkError(f"could not write the {what} {path}: {reason}") from None
    except RuntimeError as exc:
        if "PytorchStreamWriter" not in str(exc) and "file write failed" not in str(exc):
            raise
        reason = "the write failed"
        with contextlib.suppress(OSError):
            if shutil.disk_usage(path.parent).free < 1 << 20:
                reason = os.strerror(errno.ENOSPC)
        raise WorkError(f"could not write the {what} {path}: {reason}") from None


def check_snapshot_every(every: int | None) -> None:
    """InputError for ``--snapshot-every`` below 1 (None: no snapshots); the commands call it
    before loading any input."""
    if every is not None and every < 1:
        raise InputError(f"--snapshot-every must be >= 1, got {every}")


def run(trainer: Trainer, opts: RunOptions) -> dict[str, Any] | None:
    """Train with ``trainer`` (module docstring); the summary on rank 0, None elsewhere."""
    paths = RunPaths.of(opts.output)
    every = opts.snapshot_every
    check_snapshot_every(every)
    trainer.check_output(paths, opts)
    # A new run's model replaces the old one, so the old run's snapshots must go too: refused
    # without --force; with it, those this run does not rewrite are removed once it ends.
    stale: list[Path] = []
    if not opts.resume:
        if opts.force:
            stale = paths.snapshots()
        else:
            paths.refuse_snapshots()
    cfg, seed = trainer.config, opts.seed
    try:
        summary = _run(trainer, opts, paths, cfg, seed)
        if summary is not None and paths.output.exists():
            written = ({paths.snapshot(s) for s in range(every, cfg.steps + 1, every)}
                       if every else set())
            for p in stale:
                if p not in written:
                    p.unlink(missing_ok=True)
        return summary
    except WorkError:
        # A failed write: a metrics file with no state beside it has nothing to continue.
        if paths.metrics.exists() and not paths.state.exists():
            paths.metrics.unlink()
        raise


def _run(trainer: Trainer, opts: RunOptions, paths: RunPaths, cfg: Any, seed: int
         ) -> dict[str, Any] | None:
    group = distributed(opts.device) if trainer.ddp else _one_process(opts.device)
    with group as dd:
        set_threads(opts.threads)
        batch = local_batch(cfg.batch_size, dd)
        torch.manual_seed(seed)  # initial weights: a function of the seed only
        trainer.build(dd, batch, seed)
        step, elapsed_before = 0, 0.0
        state_obj = open_state(paths, resume=opts.resume, is_main=dd.is_main)
        if state_obj is not None:
            trainer.load(state_obj, paths.state, dd, seed)
            step, elapsed_before = restore_progress(state_obj, trainer.optimizer, paths,
                                                    is_main=dd.is_main)
        trainer.prepare(dd, step, seed)
        t_start = time.perf_counter()
        trainer.start(step)
        provenance = make_provenance(argv=opts.argv, seed=seed,
                                     config=trainer.provenance_config(dd),
                                     inputs=list(opts.input_paths))
        trainer.net = ddp_wrap(trainer.module, dd) if trainer.ddp else trainer.module
        metrics = Metrics(paths.metrics, provenance, step if state_obj else None) \
            if dd.is_main else None
        bar = None
        if dd.is_main and opts.show_progress:
            from rich.progress import TextColumn

            bar = progress(*(TextColumn(col) for _, col in trainer.columns))
        first_step = step

        def done_at(at: int) -> Done:
            return Done(step=at, first_step=first_step, elapsed=time.perf_counter() - t_start,
                        provenance=provenance, paths=paths, seed=seed,
                        replace=opts.force or opts.resume, dist=dd)

        def save_state() -> None:
            if dd.is_main:
                payload = state_payload(
                    format=trainer.state_format, step=step, seed=seed,
                    world=dd.world if trainer.ddp else None, body=trainer.state_body(),
                    optimizer=trainer.optimizer,
                    elapsed=elapsed_before + time.perf_counter() - t_start,
                    last=trainer.state_last())
                with writing(paths.state, "training state"):
                    save_torch_atomic(paths.state, payload, force=True)

        saves = StateSaves(save_state, paths.state, every=cfg.checkpoint_every,
                           steps=cfg.steps, resumed_at=step if state_obj else None)
        recent: list[float] = []
        try:
            with StopSignals() as stop, (bar or contextlib.nullcontext()):
                task = None
                if bar is not None:
                    task = bar.add_task(trainer.name, total=cfg.steps, completed=step,
                                        **{name: "-" for name, _ in trainer.columns})
                trainer.module.train()
                while step < cfg.steps:
                    loss = trainer.step(step)
                    step += 1
                    value, stopping = agree(loss, stop, dd)
                    check_finite_loss(value, step=step, what=trainer.loss_name,
                                      state=paths.state, last_good=saves.last_good)
                    recent.append(value)
                    elapsed = time.perf_counter() - t_start
                    tick = Tick(step=step, value=value, mean=sum(recent) / len(recent),
                                rate=(step - first_step) * cfg.batch_size / max(elapsed, 1e-9),
                                elapsed=elapsed, elapsed_total=elapsed_before + elapsed)
                    trainer.observe(tick)
                    if bar is not None and task is not None:
                        bar.update(task, completed=step, **trainer.fields(tick))
                    if metrics is not None and (step % cfg.log_every == 0
                                                or step == cfg.steps):
                        metrics.write(trainer.record(tick))
                        recent = []
                    if dd.is_main and opts.snapshot_every and step % opts.snapshot_every == 0:
                        with writing(paths.snapshot(step), "snapshot"):
                            trainer.snapshot(done_at(step), paths.snapshot(step))
                    saves.after_step(step, stopping=stopping, signum=stop.signum)
                saves.finish(step)
        finally:
            if metrics is not None:
                metrics.close()

        summary: dict[str, Any] | None = None
        if dd.is_main:
            done = done_at(step)
            with writing(paths.output, "checkpoint"):
                summary = trainer.finish(done)
        barrier(dd)
        return summary
