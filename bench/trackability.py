"""Trackability of the long-horizon plan model (``RUN/plan.pt``): can its unguided plans be
executed? The gate of the open-loop baselines (diffuser, ltldog-s, ltldog-r) before any
guidance is tuned: a plan that runs through a wall or that the controller cannot follow loses
its satisfaction between planning and rollout whatever the guidance does.

For each ``--checkpoint`` (a ``plan.pt`` from ``doppler train-diffusion --horizon H``), one
row:

* **windows seen**: optimizer steps x batch size (the checkpoint's ``training`` record; the
  batch is the global one, over all DDP processes), the x axis of a scaling curve;
  H (rows of a plan) and T (diffusion steps) from its config.
* From ``--plans`` dataset start states (sim states of seeded random rows of ``--dataset``,
  the same rows for every checkpoint), one unguided plan each, sampled and executed open loop
  by the planner itself (``planning.planner.run_episodes`` in rollout mode with the
  ``diffuser`` method: the same sampler seeds, the same ``env.track(obs, next planned obs)``
  per row and the same action clipping as ``doppler rollout``), for the plan's H - 1 steps:

  - **plan wall-free**: the share of plans whose position path, densified 4x between rows so
    it cannot jump a corner, never enters a wall box (wall distance <= 0), as
    ``bench/diffusion.py`` judges options;
  - **track err mean / end**: the distance between the reached and the planned position,
    averaged over the executed steps, and at the last step; means over plans;
  - **executed wall contact**: the share of executed paths whose ball (radius
    ``envs.maze2d.RADIUS``) touches a wall at some step (wall distance of its centre below
    the radius; the simulator keeps the centre out of the walls, so an executed path is never
    "inside" one).

* With ``--data-windows H``, a reference row: the dataset's own H-row windows [action, obs]
  from the same start rows (those whose window stays inside one stretch the plan model's
  training windows may span, never across a reset), executed as plans the same way
  (GivenPlans): the tracking error and wall contact of a plan model that samples exactly the
  data's motion.
* With ``--tasks FILE``: the satisfaction the issue gates on. ``doppler plan`` and ``doppler
  rollout`` as libraries (``plan_stage.plan_tasks``, ``rollout_stage.rollout_stream``) run the
  ``diffuser`` method on the tasks of FILE from ``--starts`` seeded starts each, with a
  temporary run folder holding a link to the checkpoint as its ``plan.pt``: planning
  satisfaction (the plan as sampled), rollout satisfaction (executed in the simulator) and
  their ratio (rollout / planning; the issue's goal is >= 0.8).

Deterministic for a given ``--seed`` (the start rows and every sampler seed derive from it).
Progress on stderr, the markdown table on stdout.

    .venv/bin/python bench/trackability.py --dataset DATA.zarr \\
        --checkpoint A/plan.pt --checkpoint B/plan.pt --plans 100 --data-windows 256
    .venv/bin/python bench/trackability.py --dataset DATA.zarr --checkpoint RUN/plan.pt \\
        --tasks tasks-validation.txt --starts 10
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import os
import sys
import tempfile
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

from doppler_cli.envs.base import Env  # noqa: E402
from doppler_cli.errors import InputError  # noqa: E402
from doppler_cli.ltl import Formula, parse  # noqa: E402
from doppler_cli.planning.methods import Decision, Method, Models, get_method  # noqa: E402

# A formula that never settles (G F p is neither true nor false after any finite prefix), so
# an episode runs to its plan's end: only the trajectory is measured here, not a task.
_OPEN_FORMULA = "G F {prop}"
_KEY = "trackability#{i}"
_DENSIFY = 4  # points per row-to-row segment in the wall check (as bench/diffusion.py)


def _bench_table() -> Any:
    """``bench/diffusion.py``'s markdown table (the bench scripts' format)."""
    path = Path(__file__).resolve().parent / "diffusion.py"
    spec = importlib.util.spec_from_file_location("bench_diffusion", path)
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod._table


def _log(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


# -- definitions ---------------------------------------------------------------------------------
def windows_seen(training: Mapping[str, Any]) -> int:
    """Training windows the model has seen: steps x (global) batch size."""
    try:
        return int(training["steps"]) * int(training["batch_size"])
    except (KeyError, TypeError, ValueError):
        raise InputError("checkpoint's training record has no steps / batch_size") from None


def min_wall_distance(env: Env, pos: np.ndarray) -> np.ndarray:
    """(N, H, 2) position paths -> (N,) the smallest wall distance along each path, the path
    densified :data:`_DENSIFY` x between rows (a segment cannot jump over a corner)."""
    pos = np.asarray(pos, dtype=np.float64)
    a, b = pos[:, :-1], pos[:, 1:]
    frac = np.linspace(0, 1, _DENSIFY + 1)[:-1]
    dense = a[..., None, :] + (b - a)[..., None, :] * frac[:, None]
    dense = np.concatenate([dense.reshape(len(pos), -1, 2), pos[:, -1:]], axis=1)
    return env.wall_distance(dense.reshape(-1, 2)).reshape(dense.shape[:2]).min(axis=1)


def plan_wall_free(env: Env, pos: np.ndarray) -> np.ndarray:
    """(N,) whether each planned position path stays out of every wall box."""
    return min_wall_distance(env, pos) > 0


def executed_wall_contact(env: Env, pos: np.ndarray, radius: float) -> np.ndarray:
    """(N,) whether the ball of ``radius`` touches a wall somewhere on each executed path."""
    return min_wall_distance(env, pos) < radius


def tracking_errors(planned: np.ndarray, reached: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(N, H, 2) planned and reached positions (row 0: the start) -> per path the mean over
    the executed steps 1..H-1 of the distance between them, and that distance at the end."""
    d = np.linalg.norm(np.asarray(reached, np.float64)[:, 1:]
                       - np.asarray(planned, np.float64)[:, 1:], axis=-1)
    return d.mean(axis=1), d[:, -1]


