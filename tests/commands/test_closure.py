"""`doppler closure`: the JSON schema the README documents, checked against progression."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from doppler_cli.ltl import FALSE, TRUE, parse, progress

TASKS = Path(__file__).resolve().parents[2] / "data" / "tasks"


def build(run_cli, tmp_path, *args):
    out = tmp_path / "closure.json"
    r = run_cli("closure", *args, "-o", out)
    assert r.code == 0, r.err
    return json.loads(out.read_text()), json.loads(r.out)


def test_closure_json_schema_and_table(run_cli, tmp_path):
    d, summary = build(run_cli, tmp_path, TASKS / "maze2d-until-train.txt", "--props", "p0..p5")
    assert d["schema"] == "doppler.closure/1"
    assert d["propositions"] == [f"p{i}" for i in range(6)]
    assert d["assignments"] == [[]] + [[f"p{i}"] for i in range(6)]
    tasks = [t.strip() for t in (TASKS / "maze2d-until-train.txt").read_text().splitlines()
             if t.strip() and not t.startswith("#")]
    assert d["formulas"][: len(tasks)] == [str(parse(t)) for t in tasks]
    assert "true" in d["formulas"] and "false" in d["formulas"]
    assert summary["tasks"] == 160 and summary["formulas"] == len(d["formulas"])
    formulas = [parse(f) for f in d["formulas"]]
    for i, f in enumerate(formulas):
        for a, names in enumerate(d["assignments"]):
            g = progress(f, frozenset(names))
            assert formulas[d["next"][i][a]] is g
            want = (1 if (g is TRUE and f is not TRUE)
                    else -1 if (g is FALSE and f is not FALSE) else 0)
            assert d["reward"][i][a] == want
    assert d["provenance"]["inputs"][0]["content_hash"].startswith("sha256:")
    assert d["content_hash"] == summary["content_hash"]


def test_all_assignments_and_determinism(run_cli, tmp_path):
    d1, _ = build(run_cli, tmp_path, TASKS / "pusht-until.txt", "--assignments", "all")
    assert len(d1["assignments"]) == 16
    out2 = tmp_path / "again.json"
    assert run_cli("closure", TASKS / "pusht-until.txt", "--assignments", "all",
                   "-o", out2).code == 0
    d2 = json.loads(out2.read_text())
    d1.pop("provenance"), d2.pop("provenance")
    assert d1 == d2
    assert run_cli("diff", tmp_path / "closure.json", out2).code == 0


def test_bad_task_files(run_cli, tmp_path):
    bad = tmp_path / "bad.txt"
    bad.write_text("# header\n~p0 U p1\n(p0 & \n")
    r = run_cli("closure", bad, "-o", tmp_path / "c.json")
    assert r.code == 2 and f"{bad}:3:" in r.err
    empty = tmp_path / "empty.txt"
    empty.write_text("# nothing\n\n")
    r = run_cli("closure", empty, "-o", tmp_path / "c.json")
    assert r.code == 2 and "no formulas" in r.err
    outside = tmp_path / "outside.txt"
    outside.write_text("~p0 U p7\n")
    r = run_cli("closure", outside, "--props", "p0..p5", "-o", tmp_path / "c.json")
    assert r.code == 2 and "p7" in r.err and f"{outside}:1:" in r.err
    unknown = tmp_path / "unknown.txt"
    unknown.write_text("p0 # p1\np0 $ p1\n")
    r = run_cli("closure", unknown, "-o", tmp_path / "c.json")
    assert r.code == 2 and f"{unknown}:2:4" in r.err
    assert not (tmp_path / "c.json").exists()
    assert not [p for p in tmp_path.iterdir() if ".tmp" in p.name]


def test_refuses_to_overwrite_an_input(run_cli, tmp_path):
    tasks = tmp_path / "t.txt"
    tasks.write_text("~p0 U p1\n")
    r = run_cli("closure", tasks, "-o", tasks, "--force")
    assert r.code == 2
    assert tasks.read_text() == "~p0 U p1\n"


@pytest.mark.parametrize("mode", ["exclusive", "all"])
def test_closure_from_stdin(run_cli, tmp_path, monkeypatch, mode):
    import io
    import sys

    monkeypatch.setattr(sys, "stdin", io.TextIOWrapper(io.BytesIO(b"F p0\n~p1 U p0\n")))
    out = tmp_path / "c.json"
    assert run_cli("closure", "-", "--assignments", mode, "-o", out).code == 0
    assert json.loads(out.read_text())["formulas"][:2] == ["F p0", "~p1 U p0"]
