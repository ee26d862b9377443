"""``diff``: equal across backends, numeric summaries, provenance listed but not counted."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from doppler_cli.artifacts.dataset import write_dataset
from doppler_cli.artifacts.diff import detect_kind, diff_artifacts
from doppler_cli.artifacts.jsonl import provenance_record, write_jsonl
from doppler_cli.artifacts.provenance import make_provenance
from doppler_cli.errors import InputError


def arrays(seed: int = 0) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(seed)
    return {
        "data/obs": rng.normal(size=(1000, 4)).astype(np.float32),
        "data/action": rng.normal(size=(1000, 2)).astype(np.float32),
        "data/sim_state": rng.normal(size=(1000, 4)),
        "meta/episode_ends": np.array([400, 1000], np.int64),
        "meta/task": np.array(["a", "b"]),
    }


def attrs(argv: str = "x") -> dict:
    prov = make_provenance(argv=[argv], seed=0, config={"n": 1}, inputs=[])
    return {"env_id": "maze2d-medium", "env_spec": {"d": 4}, "provenance": prov}


def test_equal_across_backends_with_provenance_differences(tmp_path: Path) -> None:
    write_dataset(tmp_path / "a.zarr", arrays(), attrs("first run"))
    write_dataset(tmp_path / "b.h5", arrays(), attrs("second run"))
    r = diff_artifacts(tmp_path / "a.zarr", tmp_path / "b.h5")
    assert r.equal and r.kind == "dataset"
    assert "= data/obs (1000, 4) float32" in r.lines
    assert "= meta/task (2,) str" in r.lines
    assert any(line.startswith("~ provenance.argv") for line in r.lines)
    assert not any(line.startswith("!") for line in r.lines)


def test_one_changed_element_is_reported(tmp_path: Path) -> None:
    a = arrays()
    write_dataset(tmp_path / "a.zarr.zip", a, attrs())
    b = arrays()
    b["data/action"][5, 1] += 0.125
    write_dataset(tmp_path / "b.zarr", b, attrs())
    r = diff_artifacts(tmp_path / "a.zarr.zip", tmp_path / "b.zarr")
    assert not r.equal
    assert "! data/action: 1 of 2000 elements differ, max |Δ| 0.125 at [5, 1]" in r.lines
    assert "= data/obs (1000, 4) float32" in r.lines
    assert any(line.startswith("! content_hash") for line in r.lines)


def test_array_only_in_one_and_attr_difference(tmp_path: Path) -> None:
    a = arrays()
    write_dataset(tmp_path / "a.h5", a, attrs())
    b = dict(a)
    b["data/labels"] = np.zeros((1000, 1), np.uint8)
    at = attrs()
    at["propositions"] = ["p0"]
    at["env_id"] = "maze2d-large"
    write_dataset(tmp_path / "b.h5", b, at)
    r = diff_artifacts(tmp_path / "a.h5", tmp_path / "b.h5")
    assert not r.equal
    assert "+ data/labels only in B" in r.lines
    assert "+ attrs.propositions only in B" in r.lines
    assert '! attrs.env_id: "maze2d-medium" != "maze2d-large"' in r.lines


def test_text_array_difference(tmp_path: Path) -> None:
    a, b = arrays(), arrays()
    b["meta/task"] = np.array(["a", "c"])
    write_dataset(tmp_path / "a.zarr", a, attrs())
    write_dataset(tmp_path / "b.zarr", b, attrs())
    r = diff_artifacts(tmp_path / "a.zarr", tmp_path / "b.zarr")
    assert "! meta/task: 1 of 2 elements differ, first at [1]" in r.lines


def test_closures(tmp_path: Path) -> None:
    base = {"schema": "doppler.closure/1", "formulas": ["p0", "true"],
            "table": [[1, 0], [1, 1]], "provenance": {"created": "1"}}
    (tmp_path / "a.json").write_text(json.dumps(base))
    (tmp_path / "b.json").write_text(json.dumps({**base, "provenance": {"created": "2"}}))
    changed = {**base, "table": [[1, 0], [0, 1]]}
    (tmp_path / "c.json").write_text(json.dumps(changed))
    assert detect_kind(tmp_path / "a.json") == "closure"
    r = diff_artifacts(tmp_path / "a.json", tmp_path / "b.json")
    assert r.equal and r.kind == "closure"
    assert "~ provenance.created: \"1\" -> \"2\"" in r.lines
    r = diff_artifacts(tmp_path / "a.json", tmp_path / "c.json")
    assert not r.equal
    assert any("table" in line and "1 of 4 elements differ" in line for line in r.lines)


def test_task_files(tmp_path: Path) -> None:
    (tmp_path / "a.txt").write_text("# train\nF p0\n\n~p1 U p2\n")
    (tmp_path / "b.txt").write_text("F  p0   # first\n~p1 U p2\n")
    (tmp_path / "c.txt").write_text("F p0\nG ~p3\n")
    r = diff_artifacts(tmp_path / "a.txt", tmp_path / "b.txt")
    assert r.equal and r.kind == "tasks"
    r = diff_artifacts(tmp_path / "a.txt", tmp_path / "c.txt")
    assert not r.equal
    assert "- A:4: ~p1 U p2" in r.lines and "+ B:2: G ~p3" in r.lines


def test_jsonl_streams(tmp_path: Path) -> None:
    recs = [{"task": 0, "states": [[0.0, 1.0], [0.5, 1.5]], "verdict": "satisfied"}]
    write_jsonl(tmp_path / "a.jsonl", recs, first=provenance_record({"argv": ["a"]}))
    write_jsonl(tmp_path / "b.jsonl", recs, first=provenance_record({"argv": ["b"]}))
    r = diff_artifacts(tmp_path / "a.jsonl", tmp_path / "b.jsonl")
    assert r.equal and r.kind == "jsonl"
    assert any(line.startswith("~ provenance.argv") for line in r.lines)
    other = [{**recs[0], "states": [[0.0, 1.0], [0.5, 1.25]]}, {"task": 1}]
    write_jsonl(tmp_path / "c.jsonl", other)
    r = diff_artifacts(tmp_path / "a.jsonl", tmp_path / "c.jsonl")
    assert not r.equal
    assert "! records: 1 in A, 2 in B" in r.lines
    assert any("states: 1 of 4 elements differ, max |Δ| 0.25 at [1, 1]" in x for x in r.lines)
    assert "+ record 1 (line 2) only in B" in r.lines


def test_checkpoints(tmp_path: Path) -> None:
    torch = pytest.importorskip("torch")
    sd = {"net.weight": torch.arange(6, dtype=torch.float32).reshape(2, 3),
          "net.bias": torch.zeros(2)}
    ckpt = {"config": {"dim": 32}, "model": sd, "provenance": {"created": "1"}}
    torch.save(ckpt, tmp_path / "a.pt")
    torch.save({**ckpt, "provenance": {"created": "2"}}, tmp_path / "b.pt")
    r = diff_artifacts(tmp_path / "a.pt", tmp_path / "b.pt")
    assert r.equal and r.kind == "checkpoint"
    assert "= 2 tensors equal" in r.lines
    sd2 = {k: v.clone() for k, v in sd.items()}
    sd2["net.weight"][1, 2] = -1.0
    torch.save({**ckpt, "model": sd2, "config": {"dim": 16}}, tmp_path / "c.pt")
    r = diff_artifacts(tmp_path / "a.pt", tmp_path / "c.pt")
    assert not r.equal
    assert "! model.net.weight: 1 of 6 elements differ, max |Δ| 6 at [1, 2]" in r.lines
    assert "! config.dim: 32 != 16" in r.lines
    (tmp_path / "bad.pt").write_bytes(b"PK\x03\x04garbage")
    with pytest.raises(InputError, match="not a readable checkpoint"):
        diff_artifacts(tmp_path / "a.pt", tmp_path / "bad.pt")


def test_mismatched_kinds_and_missing(tmp_path: Path) -> None:
    write_dataset(tmp_path / "a.zarr", arrays(), attrs())
    (tmp_path / "t.txt").write_text("F p0\n")
    with pytest.raises(InputError, match="cannot compare a dataset"):
        diff_artifacts(tmp_path / "a.zarr", tmp_path / "t.txt")
    with pytest.raises(InputError, match="no such file"):
        diff_artifacts(tmp_path / "a.zarr", tmp_path / "nope.h5")


def test_array_summary_nan_handling() -> None:
    from doppler_cli.artifacts.diff import array_summary

    a = np.array([1.0, np.nan, 3.0, 4.0])
    assert array_summary(a, a.copy()) is None  # NaN in both is no difference
    b = np.array([1.0, 2.0, 3.5, 4.0])
    assert array_summary(a, b) == (
        "2 of 4 elements differ, max |Δ| 0.5 at [2], first at [1], 1 NaN on one side only"
    )
