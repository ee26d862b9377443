"""report.html: the tables cell for cell, figures and videos carried by the page, old mp4v
videos re-encoded, and in headless Chromium the tables render and the videos load."""

from __future__ import annotations

import base64
import json
import re
import shutil
import subprocess
from html.parser import HTMLParser
from pathlib import Path

import cv2
import numpy as np
import pytest
from test_report import SEED0, SEED1, fake_results

from doppler_cli.envs.video import video_codec, write_video
from doppler_cli.evaluation import report_html
from doppler_cli.evaluation.metrics import load_results
from doppler_cli.evaluation.report import write_report


class Page(HTMLParser):
    """Tables (caption, header, rows of cell text), img and video sources of a page."""

    def __init__(self) -> None:
        super().__init__()
        self.tables: list[dict] = []
        self.images: list[str] = []
        self.videos: list[str] = []
        self._cell: list[str] | None = None
        self._row: list[str] | None = None
        self._in: str | None = None

    def handle_starttag(self, tag, attrs):
        a = dict(attrs)
        if tag == "table":
            self.tables.append({"caption": "", "columns": [], "rows": []})
        elif tag == "caption":
            self._in = "caption"
        elif tag == "tr":
            self._row = []
        elif tag in ("td", "th"):
            self._cell = []
        elif tag == "img":
            self.images.append(a["src"])
        elif tag == "video":
            self.videos.append(a["src"])

    def handle_endtag(self, tag):
        if tag == "caption":
            self._in = None
        elif tag in ("td", "th") and self._cell is not None and self._row is not None:
            self._row.append("".join(self._cell))
            self._cell = None
        elif tag == "tr" and self._row is not None:
            t = self.tables[-1]
            if not t["columns"]:
                t["columns"] = self._row
            else:
                t["rows"].append(self._row)
            self._row = None

    def handle_data(self, data):
        if self._cell is not None:
            self._cell.append(data)
        elif self._in == "caption":
            self.tables[-1]["caption"] += data


def parse(path: Path) -> Page:
    p = Page()
    p.feed(path.read_text(encoding="utf-8"))
    return p


def frames(n: int, w: int, h: int):
    for k in range(n):
        f = np.full((h, w, 3), 255, np.uint8)
        f[:, : (k * 9) % w] = (40, 120, 200)
        yield f


@pytest.fixture
def results_with_videos(tmp_path):
    """Two seeds' results; seed 0 has two H.264 videos (one 96 px, one 160 px wide), seed 1
    an old OpenCV mp4v one."""
    a = fake_results(tmp_path / "s0.zarr", "doppler", 0, SEED0)
    b = fake_results(tmp_path / "s1.zarr", "doppler", 1, SEED1)
    write_video(tmp_path / "s0.zarr.videos" / "episode-000.mp4", frames(20, 96, 64), fps=10)
    write_video(tmp_path / "s0.zarr.videos" / "episode-001.mp4", frames(40, 160, 96), fps=10)
    old = tmp_path / "s1.zarr.videos" / "episode-000.mp4"
    old.parent.mkdir()
    w = cv2.VideoWriter(str(old), cv2.VideoWriter.fourcc(*"mp4v"), 10.0, (64, 48))
    for f in frames(10, 64, 48):
        w.write(f)
    w.release()
    assert video_codec(old) == "mpeg4"
    return [a, b]


def test_the_page_has_the_reports_tables_figures_and_videos(tmp_path, results_with_videos):
    out = write_report(tmp_path / "r", load_results(results_with_videos), figures=True)[1]
    summary = json.loads((out / "summary.json").read_text())
    page = parse(out / "report.html")
    # The tables cell for cell, as summary.json (the printed tables) has them.
    assert [(t["caption"], t["columns"], t["rows"]) for t in page.tables] == \
        [(t["title"], t["columns"], t["rows"]) for t in summary["tables"]]
    # The figures are carried by the page as PNG data.
    assert len(page.images) == 2
    for src in page.images:
        assert src.startswith("data:image/png;base64,")
        assert base64.b64decode(src.split(",", 1)[1])[:8] == b"\x89PNG\r\n\x1a\n"
    # The videos: seed 0's embedded byte for byte, seed 1's mp4v re-encoded to H.264.
    assert len(page.videos) == 3 and all(v.startswith("data:video/mp4;base64,")
                                         for v in page.videos)
    data = [base64.b64decode(v.split(",", 1)[1]) for v in page.videos]
    assert data[0] == (tmp_path / "s0.zarr.videos" / "episode-000.mp4").read_bytes()
    assert data[1] == (tmp_path / "s0.zarr.videos" / "episode-001.mp4").read_bytes()
    (tmp_path / "re.mp4").write_bytes(data[2])
    assert video_codec(tmp_path / "re.mp4") == "h264"
    assert not (out / "videos").exists()  # nothing was too large to embed
    # --no-videos: no video elements.
    out2 = write_report(tmp_path / "r2", load_results(results_with_videos), figures=False,
                        videos=False)[1]
    assert parse(out2 / "report.html").videos == []


