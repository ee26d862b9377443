"""Evaluation speed, old code against new: one decision and episodes per core-second.

The same freshly initialized small-preset models (``bench/plan.py``'s ``random_models``, saved
once and loaded by every run) are evaluated by two source trees in alternating subprocesses:
the base commit (checked out with ``git worktree add --detach``) and this working tree. For
``doppler`` (diversity-guided), ``doppler-iid`` and ``q-guidance``:

* **one decision**: ``Method.decide`` for one state, M = 4, one thread; median CPU time of
  repeated calls, in milliseconds (the median wall time is in the worker's log on stderr);
* **episodes per core-second** in planning mode (no simulator) and rollout mode (MuJoCo,
  tracking controller): Maze2d-medium training tasks, the same episodes and batch for both
  trees, one torch thread; core-seconds are the process's CPU time over the run (less
  sensitive than wall time to other load on a shared machine; wall time is printed too).

Every run also writes a digest of what it computed (the decision's candidates and values;
each episode's states, actions, labels and verdict), and the table says whether old and new
agree bit for bit (``same``). With untrained weights no task is decided, so episodes run to
the step limit: ``--max-options`` caps it (the cost per episode scales with it).

    .venv/bin/python bench/speed.py --base BASE                  # the full run (long)
    .venv/bin/python bench/speed.py --base BASE --quick          # 16 episodes, 3 options
    .venv/bin/python bench/speed.py --base BASE --episodes 64 --max-options 5 --repeats 2
    .venv/bin/python bench/speed.py --new-flag precision=bfloat16 --quick
    .venv/bin/python bench/speed.py --new-flag sampling_steps=8 --quick

(BASE: the commit to compare against, e.g. the one before a speed change.) ``--new-flag
KEY=VALUE`` (repeatable) compares this tree with a method setting (``plan``'s recorded
settings: ``precision=bfloat16`` is ``plan --precision bfloat16``) against this same tree
without it (the base, unless ``--base`` names a commit). A setting that changes floating point
makes ``same`` "no"; the table then gives the largest difference of the one decision's
candidates (data units).
"""

from __future__ import annotations

import argparse
import contextlib
import hashlib
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
METHODS = ("doppler", "doppler-iid", "q-guidance")
MODES = ("planning", "rollout")


