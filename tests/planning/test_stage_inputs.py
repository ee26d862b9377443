"""The plan and rollout stages' input handling without models: flag values, the plan stream
reader (whole or as it comes, shards, duplicates) and the resume store's damaged chunks."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from doppler_cli.errors import InputError
from doppler_cli.ltl import parse
from doppler_cli.planning.checks import check_finite, check_seed
from doppler_cli.planning.plan_stage import PlanSettings
from doppler_cli.planning.plan_stream import PlanStream
from doppler_cli.planning.planner import EpisodeResult, EpisodeSpec
from doppler_cli.planning.results import ChunkStore
from doppler_cli.planning.rollout_stage import RolloutSettings, perturb_config


@pytest.mark.parametrize("value", [-1.0, -1e-9, math.nan, math.inf, -math.inf])
def test_a_weight_must_be_a_finite_number_at_least_zero(value):
    with pytest.raises(InputError, match="--zeta"):
        check_finite("--zeta", value, low=0.0)
    with pytest.raises(InputError, match="--zeta"):
        PlanSettings(zeta=value).check()


def test_zero_and_positive_weights_pass():
    assert check_finite("--zeta", 0.0, low=0.0) == 0.0
    PlanSettings(zeta=0.0).check()
    PlanSettings(zeta=3.5).check()


@pytest.mark.parametrize(("settings", "flag"), [
    (PlanSettings(seed=-1), "--seed"),
    (PlanSettings(starts_seed=-2), "--starts-seed"),
    (PlanSettings(starts=0), "--starts"),
    (PlanSettings(m=0), "--samples"),
    (PlanSettings(batch=0), "--batch"),
    (PlanSettings(max_steps=0), "--max-steps"),
    (PlanSettings(mode="rollout"), "--mode"),
    (RolloutSettings(control_noise=math.nan), "--control-noise"),
    (RolloutSettings(control_noise=-0.1), "--control-noise"),
    (RolloutSettings(seed=-1), "--seed"),
    (RolloutSettings(batch=0), "--batch"),
])
def test_each_numeric_flag_refuses_what_it_cannot_mean(settings, flag):
    with pytest.raises(InputError, match=flag):
        settings.check()


@pytest.mark.parametrize("near", [math.nan, -0.1, 1.5])
def test_perturb_near_is_a_probability(near):
    with pytest.raises(InputError, match="--perturb-near"):
        perturb_config(near=near)


def test_seeds_are_non_negative():
    check_seed("--seed", 0)
    check_seed("--seed", None)
    with pytest.raises(InputError):
        check_seed("--seed", -1)


# -- the plan stream ----------------------------------------------------------------------------
def _record(task: str, start_index: int = 0, formula: str = "F p3", **over) -> dict:
    rec = {"task": task, "formula": formula, "env": "maze2d-medium", "start": [0.1, 0.2],
           "seed": 0, "method": "doppler", "models": {"diffusion": {"path": "d.pt"}},
           "start_index": start_index, "settings": {"m": 4}, "planner": {"batch": 2}}
    rec.update(over)
    return rec


def _write(path, records) -> str:
    path.write_text("".join(json.dumps(r) + "\n" for r in records), encoding="utf-8")
    return str(path)


PROPS = [f"p{i}" for i in range(6)]


def test_a_file_stream_is_checked_whole_before_anything_runs(tmp_path):
    good = [_record(f"t:{i}") for i in range(3)]
    path = _write(tmp_path / "p.jsonl", [*good, _record("t:9", formula="F p9")])
    stream = PlanStream([path])
    assert stream.whole
    with pytest.raises(InputError, match=r"p\.jsonl:4: formula uses p9"):
        stream.select(propositions=PROPS, batch=1, shard=None)  # raises here, not lazily


def test_a_pipe_is_read_as_it_comes_and_complete_only_at_its_end(tmp_path, monkeypatch):
    import os

    r, w = os.pipe()
    data = "".join(json.dumps(_record(f"t:{i}")) + "\n" for i in range(3)).encode()
    os.write(w, data)
    os.close(w)
    monkeypatch.setattr("sys.stdin", os.fdopen(r))
    stream = PlanStream(["-"])
    assert not stream.whole
    it = iter(stream.select(propositions=PROPS, batch=1, shard=None))
    assert next(it).task == "t:0" and not stream.complete
    assert [x.task for x in it] == ["t:1", "t:2"] and stream.complete


def test_shards_take_whole_chunks_and_an_empty_shard_is_refused(tmp_path):
    path = _write(tmp_path / "p.jsonl", [_record(f"t:{i}") for i in range(5)])
    # chunks of 2: [0 1] [2 3] [4]; shard 1/2 takes chunk 1
    assert [x.task for x in PlanStream([path]).select(propositions=PROPS, batch=2,
                                                      shard=(1, 2))] == ["t:2", "t:3"]
    assert [x.task for x in PlanStream([path]).select(propositions=PROPS, batch=2,
                                                      shard=(0, 2))] == ["t:0", "t:1", "t:4"]
    with pytest.raises(InputError, match="empty shard"):
        PlanStream([path]).select(propositions=PROPS, batch=2, shard=(3, 4))


def test_an_episode_twice_or_a_mixed_stream_is_refused_at_its_line(tmp_path):
    path = _write(tmp_path / "p.jsonl", [_record("t:1"), _record("t:2"), _record("t:1")])
    with pytest.raises(InputError, match=r"p\.jsonl:3: episode t:1#0 appears twice"):
        PlanStream([path]).select(propositions=PROPS, batch=1, shard=None)
    path = _write(tmp_path / "q.jsonl", [_record("t:1"), _record("t:2", method="diffuser")])
    with pytest.raises(InputError, match=r"q\.jsonl:2: record's method"):
        PlanStream([path]).select(propositions=PROPS, batch=1, shard=None)


def test_an_empty_stream_and_a_negative_seed_are_refused(tmp_path):
    with pytest.raises(InputError, match="empty plan stream"):
        PlanStream([_write(tmp_path / "e.jsonl", [])])
    with pytest.raises(InputError, match=r"n\.jsonl:1: seed: expected an integer >= 0"):
        PlanStream([_write(tmp_path / "n.jsonl", [_record("t:1", seed=-1)])])


# -- the resume store ---------------------------------------------------------------------------
def _result(key: str, n: int) -> EpisodeResult:
    spec = EpisodeSpec(key=key, task=key.split("#")[0], formula=parse("F p3"),
                       start=np.zeros(4), seed=0)
    rows = np.arange((n + 1) * 4, dtype=np.float32).reshape(n + 1, 4)
    return EpisodeResult(
        spec=spec, obs=rows, action=np.zeros((n + 1, 2), np.float32),
        labels=np.zeros((n + 1, 6), np.uint8), perturbed=np.zeros(n + 1, np.uint8),
        sim_state=rows.astype(np.float64), end="open", verdict="violated", steps=n,
        final_formula="F p3", end_limit="open", verdict_limit="violated", steps_limit=n,
        decision_steps=[0], scores=[0.5], perturbations=[])


def test_a_stored_chunk_loads_as_it_was_saved(tmp_path):
    store = ChunkStore(tmp_path / "r.zarr", {"a": 1})
    assert store.open(resume=False) == 0 and store.created
    results = [_result("t:1#0", 3), _result("t:2#0", 5)]
    store.save(0, results)
    back = store.load(0, [r.spec for r in results])
    assert back is not None
    for a, b in zip(results, back, strict=True):
        assert np.array_equal(a.obs, b.obs) and np.array_equal(a.sim_state, b.sim_state)
        assert (a.steps, a.verdict, a.scores) == (b.steps, b.verdict, b.scores)
    # other episodes in that chunk now: rerun it
    assert store.load(0, [results[1].spec, results[0].spec]) is None
    again = ChunkStore(tmp_path / "r.zarr", {"a": 1})
    assert again.open(resume=True) == 1 and not again.created  # kept, not made


@pytest.mark.parametrize("damage", ["truncate-npz", "empty-npz", "truncate-json",
                                    "json-not-a-list"])
def test_a_damaged_chunk_is_run_again_not_fatal(tmp_path, capsys, damage):
    store = ChunkStore(tmp_path / "r.zarr", {"a": 1})
    store.open(resume=False)
    results = [_result("t:1#0", 30)]
    store.save(0, results)
    npz, js = store.dir / "chunk-00000.npz", store.dir / "chunk-00000.json"
    if damage == "truncate-npz":
        npz.write_bytes(npz.read_bytes()[: npz.stat().st_size // 2])
    elif damage == "empty-npz":
        npz.write_bytes(b"")
    elif damage == "truncate-json":
        js.write_text(js.read_text()[:10])
    else:
        js.write_text('"x"')
    assert store.load(0, [results[0].spec]) is None
    err = capsys.readouterr().err
    assert "chunk 0" in err and "damaged" in err and "running it again" in err