# -- the planner's open loop ---------------------------------------------------------------------
class GivenPlans(Method):
    """Open-loop method that executes fixed plans (N, H, D), one per episode in episode order
    (the planner decides each episode once, at its start): for checking the measurements."""

    name = "given-plans"
    requires = ()
    open_loop = True
    default_m = 1

    def __init__(self, plans: np.ndarray) -> None:
        self.plans = np.asarray(plans, dtype=np.float64)
        self.used = 0

    def horizon(self, models: Models) -> int:
        return int(self.plans.shape[1])

    def decide(self, models: Models, states: np.ndarray, formulas: Sequence[Formula],
               settings: Mapping[str, Any], generator: Any) -> Decision:
        n = len(states)
        if self.used + n > len(self.plans):
            raise ValueError(f"asked for {self.used + n} plans, {len(self.plans)} given")
        plans = self.plans[self.used:self.used + n]
        self.used += n
        return Decision(plans=plans, scores=np.full(n, np.nan))


class _Recording(Method):
    """``inner`` with every plan it decides kept, in decision order."""

    def __init__(self, inner: Method) -> None:
        self.inner = inner
        self.name = inner.name
        self.requires = inner.requires
        self.open_loop = inner.open_loop
        self.execution = inner.execution
        self.plans: list[np.ndarray] = []

    def horizon(self, models: Models) -> int:
        return self.inner.horizon(models)

    def settings(self, m: int, zeta: float) -> dict[str, Any]:
        return self.inner.settings(m, zeta)

    def decide(self, models: Models, states: np.ndarray, formulas: Sequence[Formula],
               settings: Mapping[str, Any], generator: Any) -> Decision:
        decision = self.inner.decide(models, states, formulas, settings, generator)
        self.plans.extend(np.asarray(decision.plans, np.float64))
        return decision


