"""Where a stage computes and how it stops: devices, CPU threads, stop signals, keyed generators.

One module for every stage that runs torch (the trainers in ``learn/``, plan and rollout in
``planning/``), so ``--device`` and ``--threads`` mean the same everywhere:

- :func:`resolve_device`: ``cpu``, ``cuda`` (an error when absent) or ``auto``;
- :func:`set_threads`: ``--threads`` (>= 1; None leaves torch's default);
- :class:`StopSignals`: SIGTERM/SIGINT recorded instead of dying, so a loop saves and stops at
  a boundary (a training step, a chunk of episodes);
- :func:`key_generator`: generators that are functions of their keys only, so a resumed run
  draws exactly what an uninterrupted one would have.
"""

from __future__ import annotations

import signal
import threading
from typing import Any

import numpy as np
import torch

from doppler_cli.errors import InputError

DEVICES = ("cpu", "cuda", "auto")


def resolve_device(name: str, local_rank: int = 0) -> torch.device:
    """``cpu``, ``cuda`` (InputError when absent; the ``local_rank``-th card under torchrun) or
    ``auto`` (cuda when available)."""
    if name == "auto":
        name = "cuda" if torch.cuda.is_available() else "cpu"
    if name == "cuda":
        if not torch.cuda.is_available():
            raise InputError("--device cuda: no CUDA device is available (use cpu or auto)")
        return torch.device("cuda", local_rank % torch.cuda.device_count())
    if name != "cpu":
        raise InputError(f"unknown device '{name}' (use {', '.join(DEVICES)})")
    return torch.device("cpu")


def set_threads(threads: int | None) -> None:
    """``--threads``: torch's CPU threads for this process (None leaves torch's default)."""
    if threads is None:
        return
    if threads < 1:
        raise InputError(f"--threads must be >= 1, got {threads}")
    torch.set_num_threads(threads)


class StopSignals:
    """Record SIGTERM/SIGINT instead of dying, so a loop can save and exit at a boundary (a
    step, a chunk of episodes). A second SIGINT interrupts at once (a user who really wants
    out). Outside the main thread (where Python allows no handlers) it records nothing."""

    def __init__(self) -> None:
        self.signum: int | None = None
        self._old: dict[int, Any] = {}

    def _handle(self, signum: int, frame: Any) -> None:
        if self.signum is not None and signum == signal.SIGINT:
            raise KeyboardInterrupt
        self.signum = signum

    def __enter__(self) -> StopSignals:
        if threading.current_thread() is threading.main_thread():
            for s in (signal.SIGTERM, signal.SIGINT):
                self._old[s] = signal.signal(s, self._handle)
        return self

    def __exit__(self, *exc: object) -> None:
        for s, old in self._old.items():
            signal.signal(s, old)


def key_generator(*keys: int) -> torch.Generator:
    """A CPU generator that is a function of the keys only (e.g. (seed, rank, step)), not of a
    running stream: a resumed run draws exactly what the uninterrupted one would have."""
    state = np.random.SeedSequence(list(keys)).generate_state(2, dtype=np.uint32)
    return torch.Generator().manual_seed(int(state[0]) << 32 | int(state[1]))
