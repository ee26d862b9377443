"""JSON-lines streams: atomic files, stdout, precise floats, errors with line numbers."""

from __future__ import annotations

import io
import json
from pathlib import Path

import numpy as np
import pytest

from doppler_cli.artifacts.jsonl import (
    dumps_record,
    is_provenance_record,
    provenance_record,
    read_jsonl,
    write_jsonl,
)
from doppler_cli.errors import InputError


def test_round_trip_with_header(tmp_path: Path) -> None:
    path = tmp_path / "plans.jsonl"
    x = np.float32(0.1)
    recs = [{"task": 0, "states": np.array([[x, 2.0]], np.float32), "seed": np.int64(3)},
            {"task": 1, "states": [], "verdict": "open"}]
    n = write_jsonl(path, recs, first=provenance_record({"seed": 1}))
    assert n == 2
    got = list(read_jsonl(path))
    assert got[0] == (1, {"provenance": {"seed": 1}}) and is_provenance_record(got[0][1])
    assert [r for _, r in read_jsonl(path, skip_provenance=True)][0]["seed"] == 3
    value = got[1][1]["states"][0][0]
    assert np.float32(value) == x and value == float(x)  # full precision, no rounding


def test_writer_failure_leaves_nothing(tmp_path: Path) -> None:
    path = tmp_path / "plans.jsonl"

    def records():
        yield {"a": 1}
        raise RuntimeError("planner crashed")

    with pytest.raises(RuntimeError):
        write_jsonl(path, records())
    assert list(tmp_path.iterdir()) == []


def test_refuses_existing(tmp_path: Path) -> None:
    path = tmp_path / "a.jsonl"
    write_jsonl(path, [{"a": 1}])
    with pytest.raises(InputError, match="exists"):
        write_jsonl(path, [{"a": 2}])
    write_jsonl(path, [{"a": 2}], force=True)
    assert [r for _, r in read_jsonl(path)] == [{"a": 2}]


def test_stdout_and_stdin(capsys: pytest.CaptureFixture[str],
                          monkeypatch: pytest.MonkeyPatch) -> None:
    write_jsonl("-", [{"a": 1}, {"b": [1.5]}])
    out = capsys.readouterr().out
    assert out == '{"a":1}\n{"b":[1.5]}\n'
    monkeypatch.setattr("sys.stdin", io.StringIO(out + "\n"))
    assert list(read_jsonl("-")) == [(1, {"a": 1}), (2, {"b": [1.5]})]


def test_bad_lines(tmp_path: Path) -> None:
    path = tmp_path / "a.jsonl"
    path.write_text('{"a": 1}\n\n{"a": \n')
    with pytest.raises(InputError) as err:
        list(read_jsonl(path))
    assert str(err.value).startswith(f"{path}:3: invalid JSON (")
    path.write_text('{"a": 1}\n[1, 2]\n')
    with pytest.raises(InputError, match=":2: expected a JSON object"):
        list(read_jsonl(path))
    with pytest.raises(InputError, match="no such file"):
        list(read_jsonl(tmp_path / "missing.jsonl"))


def test_dumps_record_is_one_line() -> None:
    line = dumps_record({"formula": "a\nb", "x": np.arange(3)})
    assert "\n" not in line and json.loads(line) == {"formula": "a\nb", "x": [0, 1, 2]}
