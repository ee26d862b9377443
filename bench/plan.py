"""Planner benchmarks: the latency of one replanning decision and batched evaluation speed.

1. **One decision** (``Method.decide`` for one state, M = 4: sample M options, score them with
   the critic, pick the argmax) on ONE thread, for ``doppler`` (diversity-guided) and
   ``doppler-iid``; median and 90th percentile of repeated calls. Also a batch of 64 states
   (one sampler and one critic call for 64 x M options), the per-step cost of batched
   evaluation.
2. **Every method** of the paper's tables (``--all-methods``): one decision from one state, one
   thread, with models of the small preset's shapes: option methods (M = 4) on the option model
   and critic, the long-horizon baselines on a plan model of horizon 256 (dim 16; the
   regressor dim 8), diffusion-policy on a 16-step policy. An open-loop method decides once per
   episode, so its one decision is its whole planning cost.
3. **Episodes per minute** of batched evaluation in planning mode (no simulator) and rollout
   mode (MuJoCo, tracking controller), 64 episodes of Maze2d-medium training tasks at two batch
   sizes, one thread. With untrained weights (the default) no task is ever decided, so every
   episode runs to the step limit (50 options): the worst case. With ``--models RUN/`` the
   trained models are used and the satisfaction rate is printed too.

Sizes default to the small preset (horizon 32, dim 16, mults 1,2,4, 16 diffusion steps; critic
256-256, R-GCN 32 x 8). Weights do not change the cost of a decision, so 1 uses freshly
initialized models unless ``--models`` is given.

    .venv/bin/python bench/plan.py              # every section, full repeats (minutes)
    .venv/bin/python bench/plan.py --quick      # fewer repeats and episodes
    .venv/bin/python bench/plan.py --models runs/maze2d-medium-small/seed-0
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

from doppler_cli.envs.registry import make  # noqa: E402
from doppler_cli.ltl import read_tasks  # noqa: E402
from doppler_cli.planning.methods import Models, get_method, load_models  # noqa: E402
from doppler_cli.planning.planner import EpisodeSpec, PlannerConfig, run_episodes  # noqa: E402
from doppler_cli.planning.starts import start_state  # noqa: E402

ENV = "maze2d-medium"
TASKS = Path(__file__).resolve().parents[1] / "data" / "tasks" / "maze2d-until-train.txt"


def random_models(horizon: int = 32) -> Models:
    """Freshly initialized small-preset models wrapped as a loaded run folder."""
    from doppler_cli.models.checkpoint import LoadedDiffusion
    from doppler_cli.models.critic import CriticConfig, LoadedCritic, TwinCritic
    from doppler_cli.models.diffusion import DiffusionConfig, build_model
    from doppler_cli.models.normalizer import LimitsNormalizer

    env = make(ENV)
    props = tuple(env.region_spec.propositions)
    env.close()
    torch.manual_seed(0)
    lo = np.array([-1, -1, 0, 0, -5, -5], np.float32)
    hi = np.array([1, 1, 6.5, 6.5, 5, 5], np.float32)
    norm = LimitsNormalizer(lo, hi)
    cfg = DiffusionConfig(obs_dim=4, act_dim=2, horizon=horizon, n_diffusion_steps=16, dim=16,
                          dim_mults=(1, 2, 4))
    model = build_model(cfg, norm).eval()
    critic = TwinCritic(CriticConfig(obs_dim=4, act_dim=2, horizon=horizon, propositions=props),
                        LimitsNormalizer(lo, hi)).eval()
    path = Path("<random>")
    return Models(loaded={
        "diffusion": LoadedDiffusion(model=model, env_id=ENV, env_spec={}, training={},
                                     content_hash=None, path=path),
        "critic": LoadedCritic(critic=critic, env_id=ENV, env_spec={}, training={},
                               content_hash=None, path=path)})


def all_method_models(option: Models, plan_horizon: int = 256) -> Models:
    """``option`` plus freshly initialized plan (H = plan_horizon), regressor and policy
    (H = 16) models of the small preset's shapes."""
    from doppler_cli.models.checkpoint import LoadedDiffusion
    from doppler_cli.models.diffusion import DiffusionConfig, build_model
    from doppler_cli.models.regressor import (
        LoadedRegressor,
        RegressorConfig,
        SatisfactionRegressor,
    )

    base = option["diffusion"]
    norm = base.model.normalizer
    cfg = base.model.config
    props = tuple(option["critic"].critic.config.propositions)
    path = Path("<random>")

    def diffusion(h: int) -> LoadedDiffusion:
        c = DiffusionConfig(obs_dim=cfg.obs_dim, act_dim=cfg.act_dim, horizon=h,
                            n_diffusion_steps=cfg.n_diffusion_steps, dim=16, dim_mults=(1, 2, 4))
        return LoadedDiffusion(model=build_model(c, norm).eval(), env_id=ENV, env_spec={},
                               training={}, content_hash=None, path=path)

    plan = diffusion(plan_horizon)
    reg = SatisfactionRegressor(RegressorConfig(
        obs_dim=cfg.obs_dim, act_dim=cfg.act_dim, horizon=plan_horizon,
        n_diffusion_steps=cfg.n_diffusion_steps, propositions=props, dim=8,
        dim_mults=(1, 2, 4, 8)), norm).eval()
    regressor = LoadedRegressor(model=reg, plan={"content_hash": None,
                                                 "horizon": plan_horizon,
                                                 "n_diffusion_steps": cfg.n_diffusion_steps},
                                env_id=ENV, env_spec={}, training={}, content_hash=None,
                                path=path)
    return Models(loaded={**option.loaded, "plan": plan, "regressor": regressor,
                          "policy": diffusion(16)})


