"""The second judge in the results: episodes.csv's ``dtl_verdict`` (LTLDoG's anchored verdict
of each rollout's label trace) and the report's DTL table beside exact LTLf; older episodes
files without the column still read and report as before."""

from __future__ import annotations

import csv
import gzip
import json

import numpy as np
import pytest

from doppler_cli.artifacts import write_dataset
from doppler_cli.evaluation.episodes import episode_rows, read_episodes, write_episodes
from doppler_cli.evaluation.metrics import group_metrics, load_results
from doppler_cli.evaluation.report import DTL_TITLE, write_report
from doppler_cli.ltl import parse, progress_trace, verdict

PROPS = [f"p{i}" for i in range(6)]
FORMULA = "~p3 U (p5 & (~p2 U p0))"
# (seed, start, label trace, exact verdict, end, anchored verdict by the definition)
EPISODES = [
    # p0 before p5: ~p2 U p0 holds read from step 0, not from the p5 (LTLf: still open)
    (0, 0, [{"p0"}, set(), {"p5"}], "violated", "open", "satisfied"),
    # in order: both judges satisfied
    (0, 1, [set(), {"p5"}, {"p0"}], "satisfied", "true", "satisfied"),
    # p2 at step 0 before any p0 breaks ~p2 U p0 read from step 0 (LTLf reads it from p5)
    (1, 0, [{"p2"}, {"p5", "p0"}], "satisfied", "true", "violated"),
    # p3 first: both violated
    (1, 1, [{"p3"}], "violated", "false", "violated"),
]


def _results(path, seed: int):
    eps = [e for e in EPISODES if e[0] == seed]
    labels = [np.array([[p in step for p in PROPS] for step in e[2]], np.uint8) for e in eps]
    n = len(eps)
    rows = sum(len(lab) for lab in labels)
    arrays = {
        "data/obs": np.zeros((rows, 4), np.float32),
        "data/action": np.zeros((rows, 2), np.float32),
        "data/sim_state": np.zeros((rows, 4), np.float64),
        "data/labels": np.concatenate(labels),
        "data/perturbed": np.zeros(rows, np.uint8),
        "meta/episode_ends": np.cumsum([len(lab) for lab in labels]).astype(np.int64),
        "meta/task": np.array(["u:1"] * n), "meta/split": np.array(["test"] * n),
        "meta/formula": np.array([FORMULA] * n),
        "meta/final_formula": np.array(["true"] * n),
        "meta/verdict": np.array([e[3] for e in eps]), "meta/end": np.array([e[4] for e in eps]),
        "meta/verdict_limit": np.array([e[3] for e in eps]),
        "meta/end_limit": np.array([e[4] for e in eps]),
        "meta/plan_verdict": np.array(["satisfied"] * n),
        "meta/plan_end": np.array(["true"] * n),
        "meta/plan_verdict_limit": np.array(["satisfied"] * n),
        "meta/steps": np.array([len(lab) - 1 for lab in labels], np.int64),
        "meta/steps_limit": np.array([len(lab) - 1 for lab in labels], np.int64),
        "meta/plan_steps": np.full(n, 5, np.int64),
        "meta/start_index": np.array([e[1] for e in eps], np.int64),
        "meta/seed": np.full(n, seed, np.int64),
        "meta/replans": np.ones(n, np.int64), "meta/perturbations": np.zeros(n, np.int64),
    }
    attrs = {"env_id": "maze2d-medium", "propositions": PROPS, "method": "ltldog-s",
             "settings": {"m": 1, "zeta": 0.0},
             "rollout": {"perturb": None, "control_noise": 0.0}}
    write_dataset(path, arrays, attrs)
    return path


@pytest.fixture
def results(tmp_path):
    return [_results(tmp_path / "s0.zarr", 0), _results(tmp_path / "s1.zarr", 1)]