# -- the worker: runs inside the tree under test -------------------------------------------------
def _worker(job: dict[str, Any]) -> dict[str, Any]:
    tree = Path(job["tree"]).resolve()
    sys.path.insert(0, str(tree))
    sys.path.insert(0, str(ROOT / "bench"))
    import numpy as np
    import torch

    import doppler_cli

    if not Path(doppler_cli.__file__).resolve().is_relative_to(tree):
        raise SystemExit(f"doppler_cli imported from {doppler_cli.__file__}, not {tree}")
    torch.set_num_threads(1)
    from plan import ENV, TASKS, random_models

    from doppler_cli.planning.methods import get_method

    models = random_models()
    weights = torch.load(job["weights"], weights_only=True)
    models["diffusion"].model.load_state_dict(weights["diffusion"])
    models["critic"].critic.load_state_dict(weights["critic"])
    method = get_method(job["method"])
    settings = {**method.settings(4, 1.0), **job.get("extra", {})}
    if job["kind"] == "decision":
        numerics = contextlib.ExitStack()
        if "precision" in settings:  # what the planner does for a recorded precision
            from doppler_cli.models.sampling import precision

            numerics.enter_context(precision(str(settings["precision"])))
        if "sampling_steps" in settings:  # likewise for recorded sampling steps
            from doppler_cli.models.sampling import sampling_steps

            numerics.enter_context(sampling_steps(int(settings["sampling_steps"])))
        from doppler_cli.ltl import parse

        phi = parse("~p2 U (p5 & (~p3 U p0))")
        state = np.array([[1.0, 1.0, 0.0, 0.0]])
        gen = torch.Generator().manual_seed(0)
        digest = hashlib.sha256()
        with numerics:
            d = method.decide(models, state, [phi], settings, [gen])  # warm-up, the digest
            digest.update(np.ascontiguousarray(d.candidates).tobytes())
            digest.update(np.ascontiguousarray(d.values).tobytes())
            times, walls = [], []
            for _ in range(job["repeats"]):
                t0, w0 = time.process_time(), time.perf_counter()
                method.decide(models, state, [phi], settings, [gen])
                times.append(time.process_time() - t0)
                walls.append(time.perf_counter() - w0)
        return {"ms": 1e3 * statistics.median(times), "wall_ms": 1e3 * statistics.median(walls),
                "digest": digest.hexdigest(),
                "candidates": np.asarray(d.candidates, np.float64).ravel().tolist()}

    from doppler_cli.envs.registry import make
    from doppler_cli.ltl import read_tasks
    from doppler_cli.planning.planner import EpisodeSpec, PlannerConfig, run_episodes
    from doppler_cli.planning.starts import start_state

    env = make(ENV)
    tasks = read_tasks(TASKS, env.region_spec.propositions)
    specs = []
    for j in range(job["episodes"]):
        task = tasks[j % len(tasks)]
        specs.append(EpisodeSpec(key=f"t:{task.line}#{j}", task=f"t:{task.line}",
                                 formula=task.formula, start=start_state(env, task.formula, j),
                                 seed=0, settings=settings))
    k = method.horizon(models) - 1
    cfg = PlannerConfig(batch=job["batch"], max_options=job["max_options"]).resolve(
        k, env.max_episode_steps)
    cpu0, wall0 = time.process_time(), time.perf_counter()
    results = list(run_episodes(specs, method=method, models=models, config=cfg,
                                mode=job["kind"], make_env=lambda: make(ENV),
                                act_dim=env.act_dim))
    cpu, wall = time.process_time() - cpu0, time.perf_counter() - wall0
    env.close()
    digest = hashlib.sha256()
    for r in results:
        for a in (r.obs, r.action, r.labels):
            digest.update(np.ascontiguousarray(a).tobytes())
        digest.update(f"{r.verdict}|{r.verdict_limit}|{r.decision_steps}".encode())
    return {"cpu": cpu, "wall": wall, "episodes": len(results),
            "steps": sum(r.steps for r in results),
            "satisfied": sum(r.verdict == "satisfied" for r in results),
            "digest": digest.hexdigest()}


# -- the driver ------------------------------------------------------------------------------------
def _base_tree(rev: str) -> Path:
    sha = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "--short=12", rev], check=True,
                         capture_output=True, text=True).stdout.strip()
    tree = Path(tempfile.gettempdir()) / f"doppler-speed-{sha}"
    if not (tree / "doppler_cli").is_dir():
        subprocess.run(["git", "-C", str(ROOT), "worktree", "add", "--detach", str(tree), sha],
                       check=True, capture_output=True)
    return tree


def _run(job: dict[str, Any]) -> dict[str, Any]:
    env = {**os.environ, "PYTHONPATH": job["tree"], "OMP_NUM_THREADS": "1",
           "MKL_NUM_THREADS": "1"}
    out = subprocess.run([sys.executable, __file__, "--worker", json.dumps(job)], env=env,
                         capture_output=True, text=True)
    if out.returncode:
        raise SystemExit(f"worker failed ({job['tree']}, {job['kind']} {job['method']}):\n"
                         f"{out.stderr[-3000:]}")
    return json.loads(out.stdout.strip().splitlines()[-1])


