"""The stage scripts take the methods, their models and how each is trained from the installed
doppler (`doppler methods --shell`), not from a copy: a fake ``doppler`` answering with a
listing of its own (other file names, another model role) changes what the pipeline trains,
and a doppler that cannot answer stops the run before anything is made."""

from __future__ import annotations

import os
import shlex
import stat
from pathlib import Path

from conftest import ROOT, run

FAKE = """#!/usr/bin/env bash
printf '%s\\n' "$*" >> "$FAKE_LOG"
if [[ $1 == methods ]]; then [[ -n ${FAKE_LISTING:-} ]] || exit 1; cat "$FAKE_LISTING"; exit 0; fi
out="" prev=""
for a in "$@"; do [[ $prev == -o ]] && out=$a; prev=$a; done
if [[ -n $out ]]; then mkdir -p "$(dirname "$out")"; touch "$out"; fi
[[ $1 == label ]] && mkdir -p "$2/data/labels"
exit 0
"""

# doppler's models under other names, a critic that reads a third model, and a method (listed
# for the domain by the wrapper below) whose model no command trains.
LISTING = """method doppler prior option critic
method doppler-iid mystery
role prior prior-model.pt train-prior no no
role option option-model.pt train-diffusion no yes prior
role critic q.pt train-critic yes yes option
role mystery mystery.pt - no no
"""


def pipeline(tmp_path: Path, listing: str | None, *args: str):
    exe = tmp_path / "doppler"
    exe.write_text(FAKE)
    exe.chmod(exe.stat().st_mode | stat.S_IXUSR)
    env = {**os.environ, "DOPPLER": str(exe), "FAKE_LOG": str(tmp_path / "commands.log")}
    if listing is not None:
        (tmp_path / "listing.txt").write_text(listing)
        env["FAKE_LISTING"] = str(tmp_path / "listing.txt")
    out = tmp_path / "out"
    r = run(["bash", ROOT / "stages" / "maze2d.sh", "--preset", "tiny", "--seeds", "0",
             "--video", "0", "--no-perturb", "--out", out, *args], env=env)
    log = tmp_path / "commands.log"
    lines = log.read_text().splitlines() if log.exists() else []
    return r, out, [shlex.split(line) for line in lines]


def test_the_pipeline_trains_the_models_the_listing_names(tmp_path):
    r, out, commands = pipeline(tmp_path, LISTING, "--methods", "doppler")
    assert r.code == 0, r.err
    run_dir, data = out / "seed-0", out / "data.zarr"
    trainings = [c for c in commands if c[0].startswith("train-")]
    assert [c[:2] for c in trainings] == [["train-prior", str(data)],
                                          ["train-diffusion", str(data)],
                                          ["train-critic", str(data)]]
    prior, option, critic = trainings
    assert prior[2:4] == ["-o", str(run_dir / "prior-model.pt")]
    assert option[2:6] == ["--prior", str(run_dir / "prior-model.pt"), "-o",
                           str(run_dir / "option-model.pt")]
    assert critic[2:8] == ["--option", str(run_dir / "option-model.pt"), "--closure",
                           str(out / "closure.json"), "-o", str(run_dir / "q.pt")]
    assert "models per seed: prior option critic" in r.err


def test_a_model_no_command_trains_stops_the_run(tmp_path):
    r, out, _ = pipeline(tmp_path, LISTING, "--methods", "doppler-iid")
    assert r.code == 1
    assert "method doppler-iid needs a 'mystery' model, which this pipeline cannot train" in r.err
    assert not out.exists()


def test_a_doppler_that_cannot_list_its_methods_stops_the_run(tmp_path):
    r, out, commands = pipeline(tmp_path, None, "--methods", "doppler")
    assert r.code == 1
    assert "methods --shell' failed" in r.err
    assert [c[0] for c in commands] == ["methods"] and not out.exists()
