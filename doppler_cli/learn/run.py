"""Run control shared by the trainers (``train-diffusion``, ``train-critic``, ``train-regressor``).

What a training run does besides its steps, the same way in every trainer:

- :class:`RunPaths`: the files beside the output checkpoint (state, metrics, preview,
  snapshots);
- :func:`distributed` (:class:`Dist`, on :func:`doppler_cli.runtime.resolve_device`),
  :func:`local_batch`, :func:`ddp_wrap`, :func:`agree`, :func:`barrier`: where the run
  computes, and the torchrun process group under DDP;
- :class:`TrainingInterrupted`, :class:`StateSaves` (with ``runtime.StopSignals``):
  SIGTERM/SIGINT stop at a step boundary after the state is saved (exit 128 + signal);
  states are saved on a cadence and at the end; :func:`check_finite_loss` names the last
  good one;
- :class:`Metrics`: the metrics JSON-lines file, cut back to the resumed step on ``--resume``;
- :func:`state_payload`, :func:`open_state`, :func:`restore_progress` and the
  ``check_state_*`` / :func:`check_same_run` refusals: the ``--resume`` training state and
  what it must share with the run that continues it;

The frame that calls them in order is :func:`doppler_cli.learn.loop.run`; the settings and
presets are :mod:`doppler_cli.learn.settings`.
"""

from __future__ import annotations

import contextlib
import dataclasses
import glob
import json
import math
import os
import signal
import sys
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
import torch.distributed as dist

from doppler_cli.artifacts.jsonl import dumps_record, provenance_record
from doppler_cli.console import log
from doppler_cli.errors import DopplerError, InputError, WorkError
from doppler_cli.models.checkpoint import load_torch
from doppler_cli.runtime import StopSignals, resolve_device

# Fields that may change when a run is resumed (they do not change what a step computes).
RESUMABLE_CHANGES = ("steps", "checkpoint_every", "log_every")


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
        """``RUN/x.pt`` -> ``RUN/x.train.pt``, ``RUN/x.metrics.jsonl``, ``RUN/x.preview.png``."""
        out = Path(output)
        stem = out.name[:-3] if out.name.endswith(".pt") else out.name
        return cls(out, out.with_name(stem + ".train.pt"), out.with_name(stem + ".metrics.jsonl"),
                   out.with_name(stem + ".preview.png"))

    def refuse_existing(self, *, resume: bool, force: bool, preview: bool = False) -> None:
        """Refuse (InputError) before any work: without ``resume``, an existing output or
        another run's state; with ``resume``, an existing output (a finished model is never
        replaced by a resume: with its state, ``--force`` continues it from there, without
        one ``--force`` trains a new model over it); with ``preview`` an existing preview.
        ``force`` allows them all."""
        if force:
            return
        if resume and self.output.exists():
            if self.state.exists():
                raise InputError("exists: that run is finished (--resume never replaces a "
                                 "finished model; add --force to continue it from "
                                 f"{self.state.name} and replace it)", path=str(self.output))
            raise InputError(f"exists, and there is no training state {self.state.name} "
                             "beside it to resume (--resume never replaces a finished model; "
                             "use --force to train a new one over it)", path=str(self.output))
        if not resume:
            for p in (self.output, self.state):
                if p.exists():
                    hint = (" (use --resume to continue that run, or --force)" if p == self.state
                            else " (use --force to overwrite)")
                    raise InputError("exists" + hint, path=str(p))
        if preview and self.preview.exists() and not resume:
            raise InputError("exists (use --force to overwrite)", path=str(self.preview))

    @property
    def stem(self) -> str:
        """The output's name without ``.pt`` (what the files beside it are named after)."""
        return self.output.name[:-3] if self.output.name.endswith(".pt") else self.output.name

    def snapshot(self, step: int) -> Path:
        """``RUN/x.pt`` -> ``RUN/x.step-<step>.pt``: the model as it was after ``step`` steps."""
        return self.output.with_name(f"{self.stem}.step-{step}.pt")

    def snapshots(self) -> list[Path]:
        """The existing snapshots of this output (``RUN/x.step-<digits>.pt``), sorted."""
        head = self.stem + ".step-"
        return [p for p in sorted(self.output.parent.glob(glob.escape(head) + "*.pt"))
                if p.name[len(head):-3].isdigit()]

    def refuse_snapshots(self) -> None:
        """Refuse (InputError) an existing snapshot of this output for a new run: another
        run's snapshots beside this one's would read as one curve (a resumed run keeps them
        and replaces those of the steps it takes; a forced run removes them once it ends)."""
        for p in self.snapshots():
            raise InputError("exists: a snapshot of another run (use --force to "
                             "overwrite)", path=str(p))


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
        """Whether this is a DDP run (more than one process)."""
        return self.world > 1

    @property
    def is_main(self) -> bool:
        """Rank 0: the process that writes checkpoints, metrics and the summary."""
        return self.rank == 0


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


