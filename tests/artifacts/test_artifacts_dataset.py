"""The dataset layout in all backends: round trip, validation, corruption, add, concat."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import h5py
import numpy as np
import pytest
import zarr

from doppler_cli.artifacts.dataset import (
    SCHEMA_VERSION,
    add_arrays,
    concat_datasets,
    find_parts,
    open_dataset,
    part_name,
    validate,
    write_dataset,
)
from doppler_cli.artifacts.provenance import make_provenance
from doppler_cli.errors import InputError, WorkError

BACKENDS = [".zarr", ".zarr.zip", ".h5"]


def make_arrays(T: int = 12, seed: int = 0, ends: tuple[int, ...] = (5, 12)) -> dict[str, Any]:
    rng = np.random.default_rng(seed)
    return {
        "data/obs": rng.normal(size=(T, 4)).astype(np.float32),
        "data/action": rng.normal(size=(T, 2)).astype(np.float32),
        "data/sim_state": rng.normal(size=(T, 4)),
        "meta/episode_ends": np.array(ends, dtype=np.int64),
    }


def make_attrs(**extra: Any) -> dict[str, Any]:
    attrs = {
        "env_id": "maze2d-medium",
        "env_spec": {"obs_dim": 4, "act_dim": 2, "limits": (-1.0, 1.0)},
        "collector": {"name": "waypoint", "noise": 0.5},
        "provenance": make_provenance(argv=["doppler", "collect"], seed=0, config={}, inputs=[]),
    }
    attrs.update(extra)
    return attrs


def rollout_arrays() -> dict[str, Any]:
    arrays = make_arrays()
    arrays["data/labels"] = (np.arange(24).reshape(12, 2) % 2).astype(np.uint8)
    arrays["meta/task"] = np.array(["t0", "t1"])
    arrays["meta/formula"] = np.array(["~p3 U (p5 & (~p2 U p0))", "F \u00e9t\u00e9"])
    arrays["meta/verdict"] = np.array(["satisfied", "open"])
    arrays["meta/steps"] = np.array([5, 7], dtype=np.int64)
    arrays["meta/replans"] = np.array([1, 0], dtype=np.int64)
    arrays["meta/perturbations"] = np.array([0, 2], dtype=np.int64)
    return arrays


@pytest.mark.parametrize("suffix", BACKENDS)
def test_round_trip(tmp_path: Path, suffix: str) -> None:
    arrays = rollout_arrays()
    attrs = make_attrs(propositions=["p0", "p1"], regions={"p0": [1.0, 2.0, 0.25]})
    path = tmp_path / f"ds{suffix}"
    digest = write_dataset(path, arrays, attrs, chunk_rows=4)
    with open_dataset(path) as ds:
        validate(ds)
        assert ds.arrays == sorted(arrays)
        for name, arr in arrays.items():
            got = ds[name]
            assert got.shape == arr.shape
            if arr.dtype.kind == "U":
                assert got.dtype.kind == "U" and got.tolist() == arr.tolist()
                assert ds.is_text(name)
            else:
                assert got.dtype == arr.dtype and np.array_equal(got, arr)
                assert got.tobytes() == arr.tobytes()
        assert ds.attrs["schema_version"] == SCHEMA_VERSION
        assert ds.attrs["env_spec"] == {"obs_dim": 4, "act_dim": 2, "limits": [-1.0, 1.0]}
        assert ds.attrs["propositions"] == ["p0", "p1"]
        assert ds.attrs["content_hash"] == digest == ds.content_hash()
        assert ds.attrs["provenance"]["content_hash"] == digest
        assert ds.n_steps == 12 and ds.n_episodes == 2
        assert ds.episode_slices() == [slice(0, 5), slice(5, 12)]
        assert ds["data/obs"] is ds["data/obs"]  # cached
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]


def test_same_content_same_hash_across_backends(tmp_path: Path) -> None:
    hashes = set()
    for i, suffix in enumerate(BACKENDS):
        # provenance differs (time, argv) but is not part of the content hash
        attrs = make_attrs(propositions=["p0", "p1"])
        attrs["provenance"]["argv"] = [f"run{i}"]
        hashes.add(write_dataset(tmp_path / f"a{suffix}", rollout_arrays(), attrs))
        with open_dataset(tmp_path / f"a{suffix}") as ds:
            hashes.add(ds.content_hash())
    assert len(hashes) == 1


def test_zip_and_h5_bytes_are_reproducible(tmp_path: Path) -> None:
    attrs = make_attrs()
    for suffix in (".zarr.zip", ".h5"):
        write_dataset(tmp_path / f"a{suffix}", make_arrays(), attrs)
        write_dataset(tmp_path / f"b{suffix}", make_arrays(), attrs)
        assert (tmp_path / f"a{suffix}").read_bytes() == (tmp_path / f"b{suffix}").read_bytes()


def test_zarr_is_format_2_for_replaybuffer_readers(tmp_path: Path) -> None:
    write_dataset(tmp_path / "a.zarr", make_arrays(), make_attrs())
    assert (tmp_path / "a.zarr" / ".zgroup").exists()
    assert (tmp_path / "a.zarr" / "meta" / "episode_ends" / ".zarray").exists()


def test_unknown_suffix(tmp_path: Path) -> None:
    with pytest.raises(InputError, match=r"\.zarr, \.zarr\.zip, \.h5, \.hdf5"):
        write_dataset(tmp_path / "a.npz", make_arrays(), make_attrs())
    with pytest.raises(InputError, match="unsupported dataset suffix"):
        open_dataset(tmp_path / "a.csv")


def test_missing_path(tmp_path: Path) -> None:
    with pytest.raises(InputError, match="no such file"):
        open_dataset(tmp_path / "nope.h5")


def test_refuse_overwrite_and_force(tmp_path: Path) -> None:
    for suffix in BACKENDS:
        path = tmp_path / f"a{suffix}"
        write_dataset(path, make_arrays(seed=1), make_attrs())
        with pytest.raises(InputError, match="exists"):
            write_dataset(path, make_arrays(seed=2), make_attrs())
        new = write_dataset(path, make_arrays(seed=2), make_attrs(), force=True)
        with open_dataset(path) as ds:
            assert ds.content_hash() == new
            np.testing.assert_array_equal(ds["data/obs"], make_arrays(seed=2)["data/obs"])
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]


def test_writer_failure_leaves_nothing(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from doppler_cli.artifacts import zarr_store

    def broken(target: Path, *args: Any, **kwargs: Any) -> None:
        (Path(target) / "junk").write_text("partial")
        raise OSError("disk full")

    write_dataset(tmp_path / "keep.zarr", make_arrays(), make_attrs())
    monkeypatch.setattr(zarr_store, "_write_group", broken)
    path = tmp_path / "a.zarr"
    # The environment's failure is reported against the output, not its hidden temporary.
    with pytest.raises(WorkError, match=f"cannot write {path}: disk full"):
        write_dataset(path, make_arrays(), make_attrs())
    with pytest.raises(WorkError, match="cannot write .*keep.zarr: disk full"):
        write_dataset(tmp_path / "keep.zarr", make_arrays(seed=5), make_attrs(), force=True)
    assert not path.exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["keep.zarr"]
    with open_dataset(tmp_path / "keep.zarr") as ds:
        validate(ds)


def test_writer_refuses_invalid_layout(tmp_path: Path) -> None:
    arrays = make_arrays()
    arrays["data/obs"] = arrays["data/obs"].astype(np.float64)
    with pytest.raises(WorkError, match="data/obs: expected dtype float32"):
        write_dataset(tmp_path / "a.h5", arrays, make_attrs())
    assert not (tmp_path / "a.h5").exists()


def _bad(**changes: Any) -> dict[str, Any]:
    arrays = make_arrays()
    for k, v in changes.items():
        name = k.replace("__", "/")
        if v is None:
            del arrays[name]
        else:
            arrays[name] = v
    return arrays


BAD_CASES = {
    "missing": (_bad(data__action=None), {}, "data/action: missing required array"),
    "ndim": (_bad(data__obs=np.zeros(12, np.float32)), {}, "data/obs: expected 2-D"),
    "dtype": (_bad(data__sim_state=np.zeros((12, 4), np.float32)), {},
              "data/sim_state: expected dtype float64, got float32"),
    "ends_dtype": (_bad(meta__episode_ends=np.array([5, 12], np.int32)), {},
                   "meta/episode_ends: expected dtype int64"),
    "T_mismatch": (_bad(data__action=np.zeros((11, 2), np.float32)), {},
                   "data/action: has 11 rows but data/obs has 12"),
    "ends_empty": (_bad(meta__episode_ends=np.zeros(0, np.int64)), {},
                   "meta/episode_ends: is empty"),
    "ends_not_increasing": (_bad(meta__episode_ends=np.array([5, 5, 12])), {},
                            "meta/episode_ends: not strictly increasing at index 1"),
    "ends_not_positive": (_bad(meta__episode_ends=np.array([0, 12])), {},
                          "meta/episode_ends: must be positive"),
    "ends_last": (_bad(meta__episode_ends=np.array([5, 10])), {},
                  "meta/episode_ends: last value 10 != T = 12"),
    "labels_shape": (_bad(data__labels=np.zeros((12, 3), np.uint8)), {"propositions": ["a", "b"]},
                     r"data/labels: shape \(12, 3\) but expected \(T, len\(propositions\)\)"),
    "labels_no_props": (_bad(data__labels=np.zeros((12, 2), np.uint8)), {},
                        "propositions: attr missing"),
    "schema_unknown": (make_arrays(), {"schema_version": "doppler.dataset/9"},
                       "schema_version: unknown 'doppler.dataset/9'"),
}


@pytest.mark.parametrize("case", sorted(BAD_CASES))
@pytest.mark.parametrize("suffix", [".zarr", ".h5"])
def test_validation_errors(tmp_path: Path, case: str, suffix: str) -> None:
    arrays, extra, message = BAD_CASES[case]
    path = tmp_path / f"bad{suffix}"
    write_dataset(path, arrays, make_attrs(**extra), check=False)
    with open_dataset(path) as ds, pytest.raises(InputError, match=message) as err:
        validate(ds)
    assert str(err.value).startswith(f"{path}: ")


def test_missing_schema_version(tmp_path: Path) -> None:
    path = tmp_path / "a.h5"
    write_dataset(path, make_arrays(), make_attrs())
    with h5py.File(path, "r+") as f:
        del f.attrs["schema_version"]
    with open_dataset(path) as ds, pytest.raises(InputError, match="schema_version: missing"):
        validate(ds)


def test_hand_edited_dataset_fails_hash_check(tmp_path: Path) -> None:
    path = tmp_path / "a.zarr"
    write_dataset(path, make_arrays(), make_attrs())
    g = zarr.open_group(str(path), mode="r+")
    g["data/obs"][3, 1] = 99.0
    with open_dataset(path) as ds, pytest.raises(InputError, match="content_hash: stored") as err:
        validate(ds)
    assert str(path) in str(err.value)
    with open_dataset(path) as ds:
        validate(ds, check_hash=False)


def test_truncated_zip_is_input_error(tmp_path: Path) -> None:
    path = tmp_path / "a.zarr.zip"
    write_dataset(path, make_arrays(T=200, ends=(100, 200)), make_attrs())
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    with pytest.raises(InputError, match="not a readable dataset") as err:
        open_dataset(path)
    assert str(err.value).startswith(f"{path}: ")


def test_garbage_h5_is_input_error(tmp_path: Path) -> None:
    path = tmp_path / "a.h5"
    path.write_bytes(np.random.default_rng(0).bytes(4096))
    with pytest.raises(InputError, match=f"{path}: not a readable dataset"):
        open_dataset(path)


def test_empty_and_damaged_zarr_dir(tmp_path: Path) -> None:
    empty = tmp_path / "empty.zarr"
    empty.mkdir()
    with pytest.raises(InputError, match="not a readable dataset"):
        open_dataset(empty)
    path = tmp_path / "a.zarr"
    write_dataset(path, make_arrays(), make_attrs())
    (path / "data" / "obs" / "0.0").write_bytes(b"garbage, not blosc")
    with open_dataset(path) as ds, pytest.raises(InputError, match="not a readable dataset"):
        ds["data/obs"]
    (path / "data" / "obs" / ".zarray").write_text("{not json")
    with pytest.raises(InputError, match="not a readable dataset"):
        open_dataset(path)


@pytest.mark.parametrize("suffix", BACKENDS)
def test_add_arrays(tmp_path: Path, suffix: str) -> None:
    path = tmp_path / f"a{suffix}"
    old = write_dataset(path, make_arrays(), make_attrs())
    labels = np.zeros((12, 3), np.uint8)
    labels[4, 1] = 1
    label_prov = make_provenance(argv=["doppler", "label"], seed=None, config={}, inputs=[])
    new = add_arrays(path, {"data/labels": labels},
                     {"propositions": ["p0", "p1", "p2"], "regions": {"p0": [0, 0, 1]},
                      "provenance": label_prov})
    assert new != old
    with open_dataset(path) as ds:
        validate(ds)
        assert ds.content_hash() == new
        np.testing.assert_array_equal(ds["data/labels"], labels)
        assert ds.attrs["propositions"] == ["p0", "p1", "p2"]
        assert ds.attrs["provenance"]["argv"] == ["doppler", "label"]
        assert ds.attrs["provenance"]["previous"]["argv"] == ["doppler", "collect"]
        np.testing.assert_array_equal(ds["data/obs"], make_arrays()["data/obs"])
    with pytest.raises(InputError, match="data/labels: already in the dataset"):
        add_arrays(path, {"data/labels": labels}, {})
    labels[0, 0] = 1
    add_arrays(path, {"data/labels": labels}, {}, force=True)
    with open_dataset(path) as ds:
        assert ds["data/labels"][0, 0] == 1
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]


def test_add_arrays_rejects_bad_labels(tmp_path: Path) -> None:
    path = tmp_path / "a.zarr"
    old = write_dataset(path, make_arrays(), make_attrs())
    with pytest.raises(WorkError, match="data/labels"):
        add_arrays(path, {"data/labels": np.zeros((12, 2), np.uint8)}, {"propositions": ["a"]})
    with open_dataset(path) as ds:
        assert ds.content_hash() == old and "data/labels" not in ds


def test_concat_parts(tmp_path: Path) -> None:
    parts_dir = tmp_path / "parts"
    a = make_arrays(T=12, seed=1, ends=(5, 12))
    b = make_arrays(T=7, seed=2, ends=(3, 4, 7))
    a["meta/task"], b["meta/task"] = np.array(["x", "y"]), np.array(["long name", "z", "w"])
    write_dataset(parts_dir / part_name(1, 2), b, make_attrs())
    write_dataset(parts_dir / part_name(0, 2), a, make_attrs())
    parts = find_parts(parts_dir)
    assert [p.name for p in parts] == ["part-0000-of-0002.zarr", "part-0001-of-0002.zarr"]
    merged = concat_datasets(parts)
    np.testing.assert_array_equal(merged["meta/episode_ends"], [5, 12, 15, 16, 19])
    np.testing.assert_array_equal(merged["data/obs"], np.concatenate([a["data/obs"],
                                                                      b["data/obs"]]))
    assert merged["meta/task"].tolist() == ["x", "y", "long name", "z", "w"]
    write_dataset(tmp_path / "all.h5", merged, make_attrs())


def test_find_parts_reports_missing(tmp_path: Path) -> None:
    write_dataset(tmp_path / part_name(0, 3), make_arrays(), make_attrs())
    write_dataset(tmp_path / part_name(2, 3), make_arrays(), make_attrs())
    with pytest.raises(InputError, match=r"missing parts \[1\] of 3"):
        find_parts(tmp_path)


def test_concat_mismatched_parts(tmp_path: Path) -> None:
    a = make_arrays()
    b = make_arrays()
    b["data/obs"] = np.zeros((12, 5), np.float32)
    write_dataset(tmp_path / "a.zarr", a, make_attrs())
    write_dataset(tmp_path / "b.zarr", b, make_attrs())
    with pytest.raises(InputError, match="data/obs: shape"):
        concat_datasets([tmp_path / "a.zarr", tmp_path / "b.zarr"])


def test_h5_attrs_are_json_strings(tmp_path: Path) -> None:
    path = tmp_path / "a.h5"
    write_dataset(path, make_arrays(), make_attrs())
    with h5py.File(path, "r") as f:
        assert json.loads(f.attrs["env_spec"])["obs_dim"] == 4
