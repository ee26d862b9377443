"""Atomic outputs: no partial files, no temp files left, refuse/force overwrite."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from doppler_cli.artifacts.atomic import (
    atomic_output,
    atomic_write_json,
    atomic_write_text,
    check_not_input,
)
from doppler_cli.errors import InputError


def _leftovers(d: Path) -> list[str]:
    return sorted(p.name for p in d.iterdir() if p.name.startswith("."))


def test_clean_exit_renames_into_place(tmp_path: Path) -> None:
    out = tmp_path / "sub" / "a.txt"
    with atomic_output(out) as tmp:
        assert tmp.parent == out.parent and tmp.name.startswith(".a.txt.tmp-")
        tmp.write_text("hello")
        assert not out.exists()
    assert out.read_text() == "hello"
    assert _leftovers(out.parent) == []


def test_exception_leaves_no_partial_output(tmp_path: Path) -> None:
    out = tmp_path / "a.txt"
    with pytest.raises(RuntimeError), atomic_output(out) as tmp:
        tmp.write_text("partial")
        raise RuntimeError("boom")
    assert not out.exists()
    assert _leftovers(tmp_path) == []


def test_exception_keeps_existing_output(tmp_path: Path) -> None:
    out = tmp_path / "d"
    out.mkdir()
    (out / "old").write_text("old")
    with pytest.raises(KeyboardInterrupt), atomic_output(out, force=True, is_dir=True) as tmp:
        (tmp / "new").write_text("new")
        raise KeyboardInterrupt
    assert (out / "old").read_text() == "old"
    assert _leftovers(tmp_path) == []


def test_refuses_existing_without_force(tmp_path: Path) -> None:
    out = tmp_path / "a.txt"
    out.write_text("old")
    with pytest.raises(InputError) as err:
        atomic_write_text(out, "new")
    assert str(err.value) == f"{out}: exists (use --force to overwrite)"
    assert out.read_text() == "old"


def test_force_replaces_file_and_directory(tmp_path: Path) -> None:
    out = tmp_path / "a.txt"
    out.write_text("old")
    atomic_write_text(out, "new", force=True)
    assert out.read_text() == "new"
    d = tmp_path / "d"
    d.mkdir()
    (d / "old").write_text("x")
    with atomic_output(d, force=True, is_dir=True) as tmp:
        (tmp / "new").write_text("y")
    assert sorted(p.name for p in d.iterdir()) == ["new"]
    assert _leftovers(tmp_path) == []


def test_json_is_deterministic(tmp_path: Path) -> None:
    atomic_write_json(tmp_path / "a.json", {"b": 1, "a": [1.5, 2]})
    atomic_write_json(tmp_path / "b.json", {"a": [1.5, 2], "b": 1})
    text = (tmp_path / "a.json").read_text()
    assert text == (tmp_path / "b.json").read_text()
    assert text.endswith("\n") and json.loads(text) == {"a": [1.5, 2], "b": 1}


def test_dash_writes_stdout(capsys: pytest.CaptureFixture[str]) -> None:
    atomic_write_text("-", "to stdout\n")
    assert capsys.readouterr().out == "to stdout\n"


def test_check_not_input(tmp_path: Path) -> None:
    inp = tmp_path / "in.zarr"
    inp.mkdir()
    check_not_input(tmp_path / "out.zarr", [inp, "-"])
    with pytest.raises(InputError, match="is also an input"):
        check_not_input(tmp_path / "." / "in.zarr", [inp])
