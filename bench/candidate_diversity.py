"""How diverse are the option model's M candidates from one decision state, against the data's?

Table IV's question: Algorithm 1 over M i.i.d. options (``plan --method doppler-iid``) can
fall under diversity-guided options on the same models for two reasons, the critic or the
candidates; M unguided samples from one state may all head the same way. This bench measures
the candidates' spread directly on Maze2d, against the data's own windows from that state.

Decision states: ``--states N`` of the states a planner actually decided at, read from a plan
file (``--plans``, ``doppler plan``'s JSONL: each record's ``states`` at its
``decision_steps``), stratified: N // 2 episodes' first decisions (a seeded start, at rest) and
the rest from the later decisions (the ball moving), drawn with ``--seed``.

Candidate sets, M per state (``--m``), one row each of ``--variant`` (repeatable):

* ``iid``: the planner's i.i.d. options (``sample_iid``); ``diverse``: the diversity-guided
  ones at ``--zeta`` (``sample_diverse``, the planner's ``doppler``);
* the variants add ``:KEY=VALUE`` (e.g. ``iid:temp=1.5``, ``iid:inpaint=position``):
  ``temp=X`` multiplies the noise std of every reverse step by X (the initial noise x_T is
  unchanged); ``inpaint=position`` writes only the start position into step 0 of the
  trajectory instead of the model's own inpainting (a model trained with ``inpaint="obs"``
  fixes the start velocity too, and has never seen a noisy start velocity, so for such a model
  this is off its training distribution). Both are set on the loaded model instance for the
  variant and restored after it; the library is unchanged.

Every variant draws state j's noise from one torch generator seeded by (``--seed``, j), the
same for every variant (common random numbers: variants differ by what they change, not by the
draw).

Data sets (with ``--dataset``, the option model's own training data): for each state, M
windows of the model's H rows, inside one episode (the option model's training windows, cut at
episode ends), whose start position lies within ``--radius`` of the state's, drawn at random
and at least H rows apart (so not M overlapping windows of one pass); ``data-pos`` matches the
position only, ``data-pos-vel`` also the start velocity within ``--vel-tol`` (Euclidean). A
state with fewer than M such windows has no data set (the count is reported).

Per set of M paths (obs rows; positions ``[x, y]``, taken relative to their own start where
said), the metrics:

* ``cos_rel``: mean pairwise cosine similarity of the L2-normalised flattened positions of
  rows 1..H-1 relative to row 0 (the diversity guide's features, ``logdet_diversity``);
  ``cos_abs``: the same of the absolute positions of rows 0..H-1 (DPP features without the
  shift);
* ``end_dist``: mean pairwise distance between the endpoints' displacements (end - start);
* ``cells``: the number of distinct maze cells the M endpoints lie in (cell i spans
  [i - 0.7, i + 0.3) in obs coordinates, per axis: the env's wall cells' convention);
* ``headings``: the number of distinct heading sectors of the displacements (8 sectors of
  45 degrees, plus one "still" class below ``STILL`` displacement);
* ``together``: whether all M endpoint displacements lie within ``--together`` of each other
  (the largest pairwise distance below it);
* ``disp``: mean length of the displacement (how far the options go);
* ``vel_gap``: mean over the M paths of | v_0 - v |, the path's start velocity (its row 0's
  velocity channels) against the decision state's: 0 where the start velocity is inpainted;
  what position-only inpainting or a position-matched data window leaves free;
* ``step``: mean length of a row-to-row position step (the data's rows move by the ball's
  speed times the control step; a path jittering from row to row has longer steps);
* ``wall_free``: the share of the M paths whose positions, densified ``DENSIFY`` x between
  rows, never enter a wall (``env.wall_distance`` > 0), as ``bench/trackability.py`` judges
  plans.

Each row reports the mean and median over its sets (``together`` as a share), for all states
and for the start / later strata. Deterministic for a given ``--seed``; JSON on stdout,
progress on stderr.

    nice -n 15 .venv/bin/python bench/candidate_diversity.py \\
        --diffusion runs/tables/maze2d-medium-small/seed-0/diffusion.pt \\
        --plans runs/tables/maze2d-medium-small/seed-0/plans-doppler-iid-val.jsonl \\
        --dataset runs/tables/maze2d-medium-small/data.zarr --states 200 \\
        --variant iid --variant diverse --variant iid:temp=1.5 --threads 1
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import sys
import time
from collections.abc import Iterator, Mapping, Sequence
from typing import Any

import numpy as np
import torch

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

from doppler_cli.errors import InputError  # noqa: E402

CELL_SHIFT = 0.7  # obs x in [i - 0.7, i + 0.3) lies in cell i (wall cell centres at i - 0.2)
STILL = 0.1  # a displacement shorter than this has no heading
N_SECTORS = 8
_NORM_FLOOR = 1e-3  # as the diversity guide's
DENSIFY = 4  # points per row-to-row segment in the wall check (as bench/trackability.py)
_METRICS = ("cos_rel", "cos_abs", "end_dist", "cells", "headings", "together", "disp",
            "vel_gap", "step", "wall_free")
_GEN_TAG = 0x4356


def _log(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


# -- metrics of one set of M position paths (M, H, 2) -------------------------------------------
def _pairs(m: int) -> tuple[np.ndarray, np.ndarray]:
    return np.triu_indices(m, k=1)


def mean_pairwise_cosine(pos: np.ndarray, relative: bool = True) -> float:
    """Mean over pairs of the cosine of the flattened position paths (M, H, 2): rows 1..H-1
    minus row 0 when ``relative``, else rows 0..H-1 as they are."""
    pos = np.asarray(pos, dtype=np.float64)
    feats = (pos[:, 1:] - pos[:, :1]) if relative else pos
    feats = feats.reshape(len(pos), -1)
    unit = feats / np.maximum(np.linalg.norm(feats, axis=1, keepdims=True), _NORM_FLOOR)
    i, j = _pairs(len(pos))
    return float(np.mean(np.sum(unit[i] * unit[j], axis=1)))


def displacements(pos: np.ndarray) -> np.ndarray:
    """(M, H, 2) -> (M, 2): end minus start of each path."""
    pos = np.asarray(pos, dtype=np.float64)
    return pos[:, -1] - pos[:, 0]


def pairwise_distances(points: np.ndarray) -> np.ndarray:
    """(M, 2) -> the M(M-1)/2 distances between distinct points."""
    points = np.asarray(points, dtype=np.float64)
    i, j = _pairs(len(points))
    return np.linalg.norm(points[i] - points[j], axis=1)


def end_cells(pos: np.ndarray) -> int:
    """Distinct maze cells of the paths' endpoints (``CELL_SHIFT``'s convention)."""
    cells = np.floor(np.asarray(pos, dtype=np.float64)[:, -1] + CELL_SHIFT).astype(np.int64)
    return len({tuple(c) for c in cells})


def heading_classes(disp: np.ndarray) -> np.ndarray:
    """(M, 2) displacements -> sector 0..7 of their angle (sector k covers
    [k*45 - 22.5, k*45 + 22.5) degrees from +x), or -1 below ``STILL``."""
    disp = np.asarray(disp, dtype=np.float64)
    ang = np.arctan2(disp[:, 1], disp[:, 0])
    width = 2 * np.pi / N_SECTORS
    sector = np.floor((ang + width / 2) / width).astype(np.int64) % N_SECTORS
    return np.where(np.linalg.norm(disp, axis=1) < STILL, -1, sector)


def step_length(pos: np.ndarray) -> float:
    """Mean over paths (M, H, 2) and rows of | p_{k+1} - p_k |."""
    pos = np.asarray(pos, dtype=np.float64)
    return float(np.linalg.norm(np.diff(pos, axis=1), axis=-1).mean())


def wall_free(env: Any, pos: np.ndarray) -> np.ndarray:
    """(M,) whether each path (M, H, 2), densified ``DENSIFY`` x, stays out of every wall."""
    pos = np.asarray(pos, dtype=np.float64)
    a, b = pos[:, :-1], pos[:, 1:]
    frac = np.linspace(0, 1, DENSIFY + 1)[:-1]
    dense = a[..., None, :] + (b - a)[..., None, :] * frac[:, None]
    dense = np.concatenate([dense.reshape(len(pos), -1, 2), pos[:, -1:]], axis=1)
    dist = env.wall_distance(dense.reshape(-1, 2)).reshape(dense.shape[:2])
    return dist.min(axis=1) > 0


def set_metrics(paths: np.ndarray, together: float, *, pos_dims: Sequence[int] = (0, 1),
                vel_dims: Sequence[int] = (2, 3), velocity: np.ndarray | None = None,
                env: Any = None) -> dict[str, float]:
    """The metrics (module docstring) of one set of M >= 2 obs paths (M, H, obs_dim):
    ``vel_gap`` with the state's ``velocity``, ``wall_free`` with ``env``."""
    paths = np.asarray(paths, dtype=np.float64)
    pos = paths[..., list(pos_dims)]
    disp = displacements(pos)
    dist = pairwise_distances(disp)
    extra: dict[str, float] = {"step": step_length(pos)}
    if velocity is not None:
        v0 = paths[:, 0, list(vel_dims)]
        extra["vel_gap"] = float(np.linalg.norm(v0 - np.asarray(velocity, np.float64),
                                                axis=1).mean())
    if env is not None:
        extra["wall_free"] = float(wall_free(env, pos).mean())
    return {**extra,
        "cos_rel": mean_pairwise_cosine(pos, relative=True),
        "cos_abs": mean_pairwise_cosine(pos, relative=False),
        "end_dist": float(dist.mean()),
        "cells": float(end_cells(pos)),
        "headings": float(len(set(heading_classes(disp).tolist()))),
        "together": float(dist.max() < together),
        "disp": float(np.linalg.norm(disp, axis=1).mean()),
    }


