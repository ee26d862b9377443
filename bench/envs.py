"""Simulation throughput of every domain on one CPU core.

For each env: the raw physics rate of the same model (MuJoCo ``mj_step`` for maze2d and the
quadruped, pymunk ``space.step`` for PushT), the ``env.step`` rate under random actions, and
``collect(...)`` (the scripted collector, stacking included) in steps per second. Also the
time to collect 1,000,000 maze2d-medium steps (DESIGN §5.1's goal: under 3 minutes on one
core): measured with ``--full``, otherwise estimated from a 100,000-step run and marked so.

The process pins itself to CPU 0 (``os.sched_setaffinity``, what ``taskset -c 0`` does) and
caps BLAS/OpenMP threads at 1 before numpy loads; torch is never imported (checked).

    .venv/bin/python bench/envs.py --quick          # a markdown table, from small runs
    .venv/bin/python bench/envs.py --json --full    # JSON, with the real 1M-step run
"""

from __future__ import annotations

import os

# Before numpy is imported: one thread everywhere, so the numbers are single-core numbers.
for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import importlib  # noqa: E402
import json  # noqa: E402
import platform  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from typing import Any  # noqa: E402

import numpy as np  # noqa: E402

MAZE_GOAL_S = 180.0  # DESIGN §5.1: 1M maze2d-medium steps in under 3 minutes on one core
FULL_STEPS = 1_000_000
ESTIMATE_STEPS = 100_000

# env id -> (physics label, sizes (physics steps, env steps, collect steps) for quick / normal)
DOMAINS: dict[str, dict[str, Any]] = {
    "maze2d-medium": {"physics": "mujoco mj_step", "quick": (50_000, 20_000, 20_000),
                      "normal": (500_000, 100_000, 100_000)},
    "maze2d-large": {"physics": "mujoco mj_step", "quick": (50_000, 20_000, 20_000),
                     "normal": (500_000, 100_000, 100_000)},
    "pusht": {"physics": "pymunk space.step", "quick": (20_000, 1_000, 2_000),
              "normal": (100_000, 10_000, 10_000)},
    "quadruped-lab": {"physics": "mujoco mj_step", "quick": (10_000, 1_000, 2_000),
                      "normal": (50_000, 10_000, 10_000)},
    "quadruped-office": {"physics": "mujoco mj_step", "quick": (10_000, 1_000, 2_000),
                         "normal": (50_000, 10_000, 10_000)},
}


def pin_to_one_core() -> str:
    """Pin this process to CPU 0; returns a note of what was done."""
    if hasattr(os, "sched_setaffinity"):
        try:
            os.sched_setaffinity(0, {0})
            return "pinned to CPU 0 (sched_setaffinity)"
        except OSError as exc:
            return f"not pinned ({exc})"
    return "not pinned (no sched_setaffinity on this OS; run under taskset -c 0)"


def cpu_name() -> str:
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def available(env_id: str) -> bool:
    """Whether the env's module imports (quadruped is optional)."""
    from doppler_cli.envs.registry import _ENVS

    try:
        importlib.import_module(_ENVS[env_id][0])
    except Exception:  # noqa: BLE001 - any import failure means "skip this domain"
        return False
    return True


def rate(n: int, seconds: float) -> float:
    return n / seconds if seconds > 0 else float("inf")


def physics_rate(env: Any, env_id: str, n: int) -> tuple[float, int]:
    """(raw physics steps/s, physics steps per env.step) for the env's own model."""
    env.reset(seed=0)
    if env_id == "pusht":
        from doppler_cli.envs import pusht

        space, agent = env._space, env._agent
        dt = 1.0 / pusht.SIM_HZ
        # The agent 60 px from the block's centre of gravity, heading into it at 100 px/s.
        start = env.get_sim_state()
        cog = np.asarray(env._block.local_to_world(env._block.center_of_gravity))
        away = start[0:2] - cog
        away /= max(1e-9, float(np.linalg.norm(away)))
        start[0:2], start[2:4] = cog + 60.0 * away, 0.0
        velocity = tuple(-100.0 * away)
        # Runs of 100 substeps with the agent driven into the block, so the steps do contact
        # work as they do inside env.step; only space.step is timed.
        spent, done = 0.0, 0
        while done < n:
            env.set_sim_state(start)
            agent.velocity = velocity
            k = min(100, n - done)
            t0 = time.perf_counter()
            for _ in range(k):
                space.step(dt)
            spent += time.perf_counter() - t0
            done += k
        return rate(n, spent), pusht.SIM_HZ // pusht.CONTROL_HZ
    mujoco = env._mj
    model, data = env.model, env.data
    if env_id.startswith("maze2d"):
        data.ctrl[:] = (0.3, 0.2)  # a steady push: the point moves and meets walls
    step = mujoco.mj_step
    t0 = time.perf_counter()
    for _ in range(n):
        step(model, data)
    per_env_step = 1
    if env_id.startswith("quadruped"):
        per_env_step = int(importlib.import_module("doppler_cli.envs.quadruped").SUBSTEPS)
    return rate(n, time.perf_counter() - t0), per_env_step


def env_step_rate(env: Any, n: int) -> float:
    """env.step under uniform random actions, with resets at episode ends (included)."""
    rng = np.random.default_rng(0)
    lo = np.asarray(env.action_low, dtype=np.float64)
    hi = np.asarray(env.action_high, dtype=np.float64)
    actions = rng.uniform(lo, hi, size=(n, len(lo)))
    env.reset(seed=0)
    t0 = time.perf_counter()
    for a in actions:
        _, _, terminated, truncated, _ = env.step(a)
        if terminated or truncated:
            env.reset()
    return rate(n, time.perf_counter() - t0)


