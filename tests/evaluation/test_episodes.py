"""episodes.csv: one row per episode and mode, deterministic bytes, read back as written."""

from __future__ import annotations

import gzip
from types import SimpleNamespace

import numpy as np

from doppler_cli.evaluation.episodes import (
    COLUMNS,
    EXTRA_COLUMNS,
    episode_rows,
    read_episodes,
    satisfaction_table,
    write_episodes,
)


def _group(method: str, verdicts: list[tuple[str, str]], plan: bool = True) -> SimpleNamespace:
    n = len(verdicts)
    meta = {
        "seed": np.zeros(n, int), "split": np.array(["test"] * n),
        "task": np.array([f"set:{i // 2}" for i in range(n)]),
        "formula": np.array(["F p0"] * n), "start_index": np.array([i % 2 for i in range(n)]),
        "verdict": np.array([v for v, _ in verdicts]), "end": np.array([e for _, e in verdicts]),
        "steps": np.arange(n) + 10,
        "plan_verdict": np.array([v if plan else "" for v, _ in verdicts]),
        "plan_end": np.array([e for _, e in verdicts]), "plan_steps": np.arange(n) + 5,
    }
    rs = SimpleNamespace(meta=meta)
    return SimpleNamespace(env_id="maze2d-medium", method=method, label=method,
                           condition="nominal", sources=[(rs, i) for i in range(n)])


def test_rows_follow_the_three_verdicts() -> None:
    g = _group("doppler", [("satisfied", "true"), ("violated", "false"), ("violated", "open")])
    rows = episode_rows([g])
    roll = [r for r in rows if r["mode"] == "rollout"]
    assert [r["verdict"] for r in sorted(roll, key=lambda r: r["steps"])] == \
        ["satisfied", "violated", "open"]
    assert len(rows) == 6 and all(tuple(r) == COLUMNS + EXTRA_COLUMNS for r in rows)


def test_no_plan_rows_without_a_plan_outcome() -> None:
    rows = episode_rows([_group("diffusion-policy", [("satisfied", "true")], plan=False)])
    assert [r["mode"] for r in rows] == ["rollout"]


def test_written_bytes_do_not_depend_on_input_order(tmp_path) -> None:
    a, b = _group("doppler", [("satisfied", "true")] * 4), _group("diffuser", [("open", "open")])
    write_episodes(episode_rows([a, b]), tmp_path / "1.csv.gz")
    write_episodes(episode_rows([b, a]), tmp_path / "2.csv.gz")
    assert (tmp_path / "1.csv.gz").read_bytes() == (tmp_path / "2.csv.gz").read_bytes()
    text = gzip.decompress((tmp_path / "1.csv.gz").read_bytes()).decode()
    assert text.splitlines()[0] == ",".join(COLUMNS + EXTRA_COLUMNS)
    back = read_episodes(tmp_path / "1.csv.gz")
    assert back == episode_rows([a, b])


def test_satisfaction_table_pairs_starts_by_index() -> None:
    rows = episode_rows([_group("doppler", [("satisfied", "true"), ("violated", "false")])])
    table = satisfaction_table(rows)
    key = ("maze2d-medium", "doppler", "nominal", "test", "rollout", "doppler")
    assert table[key] == {0: {"set:0": [1.0, 0.0]}}
