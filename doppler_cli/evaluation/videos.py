"""Episode videos of rollouts: the schematic, coloured by the formula's progress, beside the
simulator's camera.

Each frame draws the scene with every region coloured by its role for the formula *at that
step* (:mod:`.roles`: red = must avoid now, amber = the goal pursued now, green = a later goal,
blue = achieved), the trajectory so far (a new colour each time the formula progresses, no line
across a teleport), the landing sites of perturbations so far (crosses),
and a title with the task, the formula still to satisfy and the step. The right half is
``env.render(roles=roles)`` after restoring the stored sim state of the step (MuJoCo's top
camera for Maze2d), so the video shows what the simulator did, re-rendered from the results,
with each region in the same role colour in both halves.

The schematic is taken from the env after that same restore, every frame: a scene may hold
moving parts (PushT's block), and ``env.schematic()`` describes the env's *current* state, so
a schematic taken once before the loop would show whatever state the env was left in.
"""

from __future__ import annotations

import os
from collections.abc import Iterator, Sequence
from pathlib import Path

import numpy as np

from doppler_cli.envs.base import Env
from doppler_cli.ltl import FALSE, Formula, parse, progress, verdict

from .roles import region_roles

__all__ = ["episode_frames", "formula_trace", "header", "result_videos", "videos_dir",
           "write_episode_video"]

VIDEO_SIZE = 480
MAX_FRAMES = 600  # longer episodes are subsampled: a video stays short and quick to write


def formula_trace(task: Formula, labels: np.ndarray, propositions: Sequence[str]
                  ) -> list[Formula]:
    """φ after each row (the label convention: row 0's label included): len = rows."""
    out: list[Formula] = []
    phi = task
    for row in labels:
        phi = progress(phi, frozenset(p for p, v in zip(propositions, row, strict=True) if v))
        out.append(phi)
    return out


def header(lines: Sequence[str], width: int, n_lines: int = 4) -> np.ndarray:
    """A white strip of exactly ``n_lines`` text lines (long lines are cut with '...'), so
    every frame of a video has the same size whatever the formula's length."""
    import cv2

    font, scale = cv2.FONT_HERSHEY_SIMPLEX, 0.45
    line_h = cv2.getTextSize("Ag", font, scale, 1)[0][1] + 9
    strip = np.full((line_h * n_lines + 6, width, 3), 255, np.uint8)
    for k, text in enumerate(list(lines)[:n_lines]):
        while text and cv2.getTextSize(text, font, scale, 1)[0][0] > width - 12:
            text = text[:-4] + "..." if len(text) > 4 else ""
        cv2.putText(strip, text, (6, line_h * (k + 1) - 2), font, scale, (20, 20, 20), 1,
                    cv2.LINE_AA)
    return strip


def _status(phi: Formula, last: bool) -> str:
    v = verdict(phi, final=last)
    return {"satisfied": "SATISFIED", "violated": "VIOLATED"}.get(v, "open")


def episode_frames(env: Env, obs: np.ndarray, sim_state: np.ndarray | None,
                   labels: np.ndarray, perturbed: np.ndarray, task: Formula | str, *,
                   camera: bool = True, size: int = VIDEO_SIZE, stride: int | None = None,
                   title: str = "") -> Iterator[np.ndarray]:
    """RGB frames of one episode (rows of the results arrays)."""
    from doppler_cli.envs.schematic import compose, draw_schematic

    props = env.region_spec.propositions
    phi0 = parse(task, props)
    trace = formula_trace(phi0, labels, props)
    n = len(obs)
    step = stride or max(1, -(-n // MAX_FRAMES))
    rows = list(range(0, n, step))
    if rows[-1] != n - 1:
        rows.append(n - 1)
    has_state = sim_state is not None and sim_state.shape[1] > 0
    sch = env.schematic()  # used as is only when there is no state to restore
    landed = [t + 1 for t in np.flatnonzero(perturbed) if t + 1 < n]
    from .figures import stage_segments, stages_of

    stage = stages_of(trace)  # the path changes colour each time φ progresses
    last_open = [phi0]
    for f in trace:  # the last open formula at each row: a violation shows what was avoided
        last_open.append(f if not f.is_const else last_open[-1])
    for t in rows:
        phi = trace[t]
        roles = region_roles(phi0, last_open[t + 1] if phi is FALSE else phi, props)
        true_now = [p for p, v in zip(props, labels[t], strict=True) if v]
        lines = [f"task: {phi0}", f"now: {phi}",
                 f"step {t}/{n - 1}  {_status(phi, t == n - 1)}"
                 + (f"  (perturbed x{len([s for s in landed if s <= t])})" if landed else "")]
        if title:
            lines.insert(0, title)
        pts = [obs[s] for s in landed if s <= t]
        if has_state:
            # Restore first, then describe: both panels show the scene at row t.
            env.set_sim_state(sim_state[t])
            sch = env.schematic()
        scene = draw_schematic(sch, trajectories=stage_segments(
            obs[: t + 1], labels, perturbed, phi0, props, stage=stage), roles=roles,
                               highlight=true_now, size=size,
                               points=[(np.asarray(pts), (200, 0, 200))] if pts else ())
        frame = np.concatenate([header(lines, scene.shape[1]), scene], axis=0)
        if camera and has_state:
            frame = compose([frame, env.render(roles=roles)], height=frame.shape[0])
        yield frame


def write_episode_video(path: str | os.PathLike[str], env: Env, obs: np.ndarray,
                        sim_state: np.ndarray | None, labels: np.ndarray,
                        perturbed: np.ndarray, task: Formula | str, *, fps: float = 25,
                        camera: bool = True, title: str = "") -> int:
    """Write one episode's video (mp4, atomic); returns the number of frames."""
    from doppler_cli.envs.video import write_video

    frames = episode_frames(env, obs, sim_state, labels, perturbed, task, camera=camera,
                            title=title)
    try:
        return write_video(Path(path), frames, fps=fps)
    except Exception:
        # The camera needs off-screen GL; without it, write the schematic alone.
        if not camera:
            raise
        frames = episode_frames(env, obs, sim_state, labels, perturbed, task, camera=False,
                                title=title)
        return write_video(Path(path), frames, fps=fps)


def videos_dir(results: str | os.PathLike[str]) -> Path:
    """Where ``doppler rollout --video N`` puts the videos of a results input: next to it,
    ``RESULTS.videos/`` (a sharded run's parts' in one subfolder each)."""
    p = Path(results)
    return p.with_name(p.name + ".videos")


def result_videos(results: str | os.PathLike[str]) -> list[Path]:
    """The episode videos of a results input (sorted; none when it has no videos folder)."""
    d = videos_dir(results)
    return sorted(d.rglob("*.mp4")) if d.is_dir() else []
