"""`doppler plan` and `doppler rollout` on bad input and interrupted state: no input is ever
overwritten, a damaged resume chunk is redone, bad input leaves nothing behind and prints
nothing on stdout, numeric flags refuse values they cannot mean. Also: the stages run from
Python without click, and the progress bar shows on a terminal only."""

from __future__ import annotations

import io
import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from doppler_cli.cli import main

ENV = "maze2d-medium"
DOPPLER = [sys.executable, "-m", "doppler_cli.cli"]


def _cli(*args) -> int:
    return main([str(a) for a in args])


@pytest.fixture(scope="module")
def tiny(tiny_run, tmp_path_factory):
    return {**tiny_run, "dir": tmp_path_factory.mktemp("plan-rollout-inputs")}


def _plan_args(tiny, *extra):
    return ["plan", "--ltl-file", tiny["tasks"], "--env", ENV, "--models", tiny["run"],
            "--starts", 2, "--max-options", 3, *extra]


@pytest.fixture(scope="module")
def plans(tiny):
    path = tiny["dir"] / "plans.jsonl"
    assert _cli(*_plan_args(tiny, "-o", path)) == 0
    return path


def _hash(path: Path) -> str:
    from doppler_cli.artifacts import open_dataset

    with open_dataset(path) as ds:
        return ds.stored_content_hash


def _one_line_error(r) -> bool:
    return r.code == 2 and r.err.strip().count("\n") == 0 and "Traceback" not in r.err


# -- inputs are never outputs -------------------------------------------------------------------
@pytest.mark.parametrize("which", ["diffusion.pt", "critic.pt", "tasks"])
def test_plan_never_overwrites_an_input_even_with_force(tiny, tmp_path, run_cli, which):
    run = tmp_path / "run"
    shutil.copytree(tiny["run"], run)
    tasks = tmp_path / "tasks-train.txt"
    shutil.copy(tiny["tasks"], tasks)
    target = tasks if which == "tasks" else run / which
    before = target.read_bytes()
    (tmp_path / "symlink").symlink_to(target)
    (tmp_path / "hardlink").hardlink_to(target)
    for out in (target, tmp_path / "symlink", tmp_path / "hardlink"):  # the file, other names
        r = run_cli("plan", "--ltl-file", tasks, "--env", ENV, "--models", run, "-o", out,
                    "--force")
        assert _one_line_error(r) and "is also an input" in r.err, r.err
        assert r.out == "" and target.read_bytes() == before


def test_rollout_never_overwrites_its_plan_stream(plans, tmp_path, run_cli):
    copy = tmp_path / "plans.jsonl"
    shutil.copy(plans, copy)
    r = run_cli("rollout", copy, "-o", copy, "--force")
    assert r.code == 2 and copy.read_bytes() == plans.read_bytes()


# -- a damaged resume chunk ---------------------------------------------------------------------
def test_a_truncated_resume_chunk_is_redone_not_fatal(plans, tmp_path, monkeypatch, run_cli):
    from doppler_cli.planning.results import ChunkStore

    full = tmp_path / "full.zarr"
    r = run_cli("rollout", plans, "-o", full, "--batch", 1)
    assert r.code == 0, r.err
    save = ChunkStore.save
    calls = []

    def save_then_die(self, index, results):
        save(self, index, results)
        calls.append(index)
        if len(calls) == 2:
            raise KeyboardInterrupt

    monkeypatch.setattr(ChunkStore, "save", save_then_die)
    out = tmp_path / "resumed.zarr"
    assert _cli("rollout", plans, "-o", out, "--batch", 1) == 130
    monkeypatch.setattr(ChunkStore, "save", save)
    chunk = tmp_path / ".resumed.zarr.partial" / "chunk-00000.npz"
    chunk.write_bytes(chunk.read_bytes()[: chunk.stat().st_size // 2])  # a crash mid-copy
    again = run_cli("rollout", plans, "-o", out, "--batch", 1, "--resume")
    assert again.code == 0, again.err
    assert "chunk 0" in again.err and "damaged" in again.err
    assert again.out == r.out  # the same summary lines
    assert _hash(out) == _hash(full)


# -- bad input: nothing written, nothing on stdout ----------------------------------------------
def _with_bad_last_record(plans: Path, path: Path) -> Path:
    lines = plans.read_text().splitlines()
    bad = json.loads(lines[-1])
    bad["formula"] = "F p9"  # maze2d-medium has p0..p5
    path.write_text("\n".join([*lines[:-1], json.dumps(bad)]) + "\n")
    return path


def test_a_bad_record_after_good_ones_writes_and_prints_nothing(plans, tmp_path, run_cli):
    bad = _with_bad_last_record(plans, tmp_path / "bad.jsonl")
    n = len(bad.read_text().splitlines())
    r = run_cli("rollout", bad, "-o", tmp_path / "r.zarr", "--batch", 1)
    assert _one_line_error(r) and f"bad.jsonl:{n}:" in r.err and "p9" in r.err
    assert r.out == ""
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bad.jsonl"]


def test_a_bad_record_on_a_pipe_prints_nothing_and_leaves_no_resume_store(plans, tmp_path):
    import os

    bad = _with_bad_last_record(plans, tmp_path / "bad.jsonl").read_text()
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[2])}
    r = subprocess.run(DOPPLER + ["rollout", "-o", str(tmp_path / "r.zarr"), "--batch", "1"],
                       input=bad, capture_output=True, text=True, env=env)  # stdin: a pipe
    assert r.returncode == 2 and "<stdin>:" in r.stderr and "p9" in r.stderr, r.stderr
    assert r.stdout == ""
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bad.jsonl"]


