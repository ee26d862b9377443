"""Metrics and the report from hand-made rollout results: rates, mean ± std over seeds,
shards = merged, duplicates, the paper column, figures; region roles; episode videos."""

from __future__ import annotations

import json

import numpy as np
import pytest

from doppler_cli.artifacts import part_name, write_dataset
from doppler_cli.cli import main
from doppler_cli.evaluation.metrics import group_metrics, load_results
from doppler_cli.evaluation.report import build_report, write_report
from doppler_cli.evaluation.roles import region_roles
from doppler_cli.ltl import parse, progress
from doppler_cli.planning.methods import get_method

PROPS = [f"p{i}" for i in range(6)]


def _episode_rows(n: int, k: int) -> dict[str, np.ndarray]:
    # a short straight path; the last row in p0 for a satisfied ~p3 U p0
    xy = np.linspace([1.95, 2.4], [1.95, 1.15], n + 1)
    obs = np.concatenate([xy, np.zeros((n + 1, 2))], axis=1).astype(np.float32)
    labels = np.zeros((n + 1, 6), np.uint8)
    labels[-1, k] = 1
    return {"obs": obs, "labels": labels}


def fake_results(path, method: str, seed: int, episodes: list[tuple], *, perturb=False,
                 settings=None):
    """episodes: (task, split, verdict, end, steps, plan_verdict, plan_end, plan_steps)."""
    rows = [_episode_rows(e[4], 0 if e[2] == "satisfied" else 3) for e in episodes]
    lengths = [len(r["obs"]) for r in rows]
    arrays = {
        "data/obs": np.concatenate([r["obs"] for r in rows]),
        "data/action": np.zeros((sum(lengths), 2), np.float32),
        "data/sim_state": np.concatenate([r["obs"] for r in rows]).astype(np.float64),
        "data/labels": np.concatenate([r["labels"] for r in rows]),
        "data/perturbed": np.zeros(sum(lengths), np.uint8),
        "meta/episode_ends": np.cumsum(lengths).astype(np.int64),
    }
    cols = list(zip(*episodes, strict=True))
    for name, col in (("task", 0), ("split", 1), ("verdict", 2), ("end", 3),
                      ("plan_verdict", 5), ("plan_end", 6)):
        arrays[f"meta/{name}"] = np.array(cols[col], dtype=str)
    arrays["meta/verdict_limit"] = arrays["meta/verdict"]
    arrays["meta/plan_verdict_limit"] = arrays["meta/plan_verdict"]
    arrays["meta/end_limit"] = arrays["meta/end"]
    arrays["meta/formula"] = np.array(["~p3 U p0"] * len(episodes), dtype=str)
    arrays["meta/final_formula"] = np.array(["true"] * len(episodes), dtype=str)
    arrays["meta/steps"] = np.array(cols[4], np.int64)
    arrays["meta/steps_limit"] = np.array(cols[4], np.int64)
    arrays["meta/plan_steps"] = np.array(cols[7], np.int64)
    arrays["meta/start_index"] = np.array([int(t.split("#")[1]) if "#" in t else 0
                                           for t in cols[0]], np.int64)
    arrays["meta/task"] = np.array([t.split("#")[0] for t in cols[0]], dtype=str)
    arrays["meta/seed"] = np.full(len(episodes), seed, np.int64)
    arrays["meta/replans"] = np.full(len(episodes), 3, np.int64)
    arrays["meta/perturbations"] = np.full(len(episodes), int(perturb), np.int64)
    attrs = {"env_id": "maze2d-medium", "propositions": PROPS, "method": method,
             # what `plan` records for the method without flags
             "settings": settings or get_method(method).settings(4, 1.0),
             "rollout": {"perturb": {"count": 1} if perturb else None, "control_noise": 0.0}}
    write_dataset(path, arrays, attrs)
    return path


