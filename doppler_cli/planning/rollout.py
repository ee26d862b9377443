"""Closed-loop evaluation of a plan stream (what ``doppler rollout`` runs).

Every plan record is run again from its start in the simulator, replanning with the models
the record names (refused if their content hashes differ), optionally perturbed
(:mod:`.perturb`) and with actuation noise. Records are read lazily, so ``plan | rollout``
starts on the first chunk while the planner still writes the rest. Finished chunks are kept in
a :class:`~.results.ChunkStore`, so an interrupted run (SIGTERM/SIGINT: it stops after the
chunk in progress) continues with ``--resume`` and gives the same results as an uninterrupted
one. The results are written atomically at the end (:mod:`.results`).

The record's settings travel to the planner unchanged, so a setting of how the plan stage's
episodes are executed is the rollout's too: ``open_loop_steps = "limit"`` (``plan
--open-loop-steps limit``) has the open-loop baselines track their one plan for the env's
episode limit, holding the last waypoint (:mod:`.planner`).
"""

from __future__ import annotations

import math
import signal
from collections.abc import Callable, Iterable, Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from doppler_cli.errors import DopplerError, InputError
from doppler_cli.runtime import StopSignals

from .baselines.diffuser import open_loop_steps_setting
from .methods import Method, Models, get_method, load_models
from .perturb import PerturbConfig
from .plan_stage import sampling_steps_setting
from .planner import (
    DEFAULT_MAX_OPTIONS,
    EpisodeResult,
    EpisodeSpec,
    PlannerConfig,
    run_episodes,
)
from .records import PlanRecord

# StopSignals (runtime) is checked between chunks of episodes, as the trainers check it
# between steps.
__all__ = ["RolloutInterrupted", "RolloutSetup", "StopSignals", "check_consistent",
           "fingerprint", "planner_config", "run_rollout", "setup_from_record"]

# Record fields every record of one rollout must share: one rollout = one method, one set of
# models, one planner configuration (the report groups results by these).
_SHARED = ("env", "method", "settings", "planner")


class RolloutInterrupted(DopplerError):
    """A stop signal ended the run after a chunk; its state is kept (exit 128 + signal)."""

    def __init__(self, signum: int, chunks: int, where: Path) -> None:
        super().__init__(f"{signal.Signals(signum).name}: {chunks} chunk(s) of episodes saved "
                         f"in {where} (continue with --resume)")
        self.exit_code = 128 + int(signum)


@dataclass
class RolloutSetup:
    """What the first record fixes for the whole rollout."""

    env_id: str
    method: Method
    models: Models
    config: PlannerConfig
    settings: dict[str, Any]
    first: PlanRecord


def planner_config(record: PlanRecord, *, batch: int | None, perturb: PerturbConfig | None,
                   control_noise: float) -> PlannerConfig:
    """The planner settings of a record, with the rollout's own additions."""
    p, s = record.planner, record.settings
    try:
        zeta = float(s.get("zeta", 1.0))
    except (TypeError, ValueError):
        raise InputError(f"settings of the plan record: zeta {s.get('zeta')!r} is not a "
                         "number") from None
    if not math.isfinite(zeta) or zeta < 0:  # the diversity weight, as plan --zeta
        raise InputError(f"settings of the plan record: zeta must be a finite number >= 0, "
                         f"got {s.get('zeta')!r}")
    try:
        return PlannerConfig(
            m=int(s.get("m", 4)), zeta=zeta,
            replan_every=p.get("replan_every"),
            max_options=int(p.get("max_options", DEFAULT_MAX_OPTIONS)),
            max_steps=p.get("max_steps"), episode_limit=p.get("episode_limit"),
            batch=int(batch if batch is not None else p.get("batch", 64)),
            control_noise=float(control_noise), perturb=perturb)
    except (TypeError, ValueError) as exc:
        raise InputError(f"planner settings of the plan record: {exc}") from None


