"""stages/maze2d.sh end to end at the tiny preset, with the real stages: collect, label,
closure, train-diffusion, train-critic, plan, rollout (nominal and --perturb), report."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
DOPPLER = Path(sys.executable).parent / "doppler"


@pytest.mark.skipif(not DOPPLER.exists(), reason="the doppler console script is not installed")
def test_tiny_pipeline_runs_end_to_end(tmp_path):
    out = tmp_path / "run"
    cmd = ["bash", str(ROOT / "stages" / "maze2d.sh"), "--preset", "tiny", "--out", str(out),
           "--tasks", "1", "--starts", "1", "--seeds", "0", "--methods", "doppler",
           "--collect-steps", "3000", "--diffusion-steps", "40", "--critic-steps", "30",
           "--video", "1", "--jobs", "2"]
    r = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT,
                       env={**os.environ, "DOPPLER": str(DOPPLER)}, timeout=600)
    assert r.returncode == 0, r.stderr[-3000:]
    seed = out / "seed-0"
    for name in ("diffusion.pt", "critic.pt", "plans-doppler.jsonl", "rollout-doppler.zarr",
                 "rollout-doppler-perturb.zarr"):
        assert (seed / name).exists(), name
    plans = [json.loads(x) for x in (seed / "plans-doppler.jsonl").read_text().splitlines()[1:]]
    assert [p["split"] for p in plans] == ["train", "test"]  # 1 train + 1 test task, 1 start
    summary = json.loads((out / "report" / "summary.json").read_text())
    groups = {(g["method"], g["condition"]): g for g in summary["groups"]}
    assert set(groups) == {("doppler", "nominal"), ("doppler", "perturbed")}
    assert set(groups[("doppler", "nominal")]["splits"]) == {"train", "test"}
    assert groups[("doppler", "nominal")]["paper"]["train"]["roll_sat"] == [90.2, 3.3]
    report = (out / "report" / "report.md").read_text()
    assert "Table I layout" in report and "trajectories-maze2d-medium-doppler.png" in report
    assert (out / "report" / "satisfaction.png").stat().st_size > 0
    videos = list((seed / "rollout-doppler-perturb.zarr.videos").glob("*.mp4"))
    assert len(videos) == 1 and videos[0].stat().st_size > 0
    stages = [line.split("\t")[0] for line in (out / "timings.tsv").read_text().splitlines()]
    assert stages[:4] == ["stage", "collect", "label", "closure"]
    assert "train-critic seed 0" in stages and stages[-1] == "report"
    assert "Satisfaction rate" in r.stderr  # the table is printed at the end