S, V = "satisfied", "violated"
SEED0 = [("a:1#0", "train", S, "true", 100, S, "true", 90),
         ("a:1#1", "train", S, "true", 300, V, "false", 50),
         ("b:2#0", "train", V, "false", 40, S, "true", 70),
         ("c:3#0", "test", S, "true", 200, S, "true", 150)]
SEED1 = [("a:1#0", "train", V, "open", 1550, S, "true", 80),
         ("a:1#1", "train", S, "true", 500, S, "true", 60),
         ("b:2#0", "train", V, "false", 20, V, "open", 1550),
         ("c:3#0", "test", V, "false", 30, S, "true", 100)]


@pytest.fixture
def two_seeds(tmp_path):
    return [fake_results(tmp_path / "s0.zarr", "doppler", 0, SEED0),
            fake_results(tmp_path / "s1.zarr", "doppler", 1, SEED1)]


def _train(groups):
    (g,) = groups
    return g.summary("train")


def test_rates_are_per_seed_then_mean_and_std(two_seeds):
    s = _train(group_metrics(load_results(two_seeds)))
    # rollout: seed 0 2/3, seed 1 1/3 -> 50 ± 23.57 (sample std, ddof = 1: 100/6 * sqrt 2)
    assert s["roll_sat"]["mean"] == pytest.approx(50.0)
    assert s["roll_sat"]["std"] == pytest.approx(100 / 6 * 2 ** 0.5)
    assert s["roll_sat"]["seeds"] == 2
    # failure = went false: seed 0 1/3, seed 1 1/3 (the open one is not a failure)
    assert s["roll_fail"]["mean"] == pytest.approx(100 / 3)
    # steps of satisfied episodes: seed 0 mean(100, 300) = 200, seed 1: 500
    assert s["roll_steps"]["mean"] == pytest.approx(350.0)
    # planning: seed 0 2/3, seed 1 2/3; planning failures: seed 0 1/3, seed 1 0
    assert s["plan_sat"]["mean"] == pytest.approx(200 / 3)
    assert s["plan_fail"]["mean"] == pytest.approx(100 / 6)


def test_shards_give_the_same_report_as_merged_results(tmp_path, two_seeds):
    parts = tmp_path / "sharded"
    parts.mkdir()
    fake_results(parts / part_name(0, 2), "doppler", 0, SEED0[:2])
    fake_results(parts / part_name(1, 2), "doppler", 0, SEED0[2:])
    merged = two_seeds[0]
    a = write_report(tmp_path / "ra", load_results([parts]), figures=False)[1]
    b = write_report(tmp_path / "rb", load_results([merged]), figures=False)[1]
    ja = json.loads((a / "summary.json").read_text())
    jb = json.loads((b / "summary.json").read_text())
    assert ja["groups"] == jb["groups"]
    assert (a / "report.md").read_text().split("## Inputs")[0] == \
        (b / "report.md").read_text().split("## Inputs")[0]


def test_episodes_given_twice_count_once(tmp_path, two_seeds):
    parts = tmp_path / "sharded"
    parts.mkdir()
    fake_results(parts / part_name(0, 1), "doppler", 0, SEED0)
    once = group_metrics(load_results([two_seeds[0]]))[0].summary("train")
    twice = group_metrics(load_results([two_seeds[0], parts]))[0].summary("train")
    assert once == twice


def test_groups_by_method_settings_and_condition(tmp_path, two_seeds):
    extra = [fake_results(tmp_path / "iid.zarr", "doppler-iid", 0, SEED0,
                          settings={"m": 4, "zeta": 0.0}),  # as plan records doppler-iid
             fake_results(tmp_path / "pert.zarr", "doppler", 0, SEED0, perturb=True),
             fake_results(tmp_path / "m8.zarr", "doppler", 0, SEED0,
                          settings={"m": 8, "zeta": 1.0}),
             # plan --critic-value: recorded only when not q1, so q1 is the plain method
             fake_results(tmp_path / "min.zarr", "doppler", 0, SEED0,
                          settings={"m": 4, "zeta": 1.0, "value": "min"}),
             fake_results(tmp_path / "prog.zarr", "doppler", 0, SEED0,
                          settings={"m": 4, "zeta": 1.0, "select": "progress"})]
    groups = group_metrics(load_results([*two_seeds, *extra]))
    labels = sorted((g.label, g.condition) for g in groups)
    assert labels == [("doppler", "nominal"), ("doppler", "perturbed"),
                      ("doppler (m=8)", "nominal"), ("doppler (select=progress)", "nominal"),
                      ("doppler (value=min)", "nominal"), ("doppler-iid", "nominal")]


