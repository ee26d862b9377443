"""Provenance fields and content hashes."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from doppler_cli import __version__
from doppler_cli.artifacts.hashing import content_hash_arrays, file_hash, json_content_hash
from doppler_cli.artifacts.provenance import finalize, make_provenance


def test_provenance_has_the_fields(tmp_path: Path) -> None:
    inp = tmp_path / "tasks.txt"
    inp.write_text("F p0\n")
    prov = make_provenance(argv=["doppler", "x"], seed=3, config={"k": (1, 2), "p": tmp_path},
                           inputs=[inp, "-"])
    for key in ("tool", "git", "argv", "seed", "config", "platform", "created", "inputs"):
        assert key in prov
    assert prov["tool"]["version"] == __version__
    assert set(prov["git"]) == {"commit", "dirty"}
    assert prov["argv"] == ["doppler", "x"] and prov["seed"] == 3
    assert prov["config"] == {"k": [1, 2], "p": str(tmp_path)}
    assert prov["created"].endswith("Z")
    assert prov["platform"]["python"] and "numpy" in prov["platform"]["libraries"]
    assert prov["inputs"][0] == {"path": str(inp), "content_hash": file_hash(inp)}
    assert prov["inputs"][1] == {"path": "-", "content_hash": None}
    assert finalize(prov, "sha256:x")["content_hash"] == "sha256:x"


def test_provenance_does_not_import_torch() -> None:
    if "torch" in sys.modules:  # another test imported it; the check is meaningless here
        return
    make_provenance(argv=[], seed=None, config={}, inputs=[])
    assert "torch" not in sys.modules


def test_array_hash_is_order_layout_and_byteorder_independent() -> None:
    a = np.arange(12, dtype=np.float32).reshape(3, 4)
    h = content_hash_arrays({"x": a, "y": np.array([1, 2])})
    assert h.startswith("sha256:")
    assert content_hash_arrays({"y": np.array([1, 2]), "x": np.asfortranarray(a)}) == h
    assert content_hash_arrays({"x": a.astype(">f4"), "y": np.array([1, 2])}) == h
    assert content_hash_arrays({"x": a.astype(np.float64), "y": np.array([1, 2])}) != h
    assert content_hash_arrays({"x": a.reshape(4, 3), "y": np.array([1, 2])}) != h
    assert content_hash_arrays({"z": a, "y": np.array([1, 2])}) != h
    # text arrays hash their strings, not their storage width
    assert content_hash_arrays({"t": np.array(["a", "bc"], dtype="<U9")}) == content_hash_arrays(
        {"t": np.array(["a", "bc"])}
    )


def test_json_hash_excludes_provenance() -> None:
    a = {"x": [1, 2], "provenance": {"created": "1"}}
    b = {"provenance": {"created": "2"}, "x": [1, 2]}
    assert json_content_hash(a) == json_content_hash(b)
    assert json_content_hash(a) != json_content_hash({"x": [1, 3]})


def test_file_hash_of_file_and_tree(tmp_path: Path) -> None:
    (tmp_path / "f").write_bytes(b"abc")
    assert file_hash(tmp_path / "f") == (
        "sha256:ba7816bf8f01cfea414140de5dae2223b00361a396177a9cb410ff61f20015ad"
    )
    d = tmp_path / "d"
    (d / "s").mkdir(parents=True)
    (d / "s" / "x").write_text("1")
    h = file_hash(d)
    (d / "s" / "x").write_text("2")
    assert file_hash(d) != h