def execute_open_loop(method: Method, models: Models, env_id: str, sim_starts: np.ndarray,
                      *, seed: int, batch: int = 64) -> tuple[np.ndarray, np.ndarray]:
    """One plan per start, decided by ``method`` and executed open loop in the simulator by the
    planner (``run_episodes``, rollout mode) for the plan's H - 1 steps. Returns the plans
    (N, H, D) in data units and the reached obs (N, H, obs_dim), row 0 the start."""
    from doppler_cli.envs.registry import make
    from doppler_cli.planning.planner import EpisodeSpec, PlannerConfig, run_episodes

    env = make(env_id)
    try:
        act_dim, max_steps, option_budget, step_budget = (
            env.act_dim, env.max_episode_steps, env.option_budget, env.step_budget)
        formula = parse(_OPEN_FORMULA.format(prop=env.region_spec.propositions[0]))
    finally:
        env.close()
    recorder = _Recording(method)
    k = recorder.horizon(models) - 1
    config = PlannerConfig(m=1, max_steps=k, batch=batch).resolve(
        k, max_steps, True, option_budget=option_budget, step_budget=step_budget)
    settings = recorder.settings(1, 0.0)
    specs = [EpisodeSpec(key=_KEY.format(i=i), task="trackability", formula=formula,
                         start=np.asarray(s, np.float64), seed=seed, settings=settings)
             for i, s in enumerate(sim_starts)]
    results = list(run_episodes(specs, method=recorder, models=models, config=config,
                                mode="rollout", make_env=lambda: make(env_id), act_dim=act_dim))
    plans = np.stack(recorder.plans)
    for r in results:
        if r.steps != k:
            raise RuntimeError(f"episode {r.spec.key} ran {r.steps} steps, not the plan's {k}")
    return plans, np.stack([r.obs.astype(np.float64) for r in results])


# -- inputs --------------------------------------------------------------------------------------
def dataset_starts(path: str, n: int, seed: int) -> tuple[str, np.ndarray, np.ndarray]:
    """The env id of a collected dataset, ``n`` seeded distinct rows of it (sorted) and their
    sim states."""
    from doppler_cli.artifacts import open_dataset

    with open_dataset(path) as ds:
        if "data/sim_state" not in ds:
            raise InputError("no data/sim_state to start from (a collected dataset has one)",
                             path=path)
        env_id = str(ds.attrs.get("env_id"))
        sim = ds["data/sim_state"]
        total = int(sim.shape[0])
        if not 1 <= n <= total:
            raise InputError(f"--plans {n}: the dataset has {total} rows", path=path)
        rows = np.sort(np.random.default_rng(seed).choice(total, size=n, replace=False))
        starts = np.asarray(sim[:], dtype=np.float64)[rows]
    return env_id, rows, starts


def dataset_windows(path: str, rows: np.ndarray, horizon: int) -> tuple[np.ndarray, np.ndarray]:
    """The dataset's own ``horizon``-row windows [action, obs] from ``rows`` as plans
    (N, H, D), and the kept rows: those whose window ends inside the stretch that holds its
    start, cut where the plan model's training windows are (``TrainingData.window_ends``:
    the continuous stretches of a chained collector, else the episodes), so no window jumps
    across a reset."""
    from doppler_cli.artifacts import open_dataset
    from doppler_cli.learn.data import load_training_data

    data = load_training_data(path)
    ends = data.window_ends(cross_episodes=data.chained)
    with open_dataset(path) as ds:
        obs = np.asarray(ds["data/obs"][:], dtype=np.float64)
        act = np.asarray(ds["data/action"][:], dtype=np.float64)
    rows = np.asarray(rows, dtype=np.int64)
    stop = ends[np.minimum(np.searchsorted(ends, rows, side="right"), len(ends) - 1)]
    kept = rows[rows + horizon <= stop]
    idx = kept[:, None] + np.arange(horizon)
    return np.concatenate([act[idx], obs[idx]], axis=-1), kept


def path_metrics(env_id: str, plans: np.ndarray, reached: np.ndarray, act_dim: int,
                 position_channels: Sequence[int]) -> dict[str, Any]:
    """Wall-free rate, tracking errors and wall contact (module docstring) of plans (N, H, D)
    and the obs (N, H, obs_dim) reached executing them; ``position_channels`` index the
    [action, obs] row."""
    from doppler_cli.envs.registry import make

    planned_pos = plans[..., list(position_channels)]
    reached_pos = reached[..., [c - act_dim for c in position_channels]]
    env = make(env_id)
    try:
        wall_free = plan_wall_free(env, planned_pos)
        contact = executed_wall_contact(env, reached_pos, _ball_radius(env_id))
    finally:
        env.close()
    err_mean, err_end = tracking_errors(planned_pos, reached_pos)
    return {"plans": len(plans), "wall_free": float(wall_free.mean()),
            "track_err_mean": float(err_mean.mean()), "track_err_end": float(err_end.mean()),
            "wall_contact": float(contact.mean())}