def collect_rate(env_id: str, n: int) -> tuple[float, float]:
    """(steps/s, seconds) of collect(env_id, steps=n)."""
    from doppler_cli.envs.collect import collect

    t0 = time.perf_counter()
    out = collect(env_id, steps=n, seed=0)
    seconds = time.perf_counter() - t0
    assert len(out.arrays["data/obs"]) == n
    return rate(n, seconds), seconds


def bench_env(env_id: str, sizes: tuple[int, int, int]) -> dict[str, Any]:
    from doppler_cli.envs.registry import make

    n_phys, n_env, n_collect = sizes
    env = make(env_id)
    try:
        collect_rate(env_id, min(200, n_collect))  # warm-up: imports, caches, first model
        phys, per = physics_rate(env, env_id, n_phys)
        env = make(env_id)  # a fresh env: the raw loop left its state wherever it got to
        step = env_step_rate(env, n_env)
    finally:
        env.close()
    coll, _ = collect_rate(env_id, n_collect)
    return {
        "env": env_id, "physics": DOMAINS[env_id]["physics"], "physics_steps_per_s": phys,
        "physics_steps_per_env_step": per, "env_steps_per_s": step,
        "collect_steps_per_s": coll, "sizes": {"physics": n_phys, "env_step": n_env,
                                               "collect": n_collect},
    }


def maze_million(full: bool) -> dict[str, Any]:
    """Time (or estimate) collecting 1M maze2d-medium steps."""
    steps = FULL_STEPS if full else ESTIMATE_STEPS
    steps_per_s, seconds = collect_rate("maze2d-medium", steps)
    total = seconds * FULL_STEPS / steps
    return {"steps_run": steps, "seconds_run": seconds, "seconds_for_1m": total,
            "estimated": not full, "goal_s": MAZE_GOAL_S, "meets_goal": total < MAZE_GOAL_S,
            "steps_per_s": steps_per_s}


def fmt(x: float) -> str:
    return f"{x:,.0f}"


def markdown(report: dict[str, Any]) -> str:
    lines = [
        f"CPU: {report['cpu']}; {report['pinning']}; Python {report['python']}, "
        f"mujoco {report['versions'].get('mujoco')}, pymunk {report['versions'].get('pymunk')}; "
        f"torch imported: {report['torch_imported']}",
        "",
        "| env | physics | raw physics steps/s | physics steps per env step | env.step steps/s "
        "| collect() steps/s |",
        "|---|---|---:|---:|---:|---:|",
    ]
    for r in report["envs"]:
        lines.append(f"| {r['env']} | {r['physics']} | {fmt(r['physics_steps_per_s'])} | "
                     f"{r['physics_steps_per_env_step']} | {fmt(r['env_steps_per_s'])} | "
                     f"{fmt(r['collect_steps_per_s'])} |")
    for env_id in report["skipped"]:
        lines.append(f"| {env_id} | (module does not import: skipped) | | | | |")
    m = report["maze2d_medium_1m"]
    how = (f"estimated x{FULL_STEPS // m['steps_run']} from a {m['steps_run']:,}-step run "
           f"({m['seconds_run']:.1f} s)" if m["estimated"] else "measured (--full)")
    verdict = "meets" if m["meets_goal"] else "MISSES"
    lines += ["", f"Collecting 1,000,000 maze2d-medium steps on one core: "
                  f"{m['seconds_for_1m']:.0f} s, {how}; {verdict} the {m['goal_s']:.0f} s goal."]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="small sizes (seconds per env)")
    ap.add_argument("--full", action="store_true",
                    help="really collect 1M maze2d-medium steps (else estimate from 100k)")
    ap.add_argument("--json", action="store_true", help="print JSON instead of markdown")
    ap.add_argument("--envs", nargs="*", default=list(DOMAINS), metavar="ID",
                    help="env ids to measure (default: all that import)")
    ap.add_argument("--no-pin", action="store_true", help="do not pin to CPU 0")
    args = ap.parse_args(argv)

    pinning = "not pinned (--no-pin)" if args.no_pin else pin_to_one_core()
    unknown = [e for e in args.envs if e not in DOMAINS]
    if unknown:
        ap.error(f"unknown env ids {unknown} (known: {', '.join(DOMAINS)})")
    ids = [e for e in args.envs if available(e)]
    results = []
    for env_id in ids:
        print(f"bench: {env_id} ...", file=sys.stderr, flush=True)
        results.append(bench_env(env_id, DOMAINS[env_id]["quick" if args.quick else "normal"]))
    print("bench: maze2d-medium 1M-step collection ...", file=sys.stderr, flush=True)
    million = maze_million(args.full)
    versions = {}
    for mod in ("mujoco", "pymunk", "numpy"):
        m = sys.modules.get(mod)
        versions[mod] = getattr(m, "__version__", None) or getattr(m, "version", None)
    report = {
        "cpu": cpu_name(), "pinning": pinning, "python": platform.python_version(),
        "versions": versions, "torch_imported": "torch" in sys.modules,
        "mode": "quick" if args.quick else "normal", "envs": results,
        "skipped": [e for e in args.envs if e not in ids], "maze2d_medium_1m": million,
    }
    print(json.dumps(report, indent=2) if args.json else markdown(report))
    return 0


if __name__ == "__main__":
    sys.exit(main())