def local_batch(batch_size: int, dd: Dist) -> int:
    """Each process's share of the global batch (InputError when it does not divide)."""
    if batch_size % dd.world:
        raise InputError(f"--batch-size {batch_size} is not divisible by the "
                         f"{dd.world} processes")
    return batch_size // dd.world


def ddp_wrap(module: torch.nn.Module, dd: Dist) -> torch.nn.Module:
    """``module`` itself in one process, its DistributedDataParallel wrapper under DDP."""
    if not dd.enabled:
        return module
    return torch.nn.parallel.DistributedDataParallel(
        module, device_ids=[dd.device.index] if dd.device.type == "cuda" else None)


def agree(loss: torch.Tensor, stop: StopSignals, dd: Dist) -> tuple[float, bool]:
    """``(mean loss over the processes, whether any process was asked to stop)``: one
    all-reduce per step under DDP, so every rank stops at the same step."""
    flags = torch.tensor([loss.detach().float().item(), float(stop.signum is not None)])
    if dd.enabled:
        dist.all_reduce(flags)
        flags[0] /= dd.world
    return float(flags[0]), bool(flags[1] > 0)


def barrier(dd: Dist) -> None:
    """Wait for every process (rank 0 writes the outputs while the others wait)."""
    if dd.enabled:
        dist.barrier()


# -- signals ------------------------------------------------------------------------------------
class TrainingInterrupted(DopplerError):
    """SIGTERM/SIGINT stopped the run after saving its state (exit 128 + signal)."""

    def __init__(self, signum: int, step: int, state: Path) -> None:
        name = signal.Signals(signum).name
        super().__init__(f"{name} at step {step}: training state saved to {state} "
                         "(continue with --resume)")
        self.exit_code = 128 + int(signum)


# -- metrics ------------------------------------------------------------------------------------
class Metrics:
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
        """Append one record (flushed: a reader follows the run live)."""
        self._f.write(dumps_record(record) + "\n")
        self._f.flush()

    def close(self) -> None:
        """Close the file (the records are already flushed)."""
        self._f.close()


class StateSaves:
    """When a run saves its training state (``save``): every ``every`` steps before the last,
    at a stop signal (then :class:`TrainingInterrupted`), and at the end. ``last_good`` is the
    step of the latest state saved (or resumed from), for the non-finite loss error."""

    def __init__(self, save: Callable[[], None], state: Path, *, every: int, steps: int,
                 resumed_at: int | None) -> None:
        self.save, self.state, self.every, self.steps = save, state, every, steps
        self.resumed = resumed_at is not None
        self.first_step = resumed_at or 0
        self.last_good = resumed_at

    def after_step(self, step: int, *, stopping: bool, signum: int | None) -> None:
        """Save and raise TrainingInterrupted when ``stopping`` (``signum`` None: another
        process was signalled, reported as SIGTERM); else save on the checkpoint cadence."""
        if stopping:
            self.save()
            raise TrainingInterrupted(signum if signum is not None else signal.SIGTERM, step,
                                      self.state)
        if step % self.every == 0 and step < self.steps:
            self.save()
            self.last_good = step

    def finish(self, step: int) -> None:
        """The final save, skipped when a resumed run had no step left to take."""
        if step > self.first_step or not self.resumed:
            self.save()


def check_finite_loss(value: float, *, step: int, what: str, state: Path,
                      last_good: int | None) -> None:
    """WorkError when the loss went NaN/inf, naming the last good training state."""
    if not math.isfinite(value):
        where = (f"the last good training state is {state} (step {last_good})"
                 if last_good is not None else "no training state was saved yet")
        raise WorkError(f"{what} is {value} at step {step}; stopped ({where}; try a lower --lr)")


def print_summary(summary: Mapping[str, Any]) -> None:
    """The one JSON line on stdout."""
    sys.stdout.write(dumps_record(summary) + "\n")
    sys.stdout.flush()


# -- the training state -------------------------------------------------------------------------
def cpu_state(module: torch.nn.Module) -> dict[str, torch.Tensor]:
    """A module's weights, detached, on the CPU (what a training state stores)."""
    return {k: v.detach().cpu() for k, v in module.state_dict().items()}