def test_a_baselines_fixed_settings_are_not_a_variant(tmp_path):
    # diffuser plans once (m = 1, no diversity): that is the method, not "diffuser (m=1)",
    # so its row gets the paper's figures.
    path = fake_results(tmp_path / "diffuser.zarr", "diffuser", 0, SEED0,
                        settings={"m": 1, "zeta": 0.0})
    (group,) = group_metrics(load_results([path]))
    assert group.label == "diffuser"
    report = build_report([group], paper=True)
    assert "15.0 ± 0.7 / 13.4 ± 0.6" in report.tables[0].rows[0][-1]


def test_table_one_layout_and_the_paper_column(two_seeds):
    report = build_report(group_metrics(load_results(two_seeds)), paper=True)
    t1 = report.tables[0]
    assert t1.columns[3:] == ["Train plan", "Train rollout", "Test plan", "Test rollout",
                              "Paper plan / rollout"]
    (row,) = t1.rows
    assert row[:3] == ["maze2d-medium", "doppler", "nominal"]
    assert row[4] == "50.0 ± 23.6"
    assert "95.3 ± 0.8 / 90.2 ± 3.3" in row[-1] and "95.7 ± 0.6 / 89.6 ± 2.1" in row[-1]


def test_report_command_writes_tables_summary_and_figures(tmp_path, two_seeds, capsys):
    out = tmp_path / "report"
    assert main(["report", *map(str, two_seeds), "-o", str(out), "--paper"]) == 0
    cap = capsys.readouterr()
    line = json.loads(cap.out)
    assert line["groups"][0]["train"]["rollout"] == pytest.approx(50.0)
    assert "Satisfaction rate" in cap.err and "50.0 ± 23.6" in cap.err
    md = (out / "report.md").read_text()
    assert "Table I layout" in md and "satisfaction.png" in md
    pngs = sorted(p.name for p in out.glob("*.png"))
    assert pngs == ["satisfaction.png", "trajectories-maze2d-medium-doppler.png"]
    assert all((out / p).stat().st_size > 10_000 for p in pngs)
    # refuses to overwrite, and nothing of a failed report is left behind
    assert main(["report", str(two_seeds[0]), "-o", str(out)]) == 2
    assert main(["report", str(tmp_path / "missing.zarr"), "-o", str(tmp_path / "r2")]) == 2
    assert not (tmp_path / "r2").exists()


def test_report_refuses_a_dataset_that_is_not_rollout_results(tmp_path, capsys):
    from doppler_cli.envs.collect import collect

    c = collect("maze2d-medium", steps=200, seed=0)
    write_dataset(tmp_path / "data.zarr", c.arrays, c.attrs)
    assert main(["report", str(tmp_path / "data.zarr"), "-o", str(tmp_path / "r")]) == 2
    assert "not rollout results" in capsys.readouterr().err


# -- roles ------------------------------------------------------------------------------------
def test_region_roles_follow_the_progress_of_the_formula():
    task = parse("~p2 U (p5 & (~p3 U p0))")
    r = region_roles(task, task, PROPS)
    assert (r["p2"], r["p5"], r["p0"], r["p3"], r["p1"]) == \
        ("avoid", "next", "goal", "neutral", "neutral")
    after = progress(task, {"p5"})
    r = region_roles(task, after, PROPS)
    assert r["p0"] == "next"
    r = region_roles(task, parse("true"), PROPS)
    assert r["p0"] == r["p5"] == "done" and r["p2"] == "neutral"
    r = region_roles(parse("~p1 U p0"), parse("~p1 U p0"), PROPS)
    assert r["p1"] == "avoid" and r["p0"] == "next"