def summarize(rows: Sequence[Mapping[str, float]]) -> dict[str, Any]:
    """Mean and median of each metric over sets (``together``'s mean is the share)."""
    out: dict[str, Any] = {"n_sets": len(rows)}
    for k in _METRICS:
        v = np.array([r[k] for r in rows if k in r], dtype=np.float64)
        if len(v):
            out[k] = {"mean": float(v.mean()), "median": float(np.median(v))}
    return out


# -- decision states ------------------------------------------------------------------------------
def decision_states(path: str, n: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """``n`` decision states (obs rows) of a plan file and whether each is an episode's first
    decision: n // 2 first decisions of distinct episodes, the rest from later decisions,
    seeded; first decisions first."""
    firsts: list[np.ndarray] = []
    later: list[np.ndarray] = []
    try:
        with open(path, encoding="utf-8") as fh:
            for lineno, line in enumerate(fh, 1):
                if not line.strip():
                    continue
                rec = json.loads(line)
                if "states" not in rec:
                    continue  # the provenance header
                states = np.asarray(rec["states"], dtype=np.float64)
                steps = [int(s) for s in rec.get("decision_steps", [0]) if int(s) < len(states)]
                if not steps or steps[0] != 0:
                    raise InputError(f"line {lineno}: decision_steps must start at 0", path=path)
                firsts.append(states[0])
                later.extend(states[s] for s in steps[1:])
    except (OSError, json.JSONDecodeError) as e:
        raise InputError(f"cannot read a plan file: {e}", path=path) from None
    n_first = n // 2
    if len(firsts) < n_first or len(later) < n - n_first:
        raise InputError(f"--states {n}: the plan file has {len(firsts)} episodes and "
                         f"{len(later)} later decisions", path=path)
    rng = np.random.default_rng([int(seed), 1])
    a = np.sort(rng.choice(len(firsts), size=n_first, replace=False))
    b = np.sort(rng.choice(len(later), size=n - n_first, replace=False))
    states = np.stack([firsts[i] for i in a] + [later[i] for i in b])
    return states, np.arange(n) < n_first


# -- the model's candidates ---------------------------------------------------------------------
def parse_variant(spec: str) -> tuple[str, dict[str, Any]]:
    """``iid`` / ``diverse``, optionally ``:temp=X`` and ``:inpaint=position|obs``."""
    name, *opts = spec.split(":")
    if name not in ("iid", "diverse"):
        raise InputError(f"--variant {spec!r}: the sampler is 'iid' or 'diverse'")
    out: dict[str, Any] = {}
    for opt in opts:
        key, _, value = opt.partition("=")
        try:
            if key == "temp":
                out["temp"] = float(value)
                if not out["temp"] > 0:
                    raise ValueError
            elif key == "inpaint" and value in ("position", "obs"):
                out["inpaint"] = value
            else:
                raise ValueError
        except ValueError:
            raise InputError(f"--variant {spec!r}: bad option {opt!r} (temp=X > 0, "
                             "inpaint=position|obs)") from None
    return name, out


@contextlib.contextmanager
def variant_model(model: Any, temp: float = 1.0, inpaint: str | None = None) -> Iterator[Any]:
    """``model`` with its reverse steps' noise std scaled by ``temp`` and its start inpainting
    set to ``inpaint``'s channels of step 0 (None: its own), restored after the block."""
    std, mask = model.std, model.mask
    try:
        model.std = [float(s) * temp for s in std]
        if inpaint is not None:
            cfg = model.config
            chans = (cfg.position_channels if inpaint == "position"
                     else tuple(range(cfg.act_dim, cfg.transition_dim)))
            new = torch.zeros_like(mask)
            new[0, list(chans), 0] = True
            model.mask = new
        yield model
    finally:
        model.std, model.mask = std, mask


def generators(seed: int, n: int) -> list[torch.Generator]:
    """One generator per state j, seeded by (seed, j): the same for every variant."""
    gens = []
    for j in range(n):
        s = np.random.SeedSequence([_GEN_TAG, int(seed), j]).generate_state(1, np.uint64)[0]
        gens.append(torch.Generator().manual_seed(int(s >> np.uint64(1))))
    return gens


def candidates(model: Any, states: np.ndarray, spec: str, *, m: int, zeta: float,
               seed: int) -> np.ndarray:
    """(N, M, H, D) options of variant ``spec`` from the obs rows ``states`` (data units)."""
    from doppler_cli.models.sampling import sample_diverse, sample_iid

    name, opts = parse_variant(spec)
    start = torch.as_tensor(np.asarray(states, dtype=np.float32))
    gens = generators(seed, len(states))
    with variant_model(model, opts.get("temp", 1.0), opts.get("inpaint")):
        if name == "iid":
            out = sample_iid(model, start, m=m, generator=gens)
        else:
            out = sample_diverse(model, start, m=m, zeta=zeta, generator=gens)
    return out.detach().numpy().astype(np.float64)


# -- the data's windows ----------------------------------------------------------------------------
def spaced_pick(rows: np.ndarray, m: int, gap: int, rng: np.random.Generator) -> np.ndarray:
    """Up to ``m`` of ``rows`` in a random order, each at least ``gap`` from those taken."""
    taken: list[int] = []
    for r in rng.permutation(rows):
        if all(abs(int(r) - t) >= gap for t in taken):
            taken.append(int(r))
            if len(taken) == m:
                break
    return np.asarray(taken, dtype=np.int64)


def data_sets(obs: np.ndarray, starts: np.ndarray, states: np.ndarray, *, horizon: int, m: int,
              radius: float, vel_tol: float | None, pos_dims: Sequence[int],
              vel_dims: Sequence[int], seed: int) -> list[np.ndarray | None]:
    """Per state, the obs paths (M, H, obs_dim) of M data windows (module docstring) from the
    valid window starts ``starts``, or None where fewer than M qualify."""
    pos_dims, vel_dims = list(pos_dims), list(vel_dims)
    p0 = obs[starts][:, pos_dims]
    v0 = obs[starts][:, vel_dims]
    out: list[np.ndarray | None] = []
    for j, s in enumerate(np.asarray(states, dtype=np.float64)):
        near = np.linalg.norm(p0 - s[pos_dims], axis=1) < radius
        if vel_tol is not None:
            near &= np.linalg.norm(v0 - s[vel_dims], axis=1) < vel_tol
        rng = np.random.default_rng([int(seed), 2, j])
        rows = spaced_pick(starts[near], m, horizon, rng)
        if len(rows) < m:
            out.append(None)
            continue
        idx = rows[:, None] + np.arange(horizon)
        out.append(obs[idx])
    return out


# -- rows ------------------------------------------------------------------------------------------
def row(sets: Sequence[np.ndarray | None], first: np.ndarray, together: float, *,
        pos_dims: Sequence[int] = (0, 1), vel_dims: Sequence[int] = (2, 3),
        velocities: np.ndarray | None = None, env: Any = None) -> dict[str, Any]:
    """A row's summaries of its sets (obs paths (M, H, obs_dim), None where a state has none)
    over all states and over the start / later strata (``velocities`` (N, 2): the states'
    own, for ``vel_gap``)."""
    per = [None if s is None else
           set_metrics(s, together, pos_dims=pos_dims, vel_dims=vel_dims,
                       velocity=None if velocities is None else velocities[j], env=env)
           for j, s in enumerate(sets)]
    out: dict[str, Any] = {}
    for key, keep in (("all", np.ones(len(per), bool)), ("start", first), ("later", ~first)):
        out[key] = summarize([p for p, k in zip(per, keep, strict=True) if k and p is not None])
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--diffusion", required=True, help="option model checkpoint (diffusion.pt)")
    ap.add_argument("--plans", required=True, help="plan JSONL whose decision states are used")
    ap.add_argument("--dataset", help="the model's training dataset (adds the data rows)")
    ap.add_argument("--variant", action="append", default=None,
                    help="iid | diverse [:temp=X][:inpaint=position|obs], repeatable "
                         "(default: iid and diverse)")
    ap.add_argument("--states", type=int, default=200)
    ap.add_argument("--m", type=int, default=4)
    ap.add_argument("--zeta", type=float, default=1.0, help="diversity guidance (plan's default)")
    ap.add_argument("--radius", type=float, default=0.2)
    ap.add_argument("--vel-tol", type=float, default=0.5)
    ap.add_argument("--together", type=float, default=0.5)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--threads", type=int, default=1)
    args = ap.parse_args(argv)
    if args.states < 2 or args.m < 2:
        ap.error("--states and --m must be >= 2")
    variants = args.variant or ["iid", "diverse"]
    for v in variants:
        parse_variant(v)
    torch.set_num_threads(args.threads)

    from doppler_cli.models.checkpoint import load_diffusion

    loaded = load_diffusion(args.diffusion)
    model = loaded.model.eval()
    cfg = model.config
    states, first = decision_states(args.plans, args.states, args.seed)
    if states.shape[1] != cfg.obs_dim:
        raise InputError(f"plan states have {states.shape[1]} dims, the model's obs "
                         f"{cfg.obs_dim}", path=args.plans)
    from doppler_cli.envs.registry import make

    env = make(loaded.env_id)
    pos_dims = list(cfg.position_dims)
    vel_dims = [d for d in range(cfg.obs_dim) if d not in pos_dims]
    judge = {"pos_dims": pos_dims, "vel_dims": vel_dims, "velocities": states[:, vel_dims],
             "env": env}
    _log(f"{len(states)} decision states ({int(first.sum())} first), M = {args.m}")
    rows: dict[str, Any] = {}
    for v in variants:
        t0 = time.perf_counter()
        opts = candidates(model, states, v, m=args.m, zeta=args.zeta, seed=args.seed)
        rows[v] = row(list(opts[..., cfg.act_dim:]), first, args.together, **judge)
        _log(f"{v}: {time.perf_counter() - t0:.1f}s, median cos_rel "
             f"{rows[v]['all']['cos_rel']['median']:.3f}")
    if args.dataset:
        from doppler_cli.learn.data import load_training_data
        from doppler_cli.learn.windows import window_starts

        data = load_training_data(args.dataset)
        if data.env_id != loaded.env_id:
            raise InputError(f"dataset is for {data.env_id}, the model for {loaded.env_id}",
                             path=args.dataset)
        obs = np.asarray(data.obs, dtype=np.float64)
        starts = window_starts(data.window_ends(False), cfg.horizon)
        for name, tol in (("data-pos", None), ("data-pos-vel", args.vel_tol)):
            sets = data_sets(obs, starts, states, horizon=cfg.horizon, m=args.m,
                             radius=args.radius, vel_tol=tol, pos_dims=pos_dims,
                             vel_dims=vel_dims, seed=args.seed)
            rows[name] = row(sets, first, args.together, **judge)
            _log(f"{name}: {rows[name]['all']['n_sets']} sets")
    json.dump({"diffusion": args.diffusion, "content_hash": loaded.content_hash,
               "training": {k: loaded.training.get(k) for k in ("steps", "batch_size")},
               "inpaint": cfg.inpaint, "plans": args.plans, "dataset": args.dataset,
               "states": args.states, "m": args.m, "zeta": args.zeta, "radius": args.radius,
               "vel_tol": args.vel_tol, "together": args.together, "seed": args.seed,
               "rows": rows}, sys.stdout, indent=1)
    env.close()
    sys.stdout.write("\n")
    return 0


if __name__ == "__main__":
    try:
        sys.exit(main())
    except InputError as e:
        print(f"error: {e}", file=sys.stderr)
        sys.exit(2)
