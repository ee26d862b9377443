"""What ``--preview`` writes beside a checkpoint: a look at the model just trained.

- :func:`write_diffusion_preview` (``train-diffusion --preview N``): N dataset windows beside
  N options sampled from the same starts, over the env's schematic;
- :func:`write_critic_map` (``train-critic --preview``): max_o Q(s, φ, o) over the scene, for
  a formula and its progressions (also ``evaluation.critic_map``).

The critic map: for every point of a grid over the env's schematic (points inside walls
skipped), the start state is the dataset's median observation with the position set to the
point; M options are proposed there (the diffusion model), and the cell is coloured by the
best Q1 among them: green for +1 (the task will be satisfied), white for 0, red for −1 (it
will be violated). One panel per formula: the given formula and each distinct formula it
progresses to under one step's truth assignment (e.g. after reaching its first goal), side by
side. The proposals are drawn once and shared by the panels, so the panels differ only by the
formula.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np
import torch
from torch import Tensor

from doppler_cli.ltl import Closure, Formula, formula_depth, parse, progress
from doppler_cli.models.critic import TwinCritic, embed_each, known_progressions, with_known
from doppler_cli.models.diffusion import OptionDiffusion
from doppler_cli.models.sampling import sample_iid

from .data import TrainingData
from .windows import window_starts

__all__ = ["critic_map", "panel_formulas", "write_critic_map", "write_diffusion_preview"]

Proposer = Callable[[Tensor, int, torch.Generator], Tensor]
_WALL_MARGIN = 0.02  # fraction of the scene's extent kept clear of walls


def panel_formulas(closure: Closure, formula: str | Formula | None = None, limit: int = 3
                   ) -> list[Formula]:
    """The formula (default: the deepest task of the closure, first in file order) and its
    distinct non-terminal one-step progressions, at most ``limit`` in all."""
    if formula is None:
        tasks = closure.tasks or tuple(f for f in closure.formulas if not f.is_const)
        depth = max(formula_depth(f) for f in tasks)
        phi = next(f for f in tasks if formula_depth(f) == depth)
    else:
        phi = parse(formula, closure.propositions)
    out = [phi]
    for sigma in closure.assignments:
        g = progress(phi, sigma)
        if not g.is_const and g not in out:
            out.append(g)
        if len(out) >= limit:
            break
    return out


def _grid(sch, n: int) -> np.ndarray:
    """(G, 2) free grid points over the schematic bounds."""
    xmin, xmax, ymin, ymax = sch.bounds
    xs = np.linspace(xmin, xmax, n + 2)[1:-1]
    ys = np.linspace(ymin, ymax, n + 2)[1:-1]
    pts = np.stack(np.meshgrid(xs, ys, indexing="ij"), axis=-1).reshape(-1, 2)
    margin = _WALL_MARGIN * max(xmax - xmin, ymax - ymin)
    free = np.ones(len(pts), dtype=bool)
    for cx, cy, hx, hy in sch.walls:
        inside = (np.abs(pts[:, 0] - cx) <= hx + margin) & (np.abs(pts[:, 1] - cy) <= hy + margin)
        free &= ~inside
    return pts[free], ((xmax - xmin) / (n + 1), (ymax - ymin) / (n + 1))


def _colour(v: np.ndarray) -> np.ndarray:
    """Diverging map: −1 red, 0 white, +1 green (RGB uint8)."""
    v = np.clip(v, -1.0, 1.0)[:, None]
    white = np.array([250.0, 250.0, 250.0])
    red = np.array([200.0, 30.0, 30.0])
    green = np.array([30.0, 150.0, 60.0])
    out = np.where(v >= 0, white + v * (green - white), white - v * (red - white))
    return out.astype(np.uint8)


@torch.no_grad()
def critic_map(
    critic: TwinCritic,
    proposer: Proposer,
    env_id: str,
    formulas: Sequence[Formula],
    *,
    obs: np.ndarray,
    grid: int = 24,
    m: int = 8,
    seed: int = 0,
    size: int = 384,
) -> np.ndarray:
    """The RGB image (panels side by side) of max-over-M Q1 on a ``grid`` x ``grid`` lattice."""
    import cv2

    from doppler_cli.envs.registry import make
    from doppler_cli.envs.schematic import compose, draw_schematic, world_to_pixel

    env = make(env_id)
    try:
        sch = env.schematic()
    finally:
        env.close()
    pts, (cw, ch) = _grid(sch, grid)
    dims = list(sch.regions.position_dims)
    base = np.median(np.asarray(obs, dtype=np.float64), axis=0)
    starts = np.repeat(base[None, :], len(pts), axis=0)
    starts[:, dims] = pts
    dev = critic.normalizer.mins.device
    start_t = torch.as_tensor(starts, dtype=torch.float32, device=dev)
    gen = torch.Generator(device=dev).manual_seed(seed)
    feats = []
    for i in range(0, len(pts), 256):
        traj = proposer(start_t[i:i + 256], m, gen)
        feats.append(critic.option_features(traj.to(dev)))
    options = torch.cat(feats)
    state = critic.normalize_obs(start_t)
    panels = []
    truth = (critic.option_truth(options).cpu().numpy()
             if critic.config.known_reward is not None else None)
    emb = embed_each(critic, list(formulas))
    for j, phi in enumerate(formulas):
        known = nxt = None
        if truth is not None:  # Q = r_Ψ + (1 − end) H (models.critic, "Known reward")
            known = known_progressions(critic.config, [phi] * len(pts), truth)
            if critic.config.next_formula:  # and H reads φ_k's embedding
                nxt = embed_each(critic, known[2])
        q = critic.q1.value(state[:, None, :], options, emb[j][None, None, :], nxt)
        if known is not None:
            q = with_known(q, torch.as_tensor(known[0], device=dev),
                           torch.as_tensor(known[1], device=dev))
        best = q.max(dim=1).values.cpu().numpy()
        plain = draw_schematic(sch, size=size)
        titled = draw_schematic(sch, size=size,
                                title=f"max Q1 over {m} options: {phi}\n"
                                      f"range [{best.min():+.2f}, {best.max():+.2f}]")
        top = titled.shape[0] - plain.shape[0]
        heat = np.zeros_like(plain)
        mask = np.zeros(plain.shape[:2], dtype=bool)
        colours = _colour(best)
        corners0 = world_to_pixel(sch, pts - [cw / 2, ch / 2], size)
        corners1 = world_to_pixel(sch, pts + [cw / 2, ch / 2], size)
        for c0, c1, col in zip(corners0, corners1, colours, strict=True):
            x0, x1 = sorted((int(round(c0[0])), int(round(c1[0]))))
            y0, y1 = sorted((int(round(c0[1])), int(round(c1[1]))))
            cv2.rectangle(heat, (x0, y0), (x1, y1), tuple(int(c) for c in col), -1)
            mask[max(y0, 0):y1 + 1, max(x0, 0):x1 + 1] = True
        scene = titled[top:]
        blend = (0.45 * scene.astype(np.float32) + 0.55 * heat.astype(np.float32))
        scene[mask] = blend[mask].astype(np.uint8)
        panels.append(titled)
    return compose(panels)


def write_critic_map(
    path: str | os.PathLike[str],
    critic: TwinCritic,
    proposer: Proposer,
    env_id: str,
    closure: Closure,
    *,
    obs: np.ndarray,
    formula: str | None = None,
    seed: int = 0,
    force: bool = False,
    grid: int = 24,
    m: int = 8,
) -> list[Formula]:
    """Write the PNG atomically; returns the formulas drawn."""
    import cv2

    from doppler_cli.artifacts import atomic_output
    from doppler_cli.errors import InputError, WorkError
    from doppler_cli.ltl import LTLSyntaxError

    try:
        formulas = panel_formulas(closure, formula)
    except LTLSyntaxError as exc:
        raise InputError(f"--preview-formula: {exc}") from None
    was = critic.training
    critic.eval()
    try:
        image = critic_map(critic, proposer, env_id, formulas, obs=obs, grid=grid, m=m,
                           seed=seed)
    finally:
        critic.train(was)
    ok, png = cv2.imencode(".png", cv2.cvtColor(image, cv2.COLOR_RGB2BGR))
    if not ok:
        raise WorkError("could not encode the critic preview PNG")
    with atomic_output(path, force=force) as tmp:
        tmp.write_bytes(png.tobytes())
    return formulas


# -- the diffusion model ------------------------------------------------------------------------
def write_diffusion_preview(path: Path, model: OptionDiffusion, data: TrainingData, n: int,
                            seed: int, force: bool, cross_episodes: bool = False) -> None:
    """PNG: n dataset windows (left) beside n options sampled from the same starts (right)."""
    import cv2

    from doppler_cli.artifacts import atomic_output
    from doppler_cli.envs.registry import make
    from doppler_cli.envs.schematic import compose, draw_schematic
    from doppler_cli.errors import WorkError

    h = model.config.horizon
    starts = window_starts(data.window_ends(cross_episodes), h)
    rng = np.random.default_rng(seed)
    pick = np.sort(rng.choice(len(starts), size=min(n, len(starts)), replace=False))
    rows = starts[pick][:, None] + np.arange(h)
    real = data.obs[rows]  # (n, H, obs_dim)
    gen = torch.Generator(device=model.mask.device).manual_seed(seed)
    with torch.no_grad():
        opts = sample_iid(model.eval(), torch.as_tensor(real[:, 0]).to(model.mask.device), 1,
                          generator=gen)
    sampled = opts[:, 0, :, model.config.act_dim:].cpu().numpy()
    env = make(data.env_id)
    try:
        sch = env.schematic()
    finally:
        env.close()
    left = draw_schematic(sch, trajectories=list(real),
                          title=f"{len(real)} dataset windows ({h} steps)")
    right = draw_schematic(sch, trajectories=list(sampled),
                           title=f"{len(real)} sampled options, same starts (EMA model)")
    image = compose([left, right])
    ok, png = cv2.imencode(".png", cv2.cvtColor(image, cv2.COLOR_RGB2BGR))
    if not ok:
        raise WorkError("could not encode the preview PNG")
    with atomic_output(path, force=force) as tmp:
        tmp.write_bytes(png.tobytes())