def test_large_videos_are_linked_next_to_the_page(tmp_path, results_with_videos, monkeypatch):
    monkeypatch.setattr(report_html, "EMBED_LIMIT", 0)
    out = write_report(tmp_path / "r", load_results(results_with_videos[:1]), figures=False)[1]
    page = parse(out / "report.html")
    assert page.videos == ["videos/00-episode-000.mp4", "videos/00-episode-001.mp4"]
    assert (out / page.videos[1]).read_bytes() == \
        (tmp_path / "s0.zarr.videos" / "episode-001.mp4").read_bytes()


# -- in a browser -------------------------------------------------------------------------------
# Writes, once every video has loaded its first frame (or failed), one line per video and per
# table into <pre id="probe">, which --dump-dom then prints.
PROBE = """<pre id="probe"></pre><script>
const out = document.getElementById('probe');
const vids = [...document.querySelectorAll('video')];
let left = vids.length;
const tables = () => [...document.querySelectorAll('table')].forEach((t, i) => {
  out.textContent += `table ${i} rows=${t.tBodies[0].rows.length} ` +
    `height=${Math.round(t.getBoundingClientRect().height)}\\n`; });
const finish = () => { if (--left === 0) { tables(); out.textContent += 'done\\n'; } };
vids.forEach((v, i) => {
  const report = (what) => { out.textContent += `video ${i} ${what} ` +
    `ready=${v.readyState} width=${v.videoWidth} height=${v.videoHeight}\\n`; finish(); };
  if (v.readyState >= 2) report('loadeddata');
  else { v.addEventListener('loadeddata', () => report('loadeddata'), {once: true});
         v.addEventListener('error', () => report('error'), {once: true}); }
});
</script>"""
CHROMIUM_FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic",
                  "--no-first-run", "--disable-background-networking",
                  "--disable-component-update", "--disable-sync", "--mute-audio",
                  "--hide-scrollbars"]


def _chromium() -> str:
    for name in ("chromium", "chromium-browser", "google-chrome"):
        if shutil.which(name):
            return name
    pytest.skip("no headless Chromium on this machine (Debian: apt-get install chromium; "
                "CI installs it in .ci/run)")


def _run(browser: str, tmp: Path, *args: str) -> str:
    res = subprocess.run([browser, *CHROMIUM_FLAGS, f"--user-data-dir={tmp / 'profile'}",
                          *args], capture_output=True, text=True, timeout=90)
    assert res.returncode == 0, res.stderr[-2000:]
    return res.stdout


def test_chromium_renders_the_tables_and_plays_the_videos(tmp_path, results_with_videos,
                                                           monkeypatch):
    browser = _chromium()
    # One video linked next to the page, the others embedded: both ways must load.
    big = (tmp_path / "s0.zarr.videos" / "episode-001.mp4").stat().st_size
    monkeypatch.setattr(report_html, "EMBED_LIMIT", big - 1)
    # (no figures: matplotlib is slow to start; the other test checks the embedded PNGs)
    out = write_report(tmp_path / "r", load_results(results_with_videos), figures=False)[1]
    page = parse(out / "report.html")
    assert [v.startswith("videos/") for v in page.videos] == [False, True, False]
    probe = out / "probe.html"
    probe.write_text((out / "report.html").read_text().replace("</body>", PROBE + "</body>"))
    # One browser run: the DOM after the probe has written, and a screenshot of the page as a
    # person sees it.
    shot = tmp_path / "report.png"
    dom = _run(browser, tmp_path, "--virtual-time-budget=10000", "--window-size=1200,1600",
               f"--screenshot={shot}", "--dump-dom", probe.as_uri())
    m = re.search(r'<pre id="probe">(.*?)</pre>', dom, re.S)
    assert m and "done" in m.group(1), dom[-3000:]
    lines = m.group(1).split("\n")
    videos = sorted(x for x in lines if x.startswith("video "))
    assert len(videos) == 3 and all(" loadeddata " in v for v in videos), videos
    assert all(int(re.search(r"ready=(\d)", v).group(1)) >= 2 for v in videos)  # a frame
    assert [re.search(r"width=(\d+) height=(\d+)", v).groups() for v in videos] == \
        [("96", "64"), ("160", "96"), ("64", "48")]
    summary = json.loads((out / "summary.json").read_text())
    tables = [x for x in lines if x.startswith("table ")]
    assert len(tables) == len(summary["tables"])
    for line, t in zip(tables, summary["tables"], strict=True):
        rows, height = map(int, re.search(r"rows=(\d+) height=(\d+)", line).groups())
        assert rows == len(t["rows"]) and height > 20 * (rows + 1) * 0.5
    # The screenshot is not blank.
    img = cv2.imread(str(shot))
    assert img is not None and img.shape[:2] == (1600, 1200)
    assert (img < 128).any(axis=2).mean() > 0.002  # text and table borders drawn