def test_rollout_rows_carry_the_anchored_verdict_of_their_labels(results) -> None:
    rows = episode_rows(group_metrics(load_results(results)))
    roll = {(r["seed"], r["start"]): r for r in rows if r["mode"] == "rollout"}
    for seed, start, trace, exact, end, anchored in EPISODES:
        # the fixture's exact verdicts are LTLf's (progression along the trace)
        assert verdict(progress_trace(parse(FORMULA), trace)[-1], final=True) == exact
        assert roll[seed, start]["dtl_verdict"] == anchored
        assert roll[seed, start]["verdict"] == ("satisfied" if exact == "satisfied" else
                                                "open" if end == "open" else "violated")
    # the rollout results keep no imagined labels: plan rows are not judged
    assert {r["dtl_verdict"] for r in rows if r["mode"] == "plan"} == {""}


def test_the_report_shows_the_dtl_judge_beside_ltlf(tmp_path, results) -> None:
    report, out = write_report(tmp_path / "r", load_results(results), figures=False,
                               videos=False)
    (t,) = [t for t in report.tables if t.title == DTL_TITLE]
    assert report.tables[0].title.startswith("Satisfaction rate (%) - Table I")
    assert report.tables[1] is t  # right after Table I
    assert t.columns == ["Env", "Method", "Condition", "Test rollout LTLf",
                         "Test rollout DTL"]
    # LTLf: seed 0 1/2, seed 1 1/2 -> 50 ± 0; DTL: seed 0 2/2, seed 1 0/2 -> 50 ± 70.7
    assert t.rows == [["maze2d-medium", "ltldog-s", "nominal", "50.0 ± 0.0", "50.0 ± 70.7"]]
    md = (out / "report.md").read_text()
    assert DTL_TITLE in md and "DTL = the satisfaction LTLDoG's evaluator judges" in md
    body = json.loads((out / "summary.json").read_text())
    (g,) = body["dtl_judge"]["groups"]
    assert g["splits"]["test"]["per_seed"] == {"0": {"plan_sat": None, "roll_sat": 100.0},
                                               "1": {"plan_sat": None, "roll_sat": 0.0}}
    assert g["splits"]["test"]["mean_std"]["roll_sat"]["mean"] == pytest.approx(50.0)
    # the default figures keep their keys and values
    assert "dtl" not in json.dumps(body["groups"])
    assert body["groups"][0]["splits"]["test"]["mean_std"]["roll_sat"]["std"] == 0.0


def test_episodes_csv_alone_regenerates_the_dtl_judge(tmp_path, results) -> None:
    _, out = write_report(tmp_path / "a", load_results(results), figures=False, videos=False)
    rows = read_episodes(out / "episodes.csv")
    _, again = write_report(tmp_path / "b", [], figures=False, episodes=rows)
    a = json.loads((out / "summary.json").read_text())
    b = json.loads((again / "summary.json").read_text())
    assert a["tables"] == b["tables"] and a["dtl_judge"] == b["dtl_judge"]


def test_an_episodes_file_without_the_column_reports_as_before(tmp_path, results) -> None:
    rows = episode_rows(group_metrics(load_results(results)))
    write_episodes(rows, tmp_path / "new.csv.gz")
    # an episodes file written before the column existed
    with gzip.open(tmp_path / "new.csv.gz", "rt", newline="") as f:
        old = [{k: v for k, v in r.items() if k != "dtl_verdict"} for r in csv.DictReader(f)]
    with open(tmp_path / "old.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(old[0]), lineterminator="\n")
        w.writeheader()
        w.writerows(old)
    assert "dtl_verdict" not in (tmp_path / "old.csv").read_text().splitlines()[0]
    back = read_episodes(tmp_path / "old.csv")
    assert all(r["dtl_verdict"] == "" for r in back)
    report, out = write_report(tmp_path / "r", [], figures=False, episodes=back)
    assert not [t for t in report.tables if t.title == DTL_TITLE]
    body = json.loads((out / "summary.json").read_text())
    assert "dtl_judge" not in body
    assert "DTL" not in (out / "report.md").read_text()
    # the same tables as the report of the file with the column, less the DTL table
    full, _ = write_report(tmp_path / "f", [], figures=False, episodes=read_episodes(
        tmp_path / "new.csv.gz"))
    kept = [t for t in full.tables if t.title != DTL_TITLE]
    assert [(t.title, t.columns, t.rows) for t in report.tables] == \
        [(t.title, t.columns, t.rows) for t in kept]
