"""The README's results tables are generated from docs/results/ and never drift from it."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from doppler_cli.evaluation.readme_tables import BLOCK, render_headline, render_table, update_readme

ROOT = Path(__file__).resolve().parents[2]


def _q(mean, low, high, paper=None, verdict=None, episodes=60, seeds=3):
    return {"mean": mean, "ci_low": low, "ci_high": high, "paper": paper, "verdict": verdict,
            "episodes": episodes, "seeds": seeds, "std": 1.0, "paired": None}


SUMMARY = {"statistics": [
    {"env": "maze2d-medium", "method": "doppler-iid", "label": "doppler-iid",
     "condition": "nominal", "split": "test", "tasks": 2, "paper_method": True,
     "roll_sat": _q(50.0, 40.0, 60.0, 88.0, "below"), "plan_sat": _q(55.0, 45.0, 65.0),
     "roll_score": None},
    {"env": "maze2d-medium", "method": "doppler", "label": "doppler", "condition": "nominal",
     "split": "test", "tasks": 2, "paper_method": True,
     "roll_sat": _q(91.25, 88.0, 94.5, 89.6, "level"), "plan_sat": _q(95.0, 92.0, 97.0, 95.7,
                                                                       "level"),
     "roll_score": None},
]}


def test_table_shows_interval_paper_and_verdict() -> None:
    text = render_table(SUMMARY)
    lines = text.splitlines()
    assert len(lines) == 4
    assert "91.2 [88.0, 94.5]" in lines[2] and "89.6 (level)" in lines[2]
    assert "2 × 10 × 3" in lines[2]  # 60 episodes over 2 tasks and 3 seeds: 10 starts
    assert "88.0 (below)" in lines[3]


def test_a_paired_difference_gets_its_own_column_only_when_there_is_one() -> None:
    assert "Δ" not in render_table(SUMMARY)
    rows = [dict(r) for r in SUMMARY["statistics"]]
    rows[0]["roll_sat"] = {**rows[0]["roll_sat"],
                           "paired": {"mean": -41.25, "ci_low": -50.0, "ci_high": -30.5}}
    lines = render_table({"statistics": rows}).splitlines()
    assert lines[0].endswith("| paired rollout Δ to the reference [95% CI] |")
    doppler, iid = lines[2], lines[3]
    # the paper's method is the default reference (evidence.py): marked, not left blank
    assert doppler.endswith("| reference |") and iid.endswith("| -41.2 [-50.0, -30.5] |")


def test_the_reference_a_report_named_is_the_row_marked() -> None:
    rows = [dict(r) for r in SUMMARY["statistics"]]
    pair = {"mean": 41.25, "ci_low": 30.5, "ci_high": 50.0}
    rows[1]["roll_sat"] = {**rows[1]["roll_sat"], "paired": pair}
    lines = render_table({"statistics": rows, "paired_reference": "doppler-iid"}).splitlines()
    doppler, iid = lines[2], lines[3]
    assert iid.endswith("| reference |") and doppler.endswith("| +41.2 [+30.5, +50.0] |")


def test_no_row_is_marked_reference_where_nothing_was_paired() -> None:
    rows = [dict(r) for r in SUMMARY["statistics"]]
    rows[0]["roll_sat"] = {**rows[0]["roll_sat"],
                           "paired": {"mean": -41.25, "ci_low": -50.0, "ci_high": -30.5}}
    train = {**rows[1], "split": "train"}  # the paper's method alone on another split
    lines = render_table({"statistics": [*rows, train]}).splitlines()
    assert [ln.endswith("| reference |") for ln in lines[2:]] == [True, False, False]


def test_update_fills_marked_blocks_only(tmp_path: Path) -> None:
    (tmp_path / "t1").mkdir()
    (tmp_path / "t1" / "summary.json").write_text(json.dumps(SUMMARY))
    text = "intro\n<!-- results:t1 -->\nstale\n<!-- /results -->\noutro\n"
    new = update_readme(text, tmp_path)
    assert new.startswith("intro\n<!-- results:t1 -->\n| method")
    assert new.endswith("<!-- /results -->\noutro\n") and "stale" not in new
    assert update_readme(new, tmp_path) == new
    with pytest.raises(FileNotFoundError, match="results:t9"):
        update_readme("<!-- results:t9 -->\n<!-- /results -->", tmp_path)


@pytest.mark.parametrize("doc", ["README.md", "BENCHMARKS.md",
                                 "docs/experiments/validation-tables.md"])
def test_the_documents_match_the_committed_results(doc: str) -> None:
    text = (ROOT / doc).read_text()
    if not BLOCK.search(text):
        pytest.skip(f"{doc} has no generated results block yet")
    assert update_readme(text, ROOT / "docs" / "results") == text, \
        f"{doc} drifted: python -m doppler_cli.evaluation.readme_tables --readme {doc} --write"


def test_an_env_column_only_when_the_rows_span_several_envs() -> None:
    assert not render_table(SUMMARY).startswith("| env |")
    rows = [dict(r) for r in SUMMARY["statistics"]]
    rows[0]["env"] = "quadruped-lab"
    lines = render_table({"statistics": rows}).splitlines()
    assert lines[0].startswith("| env | method |")
    assert {ln.split(" | ")[0].lstrip("| ") for ln in lines[2:]} == {"quadruped-lab",
                                                                    "maze2d-medium"}


def test_a_headline_puts_nominal_and_perturbed_side_by_side_per_method(tmp_path: Path) -> None:
    perturbed = {**SUMMARY["statistics"][1], "condition": "perturbed",
                 "roll_sat": _q(86.0, 83.0, 89.0)}
    val = {**SUMMARY["statistics"][1], "split": "val"}  # not a headline split
    (tmp_path / "t1").mkdir()
    (tmp_path / "t1" / "summary.json").write_text(json.dumps(
        {"statistics": [*SUMMARY["statistics"], perturbed, val]}))
    text = "<!-- results:headline:I=t1 -->\nold\n<!-- /results -->\n"
    lines = update_readme(text, tmp_path).splitlines()[1:-1]
    assert len(lines) == 4  # header, rule, doppler, doppler-iid: one row per method
    assert lines[2].startswith("| I | maze2d-medium | `doppler` | test | 2 × 10 × 3 |")
    assert "91.2 [88.0, 94.5] | 89.6 (level) | 86.0 [83.0, 89.0] |" in lines[2]
    assert "`doppler-iid`" in lines[3] and "88.0 (below) | – |" in lines[3]
    assert "score" not in lines[0]  # no row has a task score
    with pytest.raises(FileNotFoundError, match="missing"):
        update_readme("<!-- results:headline:I=missing -->\n<!-- /results -->\n", tmp_path)


def test_a_headline_adds_the_nominal_score_where_a_row_has_one() -> None:
    row = {**SUMMARY["statistics"][1], "roll_score": _q(0.239, 0.211, 0.266, 0.432, "below")}
    lines = render_headline([("II", {"statistics": [row]})]).splitlines()
    assert lines[0].endswith("| nominal score [95% CI] | paper (verdict) |")
    assert lines[2].endswith("| 0.239 [0.211, 0.266] | 0.432 (below) |")
