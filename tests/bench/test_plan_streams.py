"""bench/plan_streams.py: planning satisfaction of plan streams, pooled per label over seeds,
with the paired difference to the first label on the (seed, task, start) episodes both hold."""

import importlib.util
import json
import sys
from pathlib import Path

import pytest

SCRIPT = Path(__file__).resolve().parents[2] / "bench" / "plan_streams.py"
sys.path.insert(0, str(SCRIPT.parent))
spec = importlib.util.spec_from_file_location("plan_streams", SCRIPT)
plan_streams = importlib.util.module_from_spec(spec)
spec.loader.exec_module(plan_streams)


def stream(path: Path, seed: int, verdicts: dict[str, list[str]]) -> Path:
    """A plan stream: a provenance line, then one record per (task, start) with its verdict;
    starts written in reverse order, so pairing must go by start index, not by line."""
    lines = [json.dumps({"provenance": {}})]
    for task, vs in verdicts.items():
        for i in reversed(range(len(vs))):
            lines.append(json.dumps({"task": task, "start_index": i, "seed": seed,
                                     "verdict": vs[i], "env": "maze2d-medium",
                                     "method": "ltldog-s", "split": "val", "formula": "F p0",
                                     "end": "true" if vs[i] == "satisfied" else "false",
                                     "steps": 7, "settings": {"scale": 1.0}}))
    path.write_text("\n".join(lines) + "\n")
    return path


def test_rates_pool_seeds_and_pair_by_start_index(tmp_path):
    s, v = "satisfied", "violated"
    a0 = stream(tmp_path / "a0.jsonl", 0, {"t1": [s, v], "t2": [v, v]})
    a1 = stream(tmp_path / "a1.jsonl", 1, {"t1": [s, s], "t2": [v, v]})
    b0 = stream(tmp_path / "b0.jsonl", 0, {"t1": [s, s], "t2": [s, v]})
    b1 = stream(tmp_path / "b1.jsonl", 1, {"t1": [s, s], "t2": [v, s]})
    rows = plan_streams.rows_of([("a", a0), ("a", a1), ("b", b0), ("b", b1)])
    out = plan_streams.table(rows, ["a", "b"]).splitlines()
    rows = {line.split(" | ")[0].lstrip("| "): line.split(" | ") for line in out[2:]}
    # a: seed 0 1/4, seed 1 2/4 -> 37.5; b: 3/4 and 3/4 -> 75.0
    assert rows["a"][1:3] == ["8", "2"] and rows["a"][3].startswith("37.5 [")
    assert rows["a"][4].rstrip(" |") == "reference"
    assert rows["b"][3].startswith("75.0 [") and rows["b"][4].startswith("+37.5 [")


def test_a_seed_given_twice_for_one_label_is_refused(tmp_path):
    a = stream(tmp_path / "a.jsonl", 0, {"t": ["satisfied"]})
    with pytest.raises(SystemExit, match="seed 0 already given"):
        plan_streams.rows_of([("a", a), ("a", a)])


def test_a_label_may_hold_an_equals_sign(tmp_path, capsys):
    a = stream(tmp_path / "a.jsonl", 0, {"t": ["satisfied", "violated"]})
    assert plan_streams.main(["--stream", f"ltldog-s (scale=3)={a}"]) == 0
    assert "| ltldog-s (scale=3) | 2 | 1 | 50.0 [" in capsys.readouterr().out


def test_csv_holds_one_plan_row_per_episode_in_the_episodes_columns(tmp_path):
    from doppler_cli.evaluation.episodes import read_episodes

    a = stream(tmp_path / "a.jsonl", 0, {"t": ["satisfied", "violated"]})
    out = tmp_path / "e.csv.gz"
    assert plan_streams.main(["--stream", f"x={a}", "--csv", str(out)]) == 0
    rows = read_episodes(out)
    assert [(r["start"], r["verdict"], r["mode"], r["label"]) for r in rows] == [
        (0, "satisfied", "plan", "x"), (1, "violated", "plan", "x")]
