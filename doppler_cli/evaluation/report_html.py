"""report.html: the report as one page a person opens in a browser.

The same tables as report.md (cell for cell), the notes, the figures embedded as ``data:``
URIs, and the rollout videos playing inline in ``<video>`` elements. A video of at most
:data:`EMBED_LIMIT` bytes is embedded (``data:video/mp4;base64``), so the page alone carries
everything; a larger one is copied next to the page into ``videos/`` and linked relatively
(the report directory stays self-contained). Videos found are those ``doppler rollout
--videos N`` wrote next to each results input (``RESULTS.videos/``, shard parts' in
subfolders), the first :data:`VIDEOS_PER_INPUT` of each. A video that is not H.264 (one
written before the project switched codecs) is re-encoded on the way in: browsers play H.264.

No script, no external resource: the page is a function of the report's inputs.
"""

from __future__ import annotations

import base64
import html
import os
import shutil
from collections.abc import Sequence
from pathlib import Path
from typing import Any

__all__ = ["EMBED_LIMIT", "VIDEOS_PER_INPUT", "render_html", "write_html"]

EMBED_LIMIT = 2_000_000  # bytes of one mp4 embedded in the page; larger ones are linked
VIDEOS_PER_INPUT = 3

_CSS = """
body { font-family: system-ui, sans-serif; margin: 2em auto; max-width: 1200px; color: #222;
       padding: 0 1em; }
table { border-collapse: collapse; margin: 0.5em 0 1.5em; font-size: 0.9em; }
caption { text-align: left; font-weight: bold; padding: 0.3em 0; }
th, td { border: 1px solid #ccc; padding: 0.25em 0.6em; }
th { background: #f2f2f2; }
td.num { text-align: right; white-space: nowrap; font-variant-numeric: tabular-nums; }
figure { margin: 1em 0; }
figure img, figure video { max-width: 100%; border: 1px solid #ddd; }
figcaption { font-size: 0.85em; color: #555; }
code { background: #f5f5f5; padding: 0 0.2em; }
"""


def _e(text: Any) -> str:
    return html.escape(str(text), quote=True)


def _table(t: Any) -> str:
    head = "".join(f"<th>{_e(c)}</th>" for c in t.columns)
    rows = []
    for r in t.rows:
        cells = "".join(f"<td>{_e(v)}</td>" if k < t.lead else f'<td class="num">{_e(v)}</td>'
                        for k, v in enumerate(r))
        rows.append(f"<tr>{cells}</tr>")
    return (f"<table>\n<caption>{_e(t.title)}</caption>\n<thead><tr>{head}</tr></thead>\n"
            f"<tbody>\n" + "\n".join(rows) + "\n</tbody>\n</table>")


def _data_uri(path: Path, mime: str) -> str:
    return f"data:{mime};base64," + base64.b64encode(path.read_bytes()).decode("ascii")


def _video_source(src: Path, directory: Path, name: str) -> str:
    """The ``src`` of one video: a data URI, or ``videos/NAME`` copied next to the page.
    Non-H.264 input is re-encoded to H.264 first (see the module docstring)."""
    from doppler_cli.envs.video import video_codec

    if video_codec(src) != "h264":
        src = _reencode(src, directory / "videos" / name)
    if src.stat().st_size <= EMBED_LIMIT:
        uri = _data_uri(src, "video/mp4")
        if src.parent == directory / "videos":
            src.unlink()
            if not any(src.parent.iterdir()):
                src.parent.rmdir()
        return uri
    target = directory / "videos" / name
    if src != target:
        target.parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(src, target)
    return f"videos/{name}"


def _reencode(src: Path, target: Path) -> Path:
    import cv2

    from doppler_cli.envs.video import write_video

    cap = cv2.VideoCapture(str(src))
    fps = float(cap.get(cv2.CAP_PROP_FPS)) or 25.0

    def frames() -> Any:
        while True:
            ok, frame = cap.read()
            if not ok:
                return
            yield cv2.cvtColor(frame, cv2.COLOR_BGR2RGB)

    try:
        write_video(target, frames(), fps=fps)
    finally:
        cap.release()
    return target


def render_html(report: Any, results: Sequence[Any], *, notes: str,
                figures: Sequence[tuple[str, str]], videos: Sequence[tuple[str, str]],
                directory: Path) -> str:
    """The page: tables, notes, ``figures`` ((title, png name in ``directory``)), ``videos``
    ((caption, src)), inputs."""
    parts = ["<!doctype html>", '<html lang="en">', "<head>", '<meta charset="utf-8">',
             "<title>doppler report</title>", f"<style>{_CSS}</style>", "</head>", "<body>",
             "<h1>doppler report</h1>"]
    parts += [_table(t) for t in report.tables]
    parts.append(f"<p>{_e(notes)}</p>")
    for title, name in figures:
        if name:
            uri = _data_uri(directory / name, "image/png")
            parts += ['<figure class="figure">', f"<h2>{_e(title)}</h2>",
                      f'<img src="{uri}" alt="{_e(title)}">', "</figure>"]
    if videos:
        parts.append("<h2>Rollout videos</h2>")
        for caption, src in videos:
            parts += ['<figure class="video">',
                      f'<video src="{_e(src)}" controls muted loop playsinline '
                      'preload="auto"></video>', f"<figcaption>{_e(caption)}</figcaption>",
                      "</figure>"]
    parts += ["<h2>Inputs</h2>", "<ul>"]
    parts += [f"<li><code>{_e(r.path)}</code>: {_e(r.env_id)}, {_e(r.method)}, "
              f"{_e(r.condition)}, {len(r.meta['task'])} episodes</li>" for r in results]
    parts += ["</ul>", "</body>", "</html>"]
    return "\n".join(parts) + "\n"


def write_html(directory: str | os.PathLike[str], report: Any, results: Sequence[Any], *,
               notes: str, figures: Sequence[tuple[str, str]], videos: bool = True) -> Path:
    """Write ``directory/report.html`` (and ``directory/videos/`` for large videos)."""
    from .videos import result_videos, videos_dir

    directory = Path(directory)
    shown: list[tuple[str, str]] = []
    if videos:
        for k, r in enumerate(results):
            for path in result_videos(r.path)[:VIDEOS_PER_INPUT]:
                rel = path.relative_to(videos_dir(r.path)).as_posix()
                name = f"{k:02d}-" + rel.replace("/", "-")
                caption = f"{r.env_id}, {r.method}, {r.condition}: {rel}"
                shown.append((caption, _video_source(path, directory, name)))
    page = directory / "report.html"
    page.write_text(render_html(report, results, notes=notes, figures=figures, videos=shown,
                                directory=directory), encoding="utf-8")
    return page
