"""`doppler merge`: the shard parts of a tiny sharded rollout merge into the unsharded results
(in any order given), and bad input is refused with one line naming the file, exit code 2 and
nothing at the output path."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest

from doppler_cli.artifacts import diff_artifacts, open_dataset, part_name
from doppler_cli.cli import main

ENV = "maze2d-medium"


def _cli(*args) -> int:
    return main([str(a) for a in args])


@pytest.fixture(scope="module")
def rollouts(tiny_run, tmp_path_factory):
    """The session's tiny models, 4 plan records, and their rollout (--perturb, batch 1):
    unsharded, in 3 shards (chunks 0 and 3, 1, 2), shard 1/3 of another --seed and shard 1/2."""
    import torch

    old = torch.get_num_threads()
    torch.set_num_threads(1)
    d = tmp_path_factory.mktemp("merge")
    tasks, run, plans = tiny_run["tasks"], tiny_run["run"], d / "plans.jsonl"
    rollout = ["rollout", plans, "--batch", 1, "--perturb", "--threads", 1, "--device", "cpu"]
    try:
        assert _cli("plan", "--ltl-file", tasks, "--env", ENV, "--models", run, "--starts", 2,
                    "--max-options", 6, "-o", plans) == 0
        assert _cli(*rollout, "-o", d / "all.zarr") == 0
        for i in range(3):
            assert _cli(*rollout, "--shard", f"{i}/3", "-o", d / "parts") == 0
        assert _cli(*rollout, "--shard", "1/3", "--seed", 5, "-o", d / "seed5") == 0
        assert _cli(*rollout, "--shard", "1/2", "-o", d / "halves") == 0
    finally:
        torch.set_num_threads(old)
    return {"all": d / "all.zarr", "parts": d / "parts",
            "part": [d / "parts" / part_name(i, 3) for i in range(3)],
            "seed5": d / "seed5" / part_name(1, 3), "half": d / "halves" / part_name(1, 2)}


def _hash(path: Path) -> str:
    with open_dataset(path) as ds:
        return ds.stored_content_hash


def test_merged_parts_equal_the_unsharded_rollout(rollouts, tmp_path, run_cli):
    with open_dataset(rollouts["all"]) as ds:
        assert len(ds["meta/episode_ends"]) == 4
        assert ds.attrs["perturbation_events"]  # renumbered by the merge: worth checking
    out = tmp_path / "merged.zarr"
    r = run_cli("merge", rollouts["parts"], "-o", out)
    assert r.code == 0, r.err
    (line,) = r.out.splitlines()  # one JSON summary line on stdout, the log on stderr
    summary = json.loads(line)
    assert summary == {"path": str(out), "parts": 3, "episodes": 4,
                       "content_hash": _hash(out)}
    assert "merge: 3 part(s), 4 episodes" in r.err
    result = diff_artifacts(out, rollouts["all"])
    assert result.equal, result.lines
    assert summary["content_hash"] == _hash(rollouts["all"])
    with open_dataset(out) as ds:
        assert ds.attrs["rollout"]["shard"] is None
        assert [i["path"] for i in ds.attrs["provenance"]["inputs"]] == \
            [str(p) for p in rollouts["part"]]
        assert ds.attrs["provenance"]["argv"][:2] == ["doppler", "merge"]


def test_part_order_on_the_command_line_does_not_matter(rollouts, tmp_path, run_cli):
    p0, p1, p2 = rollouts["part"]
    hashes = set()
    for k, order in enumerate([(p2, p0, p1), (p1, p2, p0)]):
        out = tmp_path / f"m{k}.zarr"
        r = run_cli("merge", *order, "-o", out)
        assert r.code == 0, r.err
        assert diff_artifacts(out, rollouts["all"]).equal
        hashes.add(json.loads(r.out)["content_hash"])
    assert hashes == {_hash(rollouts["all"])}


def test_the_library_function(rollouts, tmp_path):
    from doppler_cli.evaluation.merge import merge_rollout_parts

    out = tmp_path / "lib.zarr.zip"  # any dataset backend
    summary = merge_rollout_parts(reversed(rollouts["part"]), out)
    assert summary["parts"] == 3 and summary["episodes"] == 4
    assert diff_artifacts(out, rollouts["all"]).equal


def _refused(r, out: Path, names: str, *words: str) -> None:
    assert r.code == 2, (r.out, r.err)
    assert r.out == ""
    assert r.err.startswith("doppler: error: ") and r.err.count("\n") == 1, r.err
    assert names in r.err, r.err
    for w in words:
        assert w in r.err, r.err
    assert not out.exists()
    assert not [p for p in out.parent.iterdir() if p.name.startswith(f".{out.name}.")]


def test_a_missing_part_file(rollouts, tmp_path, run_cli):
    p0, p1, _ = rollouts["part"]
    gone = tmp_path / part_name(2, 3)
    out = tmp_path / "m.zarr"
    _refused(run_cli("merge", p0, p1, gone, "-o", out), out, str(gone), "no such file")


def test_a_missing_shard_index(rollouts, tmp_path, run_cli):
    p0, _, p2 = rollouts["part"]
    out = tmp_path / "m.zarr"
    _refused(run_cli("merge", p0, p2, "-o", out), out, str(rollouts["parts"]), "missing",
             part_name(1, 3))
    # a parts directory with a part missing (its shard job failed)
    parts = tmp_path / "parts"
    parts.mkdir()
    for p in (p0, p2):
        shutil.copytree(p, parts / p.name)
    _refused(run_cli("merge", parts, "-o", out), out, str(parts), "missing parts [1] of 3")


def test_a_shard_given_twice(rollouts, tmp_path, run_cli):
    p0, p1, p2 = rollouts["part"]
    out = tmp_path / "m.zarr"
    _refused(run_cli("merge", rollouts["parts"], p1, "-o", out), out, str(p1), "given twice")
    copy = tmp_path / "copy" / p1.name
    shutil.copytree(p1, copy)
    _refused(run_cli("merge", p0, p1, copy, p2, "-o", out), out, str(copy), "shard 1/3",
             str(p1))


def test_parts_of_another_shard_count(rollouts, tmp_path, run_cli):
    p0, _, p2 = rollouts["part"]
    out = tmp_path / "m.zarr"
    _refused(run_cli("merge", p0, rollouts["half"], p2, "-o", out), out, str(rollouts["half"]),
             "shard 1/2", "shard counts")


def test_parts_of_another_rollout(rollouts, tmp_path, run_cli):
    p0, _, p2 = rollouts["part"]
    out = tmp_path / "m.zarr"
    _refused(run_cli("merge", p0, rollouts["seed5"], p2, "-o", out), out,
             str(rollouts["seed5"]), "another rollout", "rollout.seed differ")


def test_parts_rolled_out_from_other_plans(rollouts, tmp_path, run_cli):
    import numpy as np

    from doppler_cli.artifacts import write_dataset

    p0, p1, p2 = rollouts["part"]
    with open_dataset(p1) as ds:
        arrays = {n: np.array(ds[n]) for n in ds.arrays}
        attrs = ds.attrs
    # the same settings, but the plan stream of its provenance has another content hash
    inputs = attrs["provenance"]["inputs"]
    inputs[0] = {**inputs[0], "content_hash": "sha256:" + "0" * 64}
    other = tmp_path / "other" / p1.name
    write_dataset(other, arrays, attrs)
    out = tmp_path / "m.zarr"
    _refused(run_cli("merge", p0, other, p2, "-o", out), out, str(other), "other plans")


def test_results_that_are_not_a_shard_part(rollouts, tmp_path, run_cli):
    out = tmp_path / "m.zarr"
    _refused(run_cli("merge", rollouts["all"], "-o", out), out, str(rollouts["all"]),
             "not a part")


def test_output_equal_to_an_input_is_never_overwritten(rollouts, run_cli):
    p0 = rollouts["part"][0]
    before = _hash(p0)
    for extra in ([], ["--force"]):
        r = run_cli("merge", rollouts["parts"], "-o", p0, *extra)
        assert r.code == 2 and r.err.count("\n") == 1 and str(p0) in r.err, r.err
        assert "is also an input" in r.err
        r = run_cli("merge", rollouts["parts"], "-o", rollouts["parts"], *extra)
        assert r.code == 2 and r.err.count("\n") == 1 and "is also an input" in r.err, r.err
        inside = p0 / "merged.zarr"
        r = run_cli("merge", rollouts["parts"], "-o", inside, *extra)
        assert r.code == 2 and r.err.count("\n") == 1 and "is inside the input" in r.err
        assert not inside.exists()
    assert _hash(p0) == before
    assert sorted(p.name for p in rollouts["parts"].iterdir()) == [p.name for p in
                                                                   rollouts["part"]]


def test_an_existing_output_needs_force(rollouts, tmp_path, run_cli):
    out = tmp_path / "m.zarr"
    out.mkdir()
    (out / "keep").write_text("x")
    r = run_cli("merge", rollouts["parts"], "-o", out)
    assert r.code == 2 and r.err.count("\n") == 1, r.err
    assert str(out) in r.err and "--force" in r.err
    assert (out / "keep").read_text() == "x"  # untouched
    r = run_cli("merge", rollouts["parts"], "-o", out, "--force")
    assert r.code == 0, r.err
    assert diff_artifacts(out, rollouts["all"]).equal


def test_a_failed_write_leaves_nothing_at_the_output(rollouts, tmp_path, run_cli, monkeypatch):
    from doppler_cli.artifacts import zarr_store

    def half_written(tmp, *args, **kwargs):
        (Path(tmp) / "data").mkdir()
        raise OSError("disk full")

    monkeypatch.setattr(zarr_store, "write_zarr", half_written)
    out = tmp_path / "m.zarr"
    r = run_cli("merge", rollouts["parts"], "-o", out)
    assert r.code == 1 and "disk full" in r.err
    assert not out.exists() and list(tmp_path.iterdir()) == []