def test_a_shard_of_too_short_a_stream_leaves_no_folder(plans, tmp_path, run_cli):
    r = run_cli("rollout", plans, "-o", tmp_path / "parts", "--batch", 1, "--shard", "7/8")
    assert _one_line_error(r) and "empty shard" in r.err and r.out == ""
    assert not (tmp_path / "parts").exists()


@pytest.mark.parametrize("flags", [
    ["--zeta", "-1"], ["--zeta", "nan"], ["--zeta", "inf"], ["--seed", "-1"],
    ["--starts-seed", "-1"],
])
def test_plan_refuses_numbers_a_flag_cannot_mean(tiny, tmp_path, run_cli, flags):
    out = tmp_path / "p.jsonl"
    r = run_cli(*_plan_args(tiny, "-o", out, *flags))
    assert _one_line_error(r) and flags[0] in r.err, r.err
    assert not out.exists() and r.out == ""


@pytest.mark.parametrize("flags", [
    ["--control-noise", "nan"], ["--control-noise", "inf"], ["--perturb", "--perturb-near",
                                                            "nan"], ["--seed", "-1"],
])
def test_rollout_refuses_numbers_a_flag_cannot_mean(plans, tmp_path, run_cli, flags):
    r = run_cli("rollout", plans, "-o", tmp_path / "r.zarr", *flags)
    assert _one_line_error(r) and flags[-2] in r.err, r.err
    assert list(tmp_path.iterdir()) == []


def test_a_plan_record_with_a_negative_zeta_is_refused(plans, tmp_path, run_cli):
    lines = plans.read_text().splitlines()
    recs = [json.loads(x) for x in lines[1:]]
    for rec in recs:
        rec["settings"]["zeta"] = -1.0
    bad = tmp_path / "bad.jsonl"
    bad.write_text("\n".join([lines[0], *map(json.dumps, recs)]) + "\n")
    r = run_cli("rollout", bad, "-o", tmp_path / "r.zarr")
    assert _one_line_error(r) and "zeta" in r.err and r.out == ""
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bad.jsonl"]


def test_zeta_zero_is_allowed(tiny, monkeypatch, run_cli):
    monkeypatch.setattr("sys.stdin", io.StringIO("F p3\n"))
    r = run_cli("plan", "--env", ENV, "--models", tiny["run"], "--starts", 1, "--max-options",
                1, "--zeta", "0")
    assert r.code == 0, r.err
    assert json.loads(r.out.splitlines()[1])["settings"]["zeta"] == 0.0


# -- the stages without click -------------------------------------------------------------------
def test_plan_and_rollout_run_from_python_as_the_commands_do(plans, tiny, tmp_path):
    from doppler_cli.planning.plan_stage import PlanSettings, plan_tasks
    from doppler_cli.planning.rollout_stage import rollout_stream

    records = list(plan_tasks([str(tiny["tasks"])], ENV, tiny["run"],
                              PlanSettings(starts=2, max_options=3)))
    assert records == [json.loads(x) for x in plans.read_text().splitlines()[1:]]
    assert _cli("rollout", plans, "-o", tmp_path / "cli.zarr") == 0
    lines = []
    results, recs, digest = rollout_stream(
        [str(plans)], tmp_path / "py.zarr", on_result=lambda r, rec: lines.append(r.verdict))
    assert len(results) == len(recs) == len(records) == len(lines)
    assert digest == _hash(tmp_path / "py.zarr") == _hash(tmp_path / "cli.zarr")


# -- progress -----------------------------------------------------------------------------------
def test_progress_shows_on_a_terminal_only_and_never_touches_stdout(tiny, monkeypatch,
                                                                     run_cli):
    from rich.console import Console

    plain = run_cli(*_plan_args(tiny))
    assert plain.code == 0 and plain.err.count("\n") == 2  # the start and end lines only
    screen = io.StringIO()
    console = Console(file=screen, force_terminal=True, width=120)
    monkeypatch.setattr("doppler_cli.console.err_console", lambda: console)
    monkeypatch.setattr("sys.stderr.isatty", lambda: True, raising=False)
    shown = run_cli(*_plan_args(tiny))
    assert shown.code == 0
    assert shown.out == plain.out.replace(  # the data is unchanged (bar the timestamp)
        json.loads(plain.out.splitlines()[0])["provenance"]["created"],
        json.loads(shown.out.splitlines()[0])["provenance"]["created"])
    text = screen.getvalue()
    assert "plan" in text and "4/4" in text and "satisfied" in text and "ep/s" in text