# -- videos -----------------------------------------------------------------------------------
def test_episode_video_frames_have_one_size_and_the_mp4_plays(tmp_path):
    from doppler_cli.envs.registry import make
    from doppler_cli.envs.video import read_video_info
    from doppler_cli.evaluation.videos import episode_frames, write_episode_video

    env = make("maze2d-medium")
    try:
        ep = _episode_rows(30, 0)
        perturbed = np.zeros(31, np.uint8)
        perturbed[10] = 1
        sim = ep["obs"].astype(np.float64)
        frames = list(episode_frames(env, ep["obs"], sim, ep["labels"], perturbed,
                                     "~p2 U (p5 & (~p3 U p0))", camera=False, stride=5))
        assert len({f.shape for f in frames}) == 1 and len(frames) == 7
        n = write_episode_video(tmp_path / "e.mp4", env, ep["obs"], sim, ep["labels"],
                                perturbed, "~p3 U p0", title="t")
        assert n == 31 and read_video_info(tmp_path / "e.mp4")[0] == 31
    finally:
        env.close()


# -- PushT score (Table II) and the quadruped's Table III ---------------------------------------
def _pusht_reward(pose):
    """The definition, independently of the vectorized code: clip(coverage / 0.95, 0, 1) by
    the scalar polygon clipper on the block pose."""
    from doppler_cli.envs import pusht_geometry as geom
    from doppler_cli.envs.pusht import GOAL_POSE

    return min(max(geom.coverage(tuple(float(v) for v in pose), GOAL_POSE) / 0.95, 0.0), 1.0)


def _pusht_episode(rng, n):
    """An episode of PushT obs rows whose block drifts toward the goal and back."""
    from doppler_cli.envs.pusht import GOAL_POSE

    g = np.array(GOAL_POSE)
    off = np.abs(np.sin(np.linspace(0, 3, n + 1)))[:, None] * rng.uniform(10, 60, size=3) \
        * np.array([1.0, 1.0, 0.02])
    poses = g + off
    agent = rng.uniform(40, 100, size=(n + 1, 2))
    return np.concatenate([agent, poses], axis=1)


def test_score_is_the_max_clipped_coverage_of_the_episode():
    from doppler_cli.ltl import parse as ltl_parse
    from doppler_cli.planning.planner import EpisodeResult, EpisodeSpec
    from doppler_cli.planning.records import PlanRecord
    from doppler_cli.planning.results import results_arrays, summary_line

    rng = np.random.default_rng(0)
    results, records = [], []
    for j, n in enumerate((12, 20)):
        obs = _pusht_episode(rng, n).astype(np.float32)
        spec = EpisodeSpec(key=f"t:1#{j}", task="t:1", formula=ltl_parse("F p0"),
                           start=np.zeros(10), seed=0)
        results.append(EpisodeResult(
            spec=spec, obs=obs, action=np.zeros((n + 1, 2), np.float32),
            labels=np.zeros((n + 1, 4), np.uint8), perturbed=np.zeros(n + 1, np.uint8),
            sim_state=np.zeros((n + 1, 10)), end="open", verdict="violated", steps=n,
            final_formula="F p0", end_limit="open", verdict_limit="violated", steps_limit=n,
            decision_steps=[0], scores=[0.0], perturbations=[]))
        plan_states = _pusht_episode(rng, 8)
        records.append(PlanRecord(
            task="t:1", split="train", formula=spec.formula, start_index=j, env="pusht",
            start=np.zeros(10), seed=0, method="doppler", settings={}, planner={}, models={},
            verdict="violated", end="open", steps=8, verdict_limit="violated",
            raw={"states": plan_states.tolist(), "steps": 8, "verdict": "violated"}))
    arrays = results_arrays(results, records)
    ends = arrays["meta/episode_ends"]
    for i, (res, rec) in enumerate(zip(results, records, strict=True)):
        want = [_pusht_reward(row[2:5]) for row in res.obs.astype(np.float64)]
        assert arrays["meta/score"][i] == pytest.approx(max(want), abs=1e-9)
        assert arrays["meta/score_step"][i] == int(np.argmax(want))
        lo = 0 if i == 0 else int(ends[i - 1])
        np.testing.assert_allclose(arrays["data/task_reward"][lo:int(ends[i])], want,
                                   atol=1e-9)
        plan_want = max(_pusht_reward(row[2:5]) for row in rec.raw["states"])
        assert arrays["meta/plan_score"][i] == pytest.approx(plan_want, abs=1e-9)
        assert summary_line(res, rec)["score"] == pytest.approx(max(want), abs=1e-6)
    assert 0.0 < arrays["meta/score"].max() <= 1.0


