"""MP4 video writing and checking (OpenCV, 'mp4v'), for rollouts of any env.

Public API:

``write_video(path, frames, fps=20) -> int``
    Writes RGB uint8 frames (H, W, 3) (e.g. ``Env.render()``, ``draw_schematic``, ``compose``)
    to ``path`` and returns the number of frames. Atomic: the video is written to a temporary
    file in the same directory and renamed over ``path`` only once complete, so a crash never
    leaves a truncated video under the final name. Refuses an empty frame sequence and frames
    whose size differs from the first one (ValueError). Frames may be a generator; they are
    encoded one by one, never all held in memory. Odd sizes are padded by one edge pixel to
    even, which every MPEG-4 decoder accepts.

``read_video_info(path) -> (n_frames, width, height, fps)``
    Reopens the file with ``cv2.VideoCapture`` and decodes every frame, so a nonzero count means
    the video really plays. Raises ``WorkError`` if the file cannot be opened.
"""

from __future__ import annotations

import contextlib
import os
import tempfile
from collections.abc import Iterable
from pathlib import Path

import cv2
import numpy as np

from doppler_cli.errors import WorkError

FOURCC = "mp4v"


def _even(frame: np.ndarray) -> np.ndarray:
    h, w = frame.shape[:2]
    if h % 2 or w % 2:
        frame = np.pad(frame, ((0, h % 2), (0, w % 2), (0, 0)), mode="edge")
    return frame


def write_video(path: str | os.PathLike[str], frames: Iterable[np.ndarray], fps: float = 20) -> int:
    """Encode RGB frames to an mp4 at ``path`` atomically; returns the frame count."""
    path = Path(path)
    if fps <= 0:
        raise ValueError(f"fps must be positive, got {fps}")
    it = iter(frames)
    try:
        first = np.asarray(next(it))
    except StopIteration:
        raise ValueError(f"no frames to write to {path}") from None
    if first.dtype != np.uint8 or first.ndim != 3 or first.shape[2] != 3:
        raise ValueError(f"frames must be RGB uint8 (H, W, 3), got {first.dtype} {first.shape}")
    shape = first.shape
    h, w = _even(first).shape[:2]

    path.parent.mkdir(parents=True, exist_ok=True)
    # The temporary name keeps the suffix: OpenCV picks the container from the extension.
    # ('.NAME.tmp-<random>.mp4' also matches the repository's '*.tmp-*' ignore rule.)
    fd, tmp_name = tempfile.mkstemp(prefix=f".{path.stem}.tmp-", suffix=path.suffix or ".mp4",
                                    dir=path.parent)
    os.close(fd)
    tmp = Path(tmp_name)
    writer = cv2.VideoWriter(str(tmp), cv2.VideoWriter.fourcc(*FOURCC), float(fps), (w, h))
    n = 0
    try:
        if not writer.isOpened():
            raise WorkError(f"OpenCV cannot open a '{FOURCC}' video writer for {path}")
        frame = first
        while True:
            if frame.shape != shape or frame.dtype != np.uint8:
                raise ValueError(f"frame {n} is {frame.dtype} {frame.shape}, expected uint8 "
                                 f"{shape} like the first frame")
            writer.write(cv2.cvtColor(_even(frame), cv2.COLOR_RGB2BGR))
            n += 1
            try:
                frame = np.asarray(next(it))
            except StopIteration:
                break
        writer.release()
        # mkstemp makes the file private (0600); a video is an ordinary output.
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)
        os.replace(tmp, path)
    except BaseException:
        writer.release()
        with contextlib.suppress(OSError):
            tmp.unlink()
        raise
    return n


def read_video_info(path: str | os.PathLike[str]) -> tuple[int, int, int, float]:
    """(n_frames, width, height, fps) of a video, counting the frames that actually decode."""
    cap = cv2.VideoCapture(str(path))
    try:
        if not cap.isOpened():
            raise WorkError(f"cannot open video {path}")
        fps = float(cap.get(cv2.CAP_PROP_FPS))
        n, w, h = 0, 0, 0
        while True:
            ok, frame = cap.read()
            if not ok:
                break
            if n == 0:
                h, w = frame.shape[:2]
            n += 1
        return n, w, h, fps
    finally:
        cap.release()