def measure(checkpoint: str, env_id: str, sim_starts: np.ndarray, *, seed: int,
            batch: int = 64, method: str = "diffuser") -> dict[str, Any]:
    """The table row of one plan checkpoint (module docstring) for these start states."""
    from doppler_cli.planning.methods import load_models

    with tempfile.TemporaryDirectory(prefix="trackability-") as tmp:
        run = _run_folder(checkpoint, tmp)
        models = load_models(run, ("plan",), env_id=env_id)
    loaded = models["plan"]
    cfg = loaded.model.config
    t0 = time.perf_counter()
    plans, reached = execute_open_loop(get_method(method), models, env_id, sim_starts,
                                       seed=seed, batch=batch)
    training = loaded.training
    return {"checkpoint": checkpoint, "windows_seen": windows_seen(training),
            "steps": int(training["steps"]), "batch": int(training["batch_size"]),
            "H": int(cfg.horizon), "T": int(cfg.n_diffusion_steps),
            **path_metrics(env_id, plans, reached, cfg.act_dim, cfg.position_channels),
            "seconds": time.perf_counter() - t0}


def measure_data_windows(dataset: str, env_id: str, rows: np.ndarray, sim_starts: np.ndarray,
                         horizon: int, *, seed: int, batch: int = 64) -> dict[str, Any]:
    """The reference row: the dataset's own windows of ``horizon`` rows from the same start
    rows (``sim_starts`` their sim states), executed as plans the same way: what a plan model
    that samples the data's own motion would score (Maze2d: positions are obs dims 0, 1)."""
    t0 = time.perf_counter()
    plans, kept = dataset_windows(dataset, rows, horizon)
    if not len(kept):
        raise InputError(f"--data-windows {horizon}: no start row's window fits in its "
                         "stretch of the data", path=dataset)
    sims = np.asarray(sim_starts)[np.isin(rows, kept)]
    act_dim = plans.shape[-1] - sims.shape[-1]
    plans, reached = execute_open_loop(GivenPlans(plans), Models(loaded={}), env_id, sims,
                                       seed=seed, batch=batch)
    return {"checkpoint": f"dataset windows ({horizon} rows)", "H": horizon,
            **path_metrics(env_id, plans, reached, act_dim, (act_dim, act_dim + 1)),
            "seconds": time.perf_counter() - t0}


def _ball_radius(env_id: str) -> float:
    from doppler_cli.envs.maze2d import RADIUS

    if not env_id.startswith("maze2d"):
        raise InputError(f"env '{env_id}': the wall checks are Maze2d's")
    return RADIUS


def _run_folder(checkpoint: str, tmp: str) -> str:
    """A run folder in ``tmp`` whose ``plan.pt`` links to ``checkpoint``."""
    src = Path(checkpoint).resolve()
    if not src.is_file():
        raise InputError("no such checkpoint", path=checkpoint)
    run = Path(tmp) / "run"
    run.mkdir(exist_ok=True)
    link = run / "plan.pt"
    if link.is_symlink() or link.exists():
        link.unlink()
    link.symlink_to(src)
    return str(run)


def satisfaction(checkpoint: str, env_id: str, tasks: str, *, starts: int, seed: int,
                 batch: int = 64, open_loop_steps: str = "plan") -> dict[str, Any]:
    """Planning and rollout satisfaction of the unguided ``diffuser`` on ``tasks`` (what
    ``doppler plan`` then ``doppler rollout`` report) and rollout / planning."""
    from doppler_cli.planning.plan_stage import PlanSettings, plan_tasks
    from doppler_cli.planning.rollout_stage import RolloutSettings, rollout_stream

    with tempfile.TemporaryDirectory(prefix="trackability-") as tmp:
        run = _run_folder(checkpoint, tmp)
        settings = PlanSettings(method="diffuser", starts=starts, seed=seed, batch=batch,
                                open_loop_steps=open_loop_steps)
        records = list(plan_tasks([tasks], env_id, run, settings))
        plans = Path(tmp) / "plans.jsonl"
        plans.write_text("".join(json.dumps(r) + "\n" for r in records), encoding="utf-8")
        results, _, _ = rollout_stream([str(plans)], Path(tmp) / "results.zarr",
                                       RolloutSettings(models_dir=run, batch=batch))
    plan_sat = float(np.mean([r["verdict"] == "satisfied" for r in records]))
    roll_sat = float(np.mean([r.verdict == "satisfied" for r in results]))
    return {"episodes": len(records), "plan_sat": plan_sat, "roll_sat": roll_sat,
            "ratio": roll_sat / plan_sat if plan_sat > 0 else float("nan")}