def test_envs_without_a_task_reward_have_no_score():
    from doppler_cli.planning.results import episode_score, task_reward_fn

    assert task_reward_fn("maze2d-medium") is None
    score, step = episode_score(None)
    assert np.isnan(score) and step == -1


def _fake_env_results(path, env_id, method, seed, episodes, scores=None, perturb=False,
                      settings=None):
    """Hand-made results of another env: rewrite the Maze2d fake's env and add scores."""
    from doppler_cli.artifacts import open_dataset

    tmp = path.with_name(path.name + ".base.zarr")
    fake_results(tmp, method, seed, episodes, perturb=perturb, settings=settings)
    with open_dataset(tmp) as ds:
        arrays = {n: np.array(ds[n]) for n in ds.arrays}
        attrs = dict(ds.attrs)
    attrs["env_id"] = env_id
    attrs.pop("content_hash", None)
    attrs.pop("provenance", None)
    if scores is not None:
        arrays["meta/score"] = np.asarray(scores, np.float64)
        arrays["meta/plan_score"] = np.full(len(scores), np.nan)
    write_dataset(path, arrays, attrs)
    return path


def test_table_two_rows_method_by_ltl_set_with_score(tmp_path):
    eps = [("a:1#0", "train", S, "true", 10, S, "true", 9),
           ("b:2#0", "train", V, "false", 10, S, "true", 9),
           ("c:3#0", "test", S, "true", 10, S, "true", 9)]
    paths = [
        _fake_env_results(tmp_path / "d0.zarr", "pusht", "doppler", 0, eps, [0.2, 0.4, 0.9]),
        _fake_env_results(tmp_path / "d1.zarr", "pusht", "doppler", 1, eps, [0.6, 0.4, 0.5]),
        _fake_env_results(tmp_path / "p0.zarr", "pusht", "diffusion-policy", 0, eps,
                          [0.1, 0.1, 0.3]),
    ]
    report = build_report(group_metrics(load_results(paths)), paper=True)
    (t2,) = [t for t in report.tables if "Table II layout" in t.title]
    assert t2.columns[:4] == ["Method", "LTL set", "Satisf. rate (%)", "Score"]
    rows = {(r[0], r[1]): r for r in t2.rows}
    # doppler train: sat 50% both seeds; score per seed mean(0.2, 0.4) = 0.3, mean(0.6, 0.4)
    # = 0.5 -> 0.400 ± 0.141 (sample std)
    assert rows[("doppler", "Training")][2:4] == ["50.0 ± 0.0", "0.400 ± 0.141"]
    assert rows[("doppler", "Test")][2:4] == ["100.0 ± 0.0", "0.700 ± 0.283"]
    assert rows[("diffusion-policy", "Training")][3] == "0.100 ± —"  # one seed
    # the paper's pair
    assert rows[("doppler", "Training")][4:] == ["87.4 ± 0.8", "0.386 ± 0.022"]
    assert rows[("diffusion-policy", "Test")][4:] == ["32.8 ± 1.5", "0.385 ± 0.028"]
    assert not [t for t in report.tables if "Table III layout" in t.title]
    # summary.json carries the tables and the score per group
    _, out = write_report(tmp_path / "rep", load_results(paths), figures=False, paper=True)
    body = json.loads((out / "summary.json").read_text())
    assert any("Table II layout" in t["title"] for t in body["tables"])
    g = [x for x in body["groups"] if x["method"] == "doppler"][0]
    assert g["splits"]["train"]["mean_std"]["roll_score"]["mean"] == pytest.approx(0.4)
    assert g["paper"]["train"]["roll_score"] == [0.386, 0.022]


