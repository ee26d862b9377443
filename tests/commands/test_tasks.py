"""Shipped task sets: `doppler tasks`, and task-file arguments that take a set's name."""

from __future__ import annotations

import json
import os
from pathlib import Path

import pytest

from doppler_cli.commands._tasks import TASKS_DIR, resolve_task_file, shipped_task_sets
from doppler_cli.errors import InputError

REPO = Path(__file__).resolve().parents[2]


def _formula_lines(path: Path) -> list[str]:
    """A task file's formulas by its definition: non-blank lines that are not comments."""
    return [t for t in path.read_text().splitlines() if t.strip() and not t.startswith("#")]


def test_the_task_sets_ship_inside_the_package_and_data_tasks_links_there():
    assert TASKS_DIR == REPO / "doppler_cli" / "tasks"
    link = REPO / "data" / "tasks"
    assert link.is_symlink() and os.readlink(link) == "../doppler_cli/tasks"
    assert sorted(p.name for p in link.iterdir()) == sorted(p.name for p in TASKS_DIR.iterdir())
    assert not (TASKS_DIR / "__init__.py").exists()  # data, not a module


def test_doppler_tasks_lists_every_shipped_set_with_its_number_of_tasks(run_cli):
    r = run_cli("tasks")
    assert r.code == 0, r.err
    rows = [line.split("\t") for line in r.out.splitlines()]
    files = sorted(TASKS_DIR.glob("*.txt"), key=lambda p: p.stem)  # by name
    assert [name for name, _ in rows] == [p.name[:-4] for p in files]
    assert [int(n) for _, n in rows] == [len(_formula_lines(p)) for p in files]
    assert "maze2d-until-test" in dict(rows)
    r = run_cli("tasks", "--paths")
    assert [Path(row.split("\t")[2]) for row in r.out.splitlines()] == files


def test_a_name_resolves_to_the_shipped_file_with_or_without_txt(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # no such files here
    path = str(TASKS_DIR / "maze2d-until-test.txt")
    assert resolve_task_file("maze2d-until-test") == path
    assert resolve_task_file("maze2d-until-test.txt") == path
    assert shipped_task_sets()["maze2d-until-test"] == Path(path)
    assert resolve_task_file("-") == "-"
    # a path (with a directory part) stays a path, for the reader to report
    assert resolve_task_file("sub/maze2d-until-test") == "sub/maze2d-until-test"


def test_a_path_that_exists_wins_over_a_name(run_cli, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    Path("maze2d-until-test").write_text("F p0\n")
    assert resolve_task_file("maze2d-until-test") == "maze2d-until-test"
    r = run_cli("closure", "maze2d-until-test", "--props", "p0", "-o", "-")
    assert r.code == 0, r.err
    assert json.loads(r.out)["formulas"][:1] == ["F p0"]


def test_closure_by_name_equals_closure_by_path(run_cli, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    by_path = run_cli("closure", TASKS_DIR / "pusht-until-train.txt", "--props", "p0..p3",
                      "-o", "a.json")
    by_name = run_cli("closure", "pusht-until-train", "--props", "p0..p3", "-o", "b.json")
    assert by_path.code == 0 and by_name.code == 0, by_name.err
    a, b = json.loads(Path("a.json").read_text()), json.loads(Path("b.json").read_text())
    assert a["content_hash"] == b["content_hash"]
    inp = b["provenance"]["inputs"][0]
    assert Path(inp["path"]) == TASKS_DIR / "pusht-until-train.txt"
    assert inp["content_hash"] == a["provenance"]["inputs"][0]["content_hash"]


def test_an_unknown_name_is_one_line_listing_the_sets_exit_2(run_cli, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    r = run_cli("closure", "maze2d-untill-test", "-o", "c.json")
    assert r.code == 2
    assert len(r.err.strip().splitlines()) == 1
    assert "maze2d-untill-test" in r.err
    assert all(name in r.err for name in shipped_task_sets())
    assert not Path("c.json").exists()
    with pytest.raises(InputError):
        resolve_task_file("nosuch")
    # an unknown file name is still the reader's "no such task file"
    r = run_cli("closure", "nosuch.txt", "-o", "c.json")
    assert r.code == 2 and "nosuch.txt: no such task file" in r.err


def test_plan_takes_a_shipped_set_by_name(run_cli, tiny_run, tmp_path, monkeypatch):
    """The records' task ids and split come from the set's name, as from its file."""
    monkeypatch.chdir(tmp_path)
    args = ["--env", tiny_run["env"], "--models", tiny_run["run"], "--tasks", 1, "--starts", 1,
            "--max-options", 2]
    by_name = run_cli("plan", "--ltl-file", "maze2d-until-test", *args, "-o", "a.jsonl")
    assert by_name.code == 0, by_name.err
    by_path = run_cli("plan", "--ltl-file", TASKS_DIR / "maze2d-until-test.txt", *args,
                      "-o", "b.jsonl")
    assert by_path.code == 0, by_path.err
    a, b = ([json.loads(x) for x in Path(f).read_text().splitlines()] for f in ("a.jsonl",
                                                                                 "b.jsonl"))
    assert [r["task"] for r in a[1:]] == ["maze2d-until-test:3"]  # lines 1-2 are comments
    assert a[1]["split"] == "test"
    assert [{k: v for k, v in r.items() if k != "provenance"} for r in a[1:]] == \
        [{k: v for k, v in r.items() if k != "provenance"} for r in b[1:]]
    assert Path(a[0]["provenance"]["inputs"][0]["path"]) == TASKS_DIR / "maze2d-until-test.txt"