COLUMNS = [("checkpoint", "checkpoint", ""), ("windows seen", "windows_seen", ",d"),
           ("steps", "steps", ",d"), ("batch", "batch", ""), ("H", "H", ""), ("T", "T", ""),
           ("plans", "plans", ""), ("plan wall-free", "wall_free", ".1%"),
           ("track err mean", "track_err_mean", ".3f"),
           ("track err end", "track_err_end", ".3f"),
           ("executed wall contact", "wall_contact", ".1%")]
SAT_COLUMNS = [("episodes", "episodes", ""), ("planning sat", "plan_sat", ".1%"),
               ("rollout sat", "roll_sat", ".1%"), ("rollout / planning", "ratio", ".2f")]


def table(rows: Sequence[Mapping[str, Any]]) -> str:
    """The markdown table of measured rows (satisfaction columns when a row has them; a
    value a row lacks, e.g. the dataset windows' training, is left blank)."""
    cols = COLUMNS + (SAT_COLUMNS if any("plan_sat" in r for r in rows) else [])
    shown = [{k: format(r[k], f) if k in r else "" for _, k, f in cols} for r in rows]
    return _bench_table()(shown, [(h, k, "") for h, k, _ in cols])


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--dataset", required=True,
                    help="collected, labelled Maze2d dataset (its rows' sim states are the "
                         "starts)")
    ap.add_argument("--checkpoint", action="append", required=True,
                    help="a plan model (plan.pt); repeat for a scaling curve, one row each")
    ap.add_argument("--plans", type=int, default=100, help="unguided plans per checkpoint")
    ap.add_argument("--seed", type=int, default=0, help="start rows and sampler seeds")
    ap.add_argument("--threads", type=int, default=1, help="torch threads")
    ap.add_argument("--batch", type=int, default=64, help="episodes advanced together")
    ap.add_argument("--data-windows", type=int, metavar="H",
                    help="also a reference row: the dataset's own H-row windows from the same "
                         "starts, executed as plans")
    ap.add_argument("--tasks", help="task file: also planning / rollout satisfaction")
    ap.add_argument("--starts", type=int, default=10, help="seeded starts per task (--tasks)")
    ap.add_argument("--open-loop-steps", choices=("plan", "limit"), default="plan",
                    help="execution of the satisfaction rollouts (plan --open-loop-steps)")
    args = ap.parse_args(argv)
    torch.set_num_threads(args.threads)
    try:
        env_id, start_rows, starts = dataset_starts(args.dataset, args.plans, args.seed)
        _ball_radius(env_id)
        if args.data_windows is not None and args.data_windows < 2:
            raise InputError(f"--data-windows must be >= 2 rows, got {args.data_windows}")
        rows = []
        for ck in args.checkpoint:
            _log(f"{ck}: {args.plans} plans ...")
            row = measure(ck, env_id, starts, seed=args.seed, batch=args.batch)
            _log(f"  {row['seconds']:.1f} s: wall-free {row['wall_free']:.1%}, track err "
                 f"{row['track_err_mean']:.3f} (end {row['track_err_end']:.3f})")
            if args.tasks:
                _log(f"  {args.tasks}: diffuser plan + rollout, {args.starts} starts ...")
                row.update(satisfaction(ck, env_id, args.tasks, starts=args.starts,
                                        seed=args.seed, batch=args.batch,
                                        open_loop_steps=args.open_loop_steps))
            rows.append(row)
        if args.data_windows:
            _log(f"dataset windows of {args.data_windows} rows ...")
            rows.append(measure_data_windows(args.dataset, env_id, start_rows, starts,
                                             args.data_windows, seed=args.seed,
                                             batch=args.batch))
    except InputError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(f"dataset {args.dataset} ({env_id}), {args.plans} plans from seeded dataset rows, "
          f"seed {args.seed}\n")
    print(table(rows))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