def test_only_the_papers_rule_gets_the_papers_figures_and_zeta_stays_deployable(tmp_path):
    # --option-select progress is not Algorithm 1 (argmax Q1): an extra row with its own
    # label, never beside the paper's figure; another ζ is (the paper gives Algorithm 2's
    # scale no value); M = 8 is a variant.
    eps = [("a:1#0", "train", S, "true", 10, S, "true", 9)]
    prog = {"m": 4, "zeta": 1.0, "select": "progress"}
    paths = [_fake_env_results(tmp_path / "p.zarr", "pusht", "doppler", 0, eps, [0.5],
                               settings=prog),
             _fake_env_results(tmp_path / "a1.zarr", "pusht", "doppler", 0, eps, [0.5],
                               settings={"m": 4, "zeta": 0.5}),
             _fake_env_results(tmp_path / "m8.zarr", "pusht", "doppler", 0, eps, [0.5],
                               settings={**prog, "m": 8}),
             _fake_env_results(tmp_path / "z.zarr", "pusht", "doppler", 0, eps, [0.5],
                               settings={**prog, "zeta": 0.5})]
    report = build_report(group_metrics(load_results(paths)), paper=True)
    (t2,) = [t for t in report.tables if "Table II layout" in t.title]
    rows = {r[0]: r for r in t2.rows}
    assert rows["doppler (select=progress)"][4:] == ["-", "-"]
    assert rows["doppler (select=progress, zeta=0.5)"][4:] == ["-", "-"]
    assert rows["doppler (zeta=0.5)"][4:] == ["87.4 ± 0.8", "0.386 ± 0.022"]
    assert rows["doppler (m=8, select=progress)"][4:] == ["-", "-"]


def test_table_three_rows_env_by_method_nominal_and_perturbed(tmp_path):
    eps_n = [("q:1#0", "all", S, "true", 10, S, "true", 9),
             ("q:1#1", "all", S, "true", 10, S, "true", 9),
             ("q:2#0", "all", V, "false", 10, S, "true", 9),
             ("q:2#1", "all", S, "true", 10, S, "true", 9)]
    eps_p = [(t, sp, V if i % 2 else S, "false" if i % 2 else "true", *rest)
             for i, (t, sp, _v, _e, *rest) in enumerate(eps_n)]
    paths = [_fake_env_results(tmp_path / "n.zarr", "quadruped-lab", "doppler", 0, eps_n),
             _fake_env_results(tmp_path / "p.zarr", "quadruped-lab", "doppler", 0, eps_p,
                               perturb=True),
             _fake_env_results(tmp_path / "o.zarr", "quadruped-office", "ltldog-s", 0, eps_n)]
    report = build_report(group_metrics(load_results(paths)), paper=True)
    (t3,) = [t for t in report.tables if "Table III" in t.title]
    assert t3.columns == ["Env", "Method", "LTL set", "LTL", "Perturbation", "Paper LTL",
                          "Paper perturbation"]
    assert t3.rows == [
        ["quadruped-lab", "doppler", "All", "75.0 ± —", "50.0 ± —", "95 ± 0", "95 ± 0"],
        ["quadruped-office", "ltldog-s", "All", "75.0 ± —", "-", "30 ± 0", "15 ± 0"]]
    assert not [t for t in report.tables if "Table II layout" in t.title]