def bench_all_methods(models: Models, repeats: int) -> list[dict[str, Any]]:
    from doppler_cli.ltl import parse
    from doppler_cli.planning.methods import method_names

    phi = parse("~p2 U (p5 & (~p3 U p0))")
    state = np.array([[1.0, 1.0, 0.0, 0.0]])
    rows = []
    for name in method_names():
        method = get_method(name)
        settings = method.settings(4, 0.5)
        gen = torch.Generator().manual_seed(0)

        def call(method=method, settings=settings, gen=gen) -> None:
            method.decide(models, state, [phi], settings, gen)

        slow = name.startswith("ltldog")  # up to 10 guided passes per denoising step
        med, p90 = _time(call, max(3, repeats // 10) if slow else repeats)
        rows.append({"method": name, "open_loop": method.open_loop,
                     "horizon": method.horizon(models), "median_ms": 1e3 * med,
                     "p90_ms": 1e3 * p90})
    return rows


def _time(fn, repeats: int) -> tuple[float, float]:
    fn()  # warm-up (first-call allocations, oneDNN kernel choice)
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return float(np.median(times)), float(np.percentile(times, 90))


def bench_decision(models: Models, repeats: int) -> list[dict[str, Any]]:
    from doppler_cli.ltl import parse

    rows = []
    phi = parse("~p2 U (p5 & (~p3 U p0))")
    gen = torch.Generator().manual_seed(0)
    for name in ("doppler", "doppler-iid"):
        method = get_method(name)
        for n in (1, 64):
            states = np.tile(np.array([[1.0, 1.0, 0.0, 0.0]]), (n, 1))
            settings = method.settings(4, 1.0)

            def call(method=method, states=states, settings=settings, n=n) -> None:
                method.decide(models, states, [phi] * n, settings, gen)

            med, p90 = _time(call, repeats if n == 1 else max(3, repeats // 5))
            rows.append({"method": name, "states": n, "M": 4, "median_ms": 1e3 * med,
                         "p90_ms": 1e3 * p90, "per_state_ms": 1e3 * med / n})
    return rows


def bench_episodes(models: Models, n_episodes: int, batches: list[int]) -> list[dict[str, Any]]:
    env = make(ENV)
    tasks = read_tasks(TASKS, env.region_spec.propositions)
    method = get_method("doppler")
    k = method.horizon(models) - 1
    specs = []
    for j in range(n_episodes):
        task = tasks[j % len(tasks)]
        specs.append(EpisodeSpec(key=f"t:{task.line}#{j}", task=f"t:{task.line}",
                                 formula=task.formula, start=start_state(env, task.formula, j),
                                 seed=0, settings=method.settings(4, 1.0)))
    rows = []
    for mode in ("planning", "rollout"):
        for batch in batches:
            cfg = PlannerConfig(batch=batch).resolve(k, env.max_episode_steps)
            t0 = time.perf_counter()
            results = list(run_episodes(specs, method=method, models=models, config=cfg,
                                        mode=mode, make_env=lambda: make(ENV),
                                        act_dim=env.act_dim))
            dt = time.perf_counter() - t0
            steps = sum(r.steps for r in results)
            rows.append({"mode": mode, "batch": batch, "episodes": len(results),
                         "seconds": dt, "episodes_per_min": 60 * len(results) / dt,
                         "steps_per_s": steps / dt,
                         "decisions": sum(r.replans for r in results),
                         "satisfied": sum(r.verdict == "satisfied" for r in results)})
    env.close()
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--models", default=None, help="run folder with diffusion.pt, critic.pt")
    ap.add_argument("--quick", action="store_true", help="fewer repeats and episodes")
    ap.add_argument("--episodes", type=int, default=None, help="episodes per evaluation run")
    ap.add_argument("--all-methods", action="store_true",
                    help="only the one-decision latency of every registered method")
    args = ap.parse_args()
    torch.set_num_threads(1)
    repeats = 10 if args.quick else 30
    n_eps = args.episodes or (16 if args.quick else 64)
    batches = [16] if args.quick else [16, 64]
    models = load_models(args.models, ("diffusion", "critic"), env_id=ENV) if args.models \
        else random_models()
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    print(f"# bench/plan.py: {platform.machine()}, {os.cpu_count()} CPUs, torch "
          f"{torch.__version__}, 1 thread, load average {load:.1f}, models "
          f"{args.models or 'random (small preset sizes)'}\n")
    if args.all_methods:
        print("| method | open loop | rows planned | median | p90 |")
        print("|---|---|---:|---:|---:|")
        for r in bench_all_methods(all_method_models(models), repeats):
            print(f"| {r['method']} | {'yes' if r['open_loop'] else 'no'} | {r['horizon']} | "
                  f"{r['median_ms']:.1f} ms | {r['p90_ms']:.1f} ms |")
        print(f"\nload average at the end: {os.getloadavg()[0]:.1f}")
        return
    print("| method | states | M | median | p90 | per state |")
    print("|---|---:|---:|---:|---:|---:|")
    for r in bench_decision(models, repeats):
        print(f"| {r['method']} | {r['states']} | {r['M']} | {r['median_ms']:.1f} ms | "
              f"{r['p90_ms']:.1f} ms | {r['per_state_ms']:.2f} ms |")
    print()
    print("| mode | batch | episodes | seconds | episodes/min | env steps/s | decisions | "
          "satisfied |")
    print("|---|---:|---:|---:|---:|---:|---:|---:|")
    for r in bench_episodes(models, n_eps, batches):
        print(f"| {r['mode']} | {r['batch']} | {r['episodes']} | {r['seconds']:.1f} | "
              f"{r['episodes_per_min']:.1f} | {r['steps_per_s']:.0f} | {r['decisions']} | "
              f"{r['satisfied']} |")
    print(f"\nload average at the end: {os.getloadavg()[0]:.1f}")


if __name__ == "__main__":
    main()