def setup_from_record(record: PlanRecord, *, models_dir: str | None, device: str,
                      batch: int | None, perturb: PerturbConfig | None,
                      control_noise: float, episode_limit: int) -> RolloutSetup:
    """Load the record's models (hash-checked) and resolve its planner settings."""
    method = get_method(record.method)
    steps_of_plan = record.settings.get("open_loop_steps", "plan")
    try:
        open_loop_steps_setting(method, str(steps_of_plan))
    except InputError as exc:
        raise InputError(f"settings of the plan record: {exc}") from None
    missing = [r for r in method.requires if r not in record.models]
    if missing:
        raise InputError(f"plan record names no {', '.join(missing)} model (method "
                         f"{record.method} needs {', '.join(method.requires)})")
    paths = None if models_dir is not None else {
        r: record.models[r]["path"] for r in method.requires}
    expect = {r: record.models[r].get("content_hash") for r in method.requires}
    models = load_models(models_dir, method.requires, env_id=record.env, device=device,
                         paths=paths, expect=expect)
    # plan --sampling-steps: the record's K must fit the models it replans with
    sampling_steps_setting(record.settings.get("sampling_steps"), models,
                         flag="settings of the plan record: sampling_steps")
    k = method.horizon(models) - 1
    try:
        config = planner_config(record, batch=batch, perturb=perturb,
                                control_noise=control_noise
                                ).resolve(k, episode_limit, method.open_loop)
    except ValueError as exc:
        raise InputError(f"plan record: {exc}") from None
    return RolloutSetup(env_id=record.env, method=method, models=models, config=config,
                        settings=dict(record.settings), first=record)


def check_consistent(first: PlanRecord, record: PlanRecord, where: str, line: int) -> None:
    """Refuse a stream that mixes methods, models or planner settings."""
    for name in _SHARED:
        if first.raw.get(name) != record.raw.get(name):
            raise InputError(f"record's {name} ({record.raw.get(name)!r}) differs from the "
                             f"first record's ({first.raw.get(name)!r}); roll out one method "
                             "and configuration per stream", path=where, line=line)
    hashes = {r: m.get("content_hash") for r, m in record.models.items()}
    first_hashes = {r: m.get("content_hash") for r, m in first.models.items()}
    if hashes != first_hashes:
        raise InputError("record names other models than the first record; roll out one set "
                         "of models per stream", path=where, line=line)


def run_rollout(
    records: Iterable[PlanRecord],
    setup: RolloutSetup,
    *,
    make_env: Callable[[], Any],
    act_dim: int,
    seed: int | None,
    store: Any,
    resumed_chunks: int,
    stop: StopSignals | None,
    on_result: Callable[[EpisodeResult, PlanRecord], None],
) -> tuple[list[EpisodeResult], list[PlanRecord]]:
    """Run every record closed loop; returns the results and their records, in order.

    ``seed`` overrides each record's seed (None keeps them). ``store`` keeps finished chunks
    (``save``/``load``); ``stop`` is checked after each chunk that ran.
    """
    kept: dict[str, PlanRecord] = {}
    order: list[PlanRecord] = []

    def specs() -> Iterator[EpisodeSpec]:
        for rec in records:
            spec = EpisodeSpec(key=rec.key, task=rec.task, formula=rec.formula,
                               start=rec.start, seed=rec.seed if seed is None else int(seed),
                               settings=setup.settings)
            if spec.key in kept:
                raise InputError(f"episode {spec.key} appears twice in the plan stream")
            kept[spec.key] = rec
            order.append(rec)
            yield spec

    ran = [0]

    def on_chunk(index: int, results: list[EpisodeResult]) -> None:
        store.save(index, results)
        ran[0] += 1
        if stop is not None and stop.signum is not None:
            raise RolloutInterrupted(stop.signum, index + 1, store.dir)

    def resume(index: int, batch: list[EpisodeSpec]) -> list[EpisodeResult] | None:
        if index >= resumed_chunks:
            return None
        return store.load(index, batch)

    results: list[EpisodeResult] = []
    for result in run_episodes(specs(), method=setup.method, models=setup.models,
                               config=setup.config, mode="rollout", make_env=make_env,
                               act_dim=act_dim, on_chunk=on_chunk, resume=resume):
        results.append(result)
        on_result(result, kept[result.spec.key])
    return results, [kept[r.spec.key] for r in results]


def fingerprint(setup: RolloutSetup, *, seed: int | None, shard: tuple[int, int] | None,
                extra: Mapping[str, Any]) -> dict[str, Any]:
    """What a resumed run must share with the run it continues."""
    return {"env": setup.env_id, "method": setup.method.name,
            "models": {r: m["content_hash"] for r, m in setup.models.files.items()},
            "settings": setup.settings, "planner": setup.config.to_dict(), "seed": seed,
            "shard": list(shard) if shard else None, **dict(extra)}