def _save_weights(path: Path) -> None:
    sys.path.insert(0, str(ROOT))
    sys.path.insert(0, str(ROOT / "bench"))
    import torch
    from plan import random_models

    models = random_models()
    torch.save({"diffusion": models["diffusion"].model.state_dict(),
                "critic": models["critic"].critic.state_dict()}, path)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--worker", default=None, help=argparse.SUPPRESS)
    ap.add_argument("--base", default=None,
                    help="the old code: a commit (default HEAD; with --new-flag, this tree)")
    ap.add_argument("--new-flag", action="append", default=[], metavar="KEY=VALUE",
                    help="a method setting for the new run only (repeatable), e.g. "
                         "precision=bfloat16")
    ap.add_argument("--methods", default=",".join(METHODS))
    ap.add_argument("--episodes", type=int, default=64)
    ap.add_argument("--batch", type=int, default=64)
    ap.add_argument("--max-options", type=int, default=10,
                    help="options per episode at most (untrained models never decide a task)")
    ap.add_argument("--repeats", type=int, default=2, help="old/new pairs of each episode run")
    ap.add_argument("--decision-repeats", type=int, default=20)
    ap.add_argument("--quick", action="store_true", help="16 episodes, 3 options, 1 pair")
    args = ap.parse_args()
    if args.worker is not None:
        print(json.dumps(_worker(json.loads(args.worker))))
        return
    if args.quick:
        args.episodes, args.max_options, args.repeats = 16, 3, 1
    extra = {}
    for flag in args.new_flag:
        key, sep, value = flag.partition("=")
        if not sep or not key:
            raise SystemExit(f"--new-flag {flag!r}: expected KEY=VALUE")
        try:
            extra[key] = json.loads(value)
        except json.JSONDecodeError:
            extra[key] = value
    if args.base is None and not extra:
        args.base = "HEAD"
    old = str(_base_tree(args.base)) if args.base is not None else str(ROOT)
    new = str(ROOT)
    base_name = args.base if args.base is not None else "this tree"
    new_name = "new" + "".join(f" {k}={v}" for k, v in extra.items())
    with tempfile.TemporaryDirectory() as tmp:
        weights = Path(tmp) / "weights.pt"
        _save_weights(weights)
        rows = []
        for name in args.methods.split(","):
            for kind in ("decision", *MODES):
                job = {"kind": kind, "method": name, "weights": str(weights),
                       "repeats": args.decision_repeats, "episodes": args.episodes,
                       "batch": args.batch, "max_options": args.max_options}
                res: dict[str, list[dict[str, Any]]] = {"old": [], "new": []}
                pairs = args.repeats if kind != "decision" else max(args.repeats, 2)
                for rep in range(pairs):
                    for side in (("old", "new") if rep % 2 == 0 else ("new", "old")):
                        tree = old if side == "old" else new
                        run = {**job, "tree": tree, "extra": extra if side == "new" else {}}
                        res[side].append(_run(run))
                        shown = {k: v for k, v in res[side][-1].items() if k != "candidates"}
                        print(f"  {name} {kind} {side}: {shown}", file=sys.stderr)
                rows.append((name, kind, res["old"], res["new"]))
    load = os.getloadavg()[0]
    print(f"# bench/speed.py: base {base_name}, {new_name}, {args.episodes} episodes, batch "
          f"{args.batch}, at most {args.max_options} options, 1 thread, load average "
          f"{load:.1f}\n")
    print("| method | what | old | new | new/old speed | same |")
    print("|---|---|---:|---:|---:|---|")
    import numpy as np
    for name, kind, o, n in rows:
        same = "yes" if {r["digest"] for r in o} == {r["digest"] for r in n} and len(
            {r["digest"] for r in o}) == 1 else "NO"
        if kind == "decision":
            mo = statistics.median(r["ms"] for r in o)
            mn = statistics.median(r["ms"] for r in n)
            if same != "yes" and "candidates" in o[0] and "candidates" in n[0]:
                gap = np.abs(np.asarray(o[0]["candidates"]) - np.asarray(n[0]["candidates"]))
                same = f"no (candidates: max abs diff {gap.max():.3g})"
            print(f"| {name} | one decision (M = 4), CPU ms | {mo:.1f} | {mn:.1f} | {mo / mn:.2f}x "
                  f"| {same} |")
        else:
            eo = statistics.median(r["episodes"] / r["cpu"] for r in o)
            en = statistics.median(r["episodes"] / r["cpu"] for r in n)
            wo = statistics.median(r["wall"] for r in o)
            wn = statistics.median(r["wall"] for r in n)
            print(f"| {name} | {kind}: episodes per core-second (wall s old / new: "
                  f"{wo:.0f} / {wn:.0f}) | {eo:.3f} | {en:.3f} | {en / eo:.2f}x | {same} |")


if __name__ == "__main__":
    main()
