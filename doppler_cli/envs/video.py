"""MP4 video writing and checking (H.264 through imageio-ffmpeg's bundled ffmpeg), for rollouts
of any env.

Why H.264: browsers and GitHub's player play H.264 (``avc1``) in an mp4, not the MPEG-4 Part 2
(``mp4v``) that OpenCV's writer makes. The encoder is ``libx264`` with ``yuv420p`` pixels (the
4:2:0 format every H.264 player decodes; it needs even frame sizes), one encoder thread and
bit-exact muxing, so the same frames give the same bytes on every machine with the same ffmpeg,
and ``+faststart`` (the index first) so a page can start playing before the file has arrived.

Public API:

``write_video(path, frames, fps=20) -> int``
    Writes RGB uint8 frames (H, W, 3) (e.g. ``Env.render()``, ``draw_schematic``, ``compose``)
    to ``path`` and returns the number of frames. Atomic: the video is written to a temporary
    file in the same directory and renamed over ``path`` only once complete, so a crash never
    leaves a truncated video under the final name. Refuses an empty frame sequence and frames
    whose size differs from the first one (ValueError). Frames may be a generator; they are
    encoded one by one, never all held in memory. Odd sizes are padded by one edge pixel to
    even, as yuv420p requires.

``read_video_info(path) -> (n_frames, width, height, fps)``
    Reopens the file with ``cv2.VideoCapture`` and decodes every frame, so a nonzero count means
    the video really plays. Raises ``WorkError`` if the file cannot be opened.

``video_codec(path) -> str``
    The codec name of the file's first video stream as ffmpeg reports it (``"h264"`` for what
    ``write_video`` writes). Raises ``WorkError`` when ffmpeg finds no video stream.
"""

from __future__ import annotations

import contextlib
import os
import re
import subprocess
import tempfile
from collections.abc import Iterable
from pathlib import Path

import numpy as np

from doppler_cli.errors import WorkError

CODEC = "libx264"
PIX_FMT = "yuv420p"
CRF = 23  # x264's default quality: small files, no visible loss on flat schematic colours
# Output options: one thread (x264's output depends on its thread count), bit-exact muxing
# (no encoder version string), the index at the front (playback starts while loading).
OUTPUT_PARAMS = ["-preset", "medium", "-crf", str(CRF), "-threads", "1",
                 "-movflags", "+faststart", "-fflags", "+bitexact", "-flags:v", "+bitexact"]


def ffmpeg_exe() -> str:
    """The ffmpeg binary shipped in imageio-ffmpeg's wheel (or IMAGEIO_FFMPEG_EXE)."""
    import imageio_ffmpeg

    return imageio_ffmpeg.get_ffmpeg_exe()


def _even(frame: np.ndarray) -> np.ndarray:
    h, w = frame.shape[:2]
    if h % 2 or w % 2:
        frame = np.pad(frame, ((0, h % 2), (0, w % 2), (0, 0)), mode="edge")
    return frame


def write_video(path: str | os.PathLike[str], frames: Iterable[np.ndarray], fps: float = 20) -> int:
    """Encode RGB frames to an H.264 mp4 at ``path`` atomically; returns the frame count."""
    import imageio_ffmpeg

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
    # The temporary name keeps the suffix: ffmpeg picks the container from the extension.
    # ('.NAME.tmp-<random>.mp4' also matches the repository's '*.tmp-*' ignore rule.)
    fd, tmp_name = tempfile.mkstemp(prefix=f".{path.stem}.tmp-", suffix=path.suffix or ".mp4",
                                    dir=path.parent)
    os.close(fd)
    tmp = Path(tmp_name)
    writer = imageio_ffmpeg.write_frames(
        str(tmp), (int(w), int(h)), pix_fmt_in="rgb24", pix_fmt_out=PIX_FMT, fps=float(fps),
        codec=CODEC, quality=None, macro_block_size=2, ffmpeg_log_level="error",
        output_params=list(OUTPUT_PARAMS))
    n = 0
    try:
        try:
            writer.send(None)  # starts ffmpeg
        except Exception as e:  # pragma: no cover - a broken ffmpeg install
            raise WorkError(f"cannot start ffmpeg ({CODEC}) to write {path}: {e}") from e
        frame = first
        while True:
            if frame.shape != shape or frame.dtype != np.uint8:
                raise ValueError(f"frame {n} is {frame.dtype} {frame.shape}, expected uint8 "
                                 f"{shape} like the first frame")
            writer.send(np.ascontiguousarray(_even(frame)))
            n += 1
            try:
                frame = np.asarray(next(it))
            except StopIteration:
                break
        writer.close()  # waits for ffmpeg to finish the file
        # mkstemp makes the file private (0600); a video is an ordinary output.
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(Exception):
            writer.close()
        with contextlib.suppress(OSError):
            tmp.unlink()
        raise
    return n


def read_video_info(path: str | os.PathLike[str]) -> tuple[int, int, int, float]:
    """(n_frames, width, height, fps) of a video, counting the frames that actually decode."""
    import cv2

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


_STREAM = re.compile(r"Stream #\S+.*?: Video: (\w+)")


def video_codec(path: str | os.PathLike[str]) -> str:
    """The codec of the first video stream (ffmpeg's name: "h264", "mpeg4", ...)."""
    if not Path(path).is_file():
        raise WorkError(f"cannot open video {path}: no such file")
    # `ffmpeg -i FILE` with no output describes the input on stderr and exits 1.
    proc = subprocess.run([ffmpeg_exe(), "-hide_banner", "-i", str(path)], capture_output=True,
                          text=True, check=False)
    m = _STREAM.search(proc.stderr)
    if m is None:
        raise WorkError(f"no video stream in {path}")
    return m.group(1)
