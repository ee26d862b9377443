"""The rollout stage as a library: a plan stream -> closed-loop results (what ``doppler
rollout`` runs), callable without click::

    from doppler_cli.planning.rollout_stage import RolloutSettings, rollout_stream

    results, records, digest = rollout_stream(["plans.jsonl"], "results.zarr",
                                              RolloutSettings(control_noise=0.05))

:func:`prepare_rollout` reads the plan stream (:mod:`.plan_stream`; checked whole before any
episode runs wherever it can be), loads the models its records name (hash-checked) and fixes
the planner settings; :meth:`RolloutJob.run` runs the episodes (``planning.rollout``), keeping
finished chunks in the resume store beside the output; :meth:`RolloutJob.write` writes the
results dataset atomically (:mod:`.results`) and drops the store.

Bad input is an InputError with nothing left behind: no result reported (a pipe's results are
held until its last record is checked), no resume store and no shard folder that this run
made (a store an earlier run left for ``--resume`` stays).
"""

from __future__ import annotations

import os
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from doppler_cli.errors import InputError

from .checks import check_finite, check_propositions, check_seed
from .perturb import PerturbConfig
from .plan_stream import PlanStream

__all__ = ["RolloutJob", "RolloutSettings", "perturb_config", "prepare_rollout",
           "rollout_stream"]


def perturb_config(count: int = 1, near: float = 0.5,
                   window: tuple[int, int] | None = None) -> PerturbConfig:
    """``--perturb-count``, ``--perturb-near`` and ``--perturb-window`` as a
    :class:`~.perturb.PerturbConfig` (InputError naming the flag for a bad value)."""
    if int(count) < 1:
        raise InputError(f"--perturb-count must be >= 1, got {count}")
    check_finite("--perturb-near", near, low=0.0, high=1.0)
    try:
        return PerturbConfig(count=int(count), near=float(near), window=window)
    except ValueError as exc:
        raise InputError(f"--perturb-window: {exc}") from None


@dataclass(frozen=True)
class RolloutSettings:
    """What ``doppler rollout``'s flags set (the same names, the same defaults)."""

    perturb: PerturbConfig | None = None
    control_noise: float = 0.0
    seed: int | None = None
    models_dir: str | None = None
    batch: int | None = None
    shard: tuple[int, int] | None = None
    resume: bool = False
    device: str = "cpu"

    def check(self) -> None:
        """The numbers a flag may take (InputError naming the flag)."""
        check_finite("--control-noise", self.control_noise, low=0.0)
        check_seed("--seed", self.seed)
        if self.batch is not None and int(self.batch) < 1:
            raise InputError(f"--batch must be >= 1, got {self.batch}")
        if self.perturb is not None:
            check_finite("--perturb-near", self.perturb.near, low=0.0, high=1.0)
            if self.perturb.count < 1:
                raise InputError(f"--perturb-count must be >= 1, got {self.perturb.count}")