def state_payload(*, format: str, step: int, seed: int, world: int | None,
                  body: Mapping[str, Any], optimizer: torch.optim.Optimizer, elapsed: float,
                  last: tuple[str, Any]) -> dict[str, Any]:
    """The ``--resume`` state: ``format, step, seed, [world_size], *body, optimizer, rng,
    elapsed_s, <last>`` in that order (``world`` None leaves ``world_size`` out), loadable with
    ``torch.load(weights_only=True)``."""
    head: dict[str, Any] = {"format": format, "step": step, "seed": seed}
    if world is not None:
        head["world_size"] = world
    return {
        **head,
        **body,
        "optimizer": optimizer.state_dict(),
        "rng": {"torch": torch.get_rng_state()},
        "elapsed_s": elapsed,
        last[0]: last[1],
    }


def open_state(paths: RunPaths, *, resume: bool, is_main: bool = True
               ) -> dict[str, Any] | None:
    """The training state to continue (``resume`` and one exists), else None (logging that a
    resume starts afresh)."""
    if resume and paths.state.exists():
        return load_torch(paths.state, what="training state")
    if resume and is_main:
        log(f"no training state at {paths.state}: starting a new run")
    return None


def restore_progress(state: Mapping[str, Any], optimizer: torch.optim.Optimizer, paths: RunPaths,
                     *, is_main: bool = True) -> tuple[int, float]:
    """Load the optimizer and torch RNG of a checked state; returns ``(step, elapsed_s)``."""
    optimizer.load_state_dict(state["optimizer"])
    torch.set_rng_state(state["rng"]["torch"])
    step = int(state["step"])
    if is_main:
        log(f"resuming {paths.state} at step {step}")
    return step, float(state.get("elapsed_s", 0.0))


def check_state_format(state: Mapping[str, Any], fmt: str, what: str, where: str) -> None:
    """Refuse a file that is not a ``what`` training state."""
    if state.get("format") != fmt:
        raise InputError(f"not a {what} training state (format {state.get('format')!r})",
                         path=where)


def check_state_inputs(state: Mapping[str, Any], inputs: Mapping[str, Any], where: str) -> None:
    """Refuse a state made from other inputs (``{"dataset_hash": ..., ...}`` content hashes)."""
    old_inputs = dict(state.get("inputs") or {})
    for key, value in inputs.items():
        if old_inputs.get(key) != value:
            raise InputError(f"training state was made from another {key.split('_')[0]} "
                             "(content hash differs); use --force to start over", path=where)


def check_state_settings(state: Mapping[str, Any], new: Mapping[str, Any], where: str, *,
                         defaults: Mapping[str, Any] | None = None) -> None:
    """Refuse a state whose training config differs from ``new`` in more than
    :data:`RESUMABLE_CHANGES`; ``defaults`` fill settings older states were written without."""
    old = dict(state.get("train_config") or {})
    for key, value in (defaults or {}).items():
        old.setdefault(key, value)
    changed = sorted(k for k in set(old) | set(new)
                     if k not in RESUMABLE_CHANGES and old.get(k) != new.get(k))
    if changed:
        diffs = ", ".join(f"{k} {old.get(k)!r} -> {new.get(k)!r}" for k in changed)
        raise InputError(f"cannot resume with different settings ({diffs}); only "
                         f"{', '.join(RESUMABLE_CHANGES)} may change", path=where)


def check_state_model(state: Mapping[str, Any], key: str, config: Mapping[str, Any],
                      what: str, where: str) -> None:
    """Refuse a state whose model config (``state[key]``) differs from this run's."""
    if state.get(key) != config:
        raise InputError(f"training state's {what} config differs from this run's", path=where)


def check_state_seed(state: Mapping[str, Any], seed: int, where: str) -> None:
    """Refuse a state of another seed (its draws would not continue this run's)."""
    if state.get("seed") != seed:
        raise InputError(f"training state was seeded {state.get('seed')}, this run {seed}",
                         path=where)


def check_same_run(state: Mapping[str, Any], where: str, *, settings: Mapping[str, Any],
                   model_key: str, model_config: Mapping[str, Any], model_what: str, seed: int,
                   world: int | None = None, world_note: str = "",
                   defaults: Mapping[str, Any] | None = None) -> None:
    """The refusals every trainer makes after its input checks, in this order: other
    settings, another model config, another seed and (``world`` given) another process count."""
    check_state_settings(state, settings, where, defaults=defaults)
    check_state_model(state, model_key, model_config, model_what, where)
    check_state_seed(state, seed, where)
    if world is not None:
        check_state_world(state, world, where, world_note)


def check_state_world(state: Mapping[str, Any], world: int, where: str, note: str = "") -> None:
    """Refuse a state made by another number of processes (``note`` says why it matters)."""
    if state.get("world_size") != world:
        raise InputError(f"training state was made by {state.get('world_size')} processes, "
                         f"this run has {world}{note}", path=where)
