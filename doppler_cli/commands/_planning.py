"""Options and helpers shared by `doppler plan` and `doppler rollout`."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import click


def device_options(f: Callable[..., Any]) -> Callable[..., Any]:
    """``--device`` and ``--threads``."""
    f = click.option("--threads", type=int, default=1, show_default=True,
                     help="CPU threads for torch. A batch of decisions is small and bound by "
                          "per-call overhead, so one thread is fastest on a busy 2-core "
                          "machine (more threads contend with the other jobs for the cores); "
                          "raise it for large --batch on idle cores.")(f)
    f = click.option("--device", type=click.Choice(["cpu", "cuda", "auto"]), default="cpu",
                     show_default=True,
                     help="Where the models sample and score (auto: cuda when available).")(f)
    return f


def setup_torch(device: str, threads: int | None) -> str:
    """Apply ``--threads`` and resolve ``--device`` to ``cpu`` or ``cuda`` (runtime's rules,
    the trainers' too)."""
    from doppler_cli.runtime import resolve_device, set_threads

    set_threads(threads)
    return resolve_device(device).type


class EpisodeProgress:
    """Episodes done / total, satisfied so far, episodes per second and ETA, as a rich bar on
    stderr while a plan or rollout runs; nothing at all when stderr is not a terminal (logs,
    CI), where the start and end log lines say what ran. ``total`` None (a piped plan
    stream, read as it comes): the count and rate without a bar or ETA."""

    def __init__(self, name: str, total: int | None) -> None:
        from rich.progress import TextColumn

        from doppler_cli.console import progress

        self.bar = progress(TextColumn("satisfied {task.fields[satisfied]}"),
                            TextColumn("{task.fields[rate]} ep/s"), redirect_stdout=False)
        self.name, self.total = name, total
        self.done = self.satisfied = 0
        self.started = 0.0

    def __enter__(self) -> EpisodeProgress:
        import time

        self.bar.__enter__()
        self.task = self.bar.add_task(self.name, total=self.total, satisfied=0, rate="-")
        self.started = time.perf_counter()
        return self

    def __call__(self, verdict: str) -> None:
        """One more episode finished with ``verdict``."""
        import time

        self.done += 1
        self.satisfied += verdict == "satisfied"
        seconds = time.perf_counter() - self.started
        rate = f"{self.done / seconds:.2f}" if seconds > 0 else "-"
        self.bar.update(self.task, completed=self.done, satisfied=self.satisfied, rate=rate)

    def __exit__(self, *exc: object) -> None:
        self.bar.__exit__(None, None, None)