def test_episodes_csv_alone_regenerates_the_tables_and_statistics(tmp_path, two_seeds):
    out = tmp_path / "a"
    assert main(["report", *map(str, two_seeds), "-o", str(out), "--paper",
                 "--no-figures", "--no-videos"]) == 0
    again = tmp_path / "b"
    assert main(["report", "--episodes", str(out / "episodes.csv"), "-o", str(again),
                 "--paper", "--no-figures"]) == 0
    a = json.loads((out / "summary.json").read_text())
    b = json.loads((again / "summary.json").read_text())
    assert a["tables"] == b["tables"] and a["statistics"] == b["statistics"]
    row = [r for r in a["statistics"] if r["split"] == "train"][0]
    roll = row["roll_sat"]
    # seeds 2/3 and 1/3 -> 50, sample std 23.57; the CI holds the mean; the paper's row.
    assert roll["mean"] == pytest.approx(50.0) and roll["std"] == pytest.approx(23.57, abs=0.01)
    assert roll["ci_low"] <= 50.0 <= roll["ci_high"] and roll["paper"] == 90.2
    assert roll["verdict"] == ("below" if roll["ci_high"] < 90.2 else "level")
    assert row["paper_method"] and roll["paired"] is None
    assert main(["report", "-o", str(tmp_path / "c")]) == 2


def test_episodes_of_several_files_join_into_the_report_of_all_their_results(tmp_path,
                                                                             two_seeds,
                                                                             run_cli):
    """One report per seed, then --episodes of both: the tables, statistics and episode rows
    of the report over both seeds' results, whatever the files' order; an episode in two files
    is refused (one line, exit 2, nothing written)."""
    both = tmp_path / "both"
    assert main(["report", *map(str, two_seeds), "-o", str(both), "--paper", "--no-figures",
                 "--no-videos"]) == 0
    parts = []
    for k, rs in enumerate(two_seeds):
        parts.append(tmp_path / f"part{k}")
        assert main(["report", str(rs), "-o", str(parts[-1]), "--no-figures",
                     "--no-videos"]) == 0
    files = [str(p / "episodes.csv") for p in parts]
    want = json.loads((both / "summary.json").read_text())
    for order in (files, files[::-1]):
        out = tmp_path / f"joined-{order is files}"
        assert main(["report", *sum((["--episodes", f] for f in order), []), "-o", str(out),
                     "--paper", "--no-figures"]) == 0
        got = json.loads((out / "summary.json").read_text())
        assert got["tables"] == want["tables"] and got["statistics"] == want["statistics"]
        assert (out / "episodes.csv").read_bytes() == (both / "episodes.csv").read_bytes()
        assert [i["episodes"] for i in got["inputs"]] == order
        rows = [i["rows"] for i in got["inputs"]]
        assert sum(rows) == len((both / "episodes.csv").read_text().splitlines()) - 1
    r = run_cli("report", "--episodes", files[0], "--episodes", str(both / "episodes.csv"),
                "-o", str(tmp_path / "dup"))
    assert r.code == 2 and len(r.err.strip().splitlines()) == 1, r.err
    assert "is also in" in r.err and str(both / "episodes.csv") in r.err
    assert not (tmp_path / "dup").exists()


def test_a_reference_no_row_has_is_a_one_line_error_and_writes_nothing(tmp_path, two_seeds,
                                                                        capsys):
    out = tmp_path / "r"
    assert main(["report", *map(str, two_seeds), "-o", str(out), "--no-figures",
                 "--no-videos", "--reference", "doppler-iid"]) == 2
    err = capsys.readouterr().err.strip()
    assert "--reference 'doppler-iid': no row has that label" in err and "\n" not in err
    assert not out.exists()
    named = tmp_path / "n"
    assert main(["report", *map(str, two_seeds), "-o", str(named), "--no-figures",
                 "--no-videos", "--reference", "doppler"]) == 0
    summary = json.loads((named / "summary.json").read_text())
    assert summary["paired_reference"] == "doppler"
    assert summary["provenance"]["config"]["reference"] == "doppler"