@dataclass
class RolloutJob:
    """A checked rollout, ready to run into ``target``."""

    target: Path
    settings: RolloutSettings
    stream: PlanStream
    env: Any
    env_spec: dict[str, Any]
    setup: Any
    device: str
    records: Any  # the records to run: a list, or a lazy checked iterator (a pipe)
    store: Any
    counts: dict[str, int] = field(default_factory=dict)
    resumed: int = 0
    parent_existed: bool | None = None  # whether target's folder was there (None: not opened)

    @property
    def total(self) -> int | None:
        """Episodes to run, when the stream was read whole (else None)."""
        return self.stream.total

    @property
    def inputs(self) -> list[str]:
        """Every file this rollout reads: the plan stream files and the model files."""
        return [*self.stream.paths, *[m["path"] for m in self.setup.models.files.values()]]

    def extra(self) -> dict[str, Any]:
        s = self.settings
        return {"control_noise": s.control_noise,
                "perturb": s.perturb.to_dict() if s.perturb else None, "batch": s.batch}

    def open_store(self) -> int:
        """Open the resume store (``settings.resume``: keep its matching chunks); returns
        the chunks found. A store of other settings is refused (InputError), left as it
        is."""
        self.parent_existed = self.target.parent.exists()
        self.resumed = self.store.open(self.settings.resume)
        return self.resumed

    def run(self, *, on_result: Callable[[Any, Any], None],
            on_episode: Callable[[Any], None] | None = None, stop: Any = None
            ) -> tuple[list[Any], list[Any]]:
        """Run every record closed loop; returns the results and their records, in order.

        ``on_episode(result)`` is called as each episode finishes (progress);
        ``on_result(result, record)`` only once the whole stream has been checked (at once
        for files; a pipe's results are held until its end). ``stop``
        (:class:`~doppler_cli.runtime.StopSignals`) ends the run after a chunk. Opens the
        store first if :meth:`open_store` was not called."""
        from doppler_cli.envs.registry import make

        from .rollout import run_rollout

        if self.parent_existed is None:
            self.open_store()
        held: list[tuple[Any, Any]] = []

        def each(result: Any, record: Any) -> None:
            self.counts[result.verdict] = self.counts.get(result.verdict, 0) + 1
            if on_episode is not None:
                on_episode(result)
            held.append((result, record))
            if self.stream.complete:
                for r, rec in held:
                    on_result(r, rec)
                held.clear()

        env_id = self.stream.first.env
        try:
            results, records = run_rollout(
                self.records, self.setup, make_env=lambda: make(env_id),
                act_dim=self.env.act_dim, seed=self.settings.seed, store=self.store,
                resumed_chunks=self.resumed, stop=stop, on_result=each)
        except InputError:
            self.discard()
            raise
        for r, rec in held:
            on_result(r, rec)
        return results, records

    def discard(self) -> None:
        """Remove what this run made: the resume store it created, and the shard folder
        when it made that too and nothing else is in it."""
        if self.store.created:
            self.store.remove()
        parent = self.target.parent
        if self.parent_existed is False and parent.is_dir():
            try:
                parent.rmdir()  # only if empty
            except OSError:
                pass

    def attrs(self, results: Sequence[Any]) -> dict[str, Any]:
        """The results dataset's root attrs (:mod:`.results`)."""
        from doppler_cli.artifacts import make_provenance

        from .results import perturbation_events

        s, setup = self.settings, self.setup
        seeds = sorted({int(r.spec.seed) for r in results})
        extra = self.extra()
        rollout_cfg = {"seed": s.seed, "seeds": seeds, "perturb": extra["perturb"],
                       "control_noise": s.control_noise,
                       "shard": list(s.shard) if s.shard else None}
        return {
            "env_id": self.stream.first.env, "env_spec": self.env_spec,
            "propositions": self.env.region_spec.propositions,
            "regions": self.env.region_spec.to_dict(), "method": setup.method.name,
            "settings": setup.settings, "planner": setup.config.to_dict(),
            "models": setup.models.files, "rollout": rollout_cfg,
            "perturbation_events": perturbation_events(results),
            "provenance": make_provenance(argv=None, seed=s.seed, config={
                "rollout": rollout_cfg, "planner": setup.config.to_dict(),
                "method": setup.method.name, "settings": setup.settings,
                "models": setup.models.files, "device": self.device},
                inputs=self.inputs),
        }

    def write(self, results: Sequence[Any], records: Sequence[Any], *, force: bool = False
              ) -> str:
        """Write the results dataset atomically, drop the resume store; returns the
        dataset's content hash."""
        from doppler_cli.artifacts import write_dataset

        from .results import results_arrays

        try:
            arrays = results_arrays(results, records)
            attrs = self.attrs(results)
        except InputError:
            self.discard()
            raise
        digest = write_dataset(self.target, arrays, attrs, force=force)
        self.store.remove()
        return digest

    def close(self) -> None:
        self.env.close()

    def __enter__(self) -> RolloutJob:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def prepare_rollout(plans: Sequence[str], target: str | os.PathLike[str],
                    settings: RolloutSettings = RolloutSettings()) -> RolloutJob:
    """Read and check the plan stream ``plans`` ('-' or nothing: stdin), load the models its
    records name and resolve the planner settings, for results at ``target`` (a dataset
    path; with a shard, the part's path). InputError on bad input, nothing written."""
    from doppler_cli.envs.registry import make
    from doppler_cli.runtime import resolve_device

    from .results import ChunkStore
    from .rollout import fingerprint, setup_from_record

    settings.check()
    dev = resolve_device(settings.device).type
    stream = PlanStream(plans)
    first = stream.first
    env = make(first.env)  # an unknown env id -> InputError listing the known ones
    try:
        props = env.region_spec.propositions
        env_spec = env.spec()
        stream.check_first(props)
        setup = setup_from_record(first, models_dir=settings.models_dir, device=dev,
                                  batch=settings.batch, perturb=settings.perturb,
                                  control_noise=settings.control_noise,
                                  episode_limit=env.max_episode_steps)
        check_propositions(props, setup.models)
        records = stream.select(propositions=props, batch=setup.config.batch,
                                shard=settings.shard)
        job = RolloutJob(target=Path(target), settings=settings, stream=stream, env=env,
                         env_spec=env_spec, setup=setup, device=dev, records=records, store=None)
        job.store = ChunkStore(job.target, fingerprint(setup, seed=settings.seed,
                                                       shard=settings.shard,
                                                       extra=job.extra()))
    except BaseException:
        env.close()
        raise
    return job


def rollout_stream(plans: Sequence[str], target: str | os.PathLike[str],
                   settings: RolloutSettings = RolloutSettings(), *,
                   on_result: Callable[[Any, Any], None] | None = None, force: bool = False
                   ) -> tuple[list[Any], list[Any], str]:
    """Roll out the plan stream ``plans`` into the results dataset ``target``; returns the
    results, their plan records and the dataset's content hash."""
    from doppler_cli.artifacts.atomic import refuse_existing
    from doppler_cli.runtime import StopSignals

    from .checks import check_outputs

    with prepare_rollout(plans, target, settings) as job:
        check_outputs([target], job.inputs)
        refuse_existing(target, force)
        job.open_store()
        with StopSignals() as stop:
            results, records = job.run(on_result=on_result or (lambda r, rec: None),
                                       stop=stop)
        return results, records, job.write(results, records, force=force)
