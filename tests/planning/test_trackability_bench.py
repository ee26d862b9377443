"""``bench/trackability.py`` (the long-horizon plan model's trackability gate) against its
definitions: a plan the controller can hold exactly has zero tracking error, a plan through a
wall is not wall-free and its execution meets the wall, windows seen are steps x batch, one
table row per checkpoint, the same table for the same seed."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from bench_scripts import load_bench

from doppler_cli.cli import main as cli
from doppler_cli.envs.maze2d import RADIUS
from doppler_cli.envs.registry import make
from doppler_cli.planning.methods import Models, get_method, load_models

ENV = "maze2d-medium"
H = 16
STEPS, BATCH = (6, 12), 8


B = load_bench("trackability")


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    """A collected dataset and two tiny plan models of H rows, trained 6 and 12 steps."""
    old = torch.get_num_threads()
    torch.set_num_threads(1)
    d = tmp_path_factory.mktemp("trackability")
    try:
        assert cli(["collect", "--env", ENV, "--steps", "2000", "--seed", "0", "-o",
                    str(d / "data.zarr")]) == 0
        for steps in STEPS:
            assert cli(["train-diffusion", str(d / "data.zarr"), "-o",
                        str(d / f"s{steps}" / "plan.pt"), "--preset", "tiny", "--horizon",
                        str(H), "--steps", str(steps), "--batch-size", str(BATCH),
                        "--threads", "1", "--cross-episodes"]) == 0
    finally:
        torch.set_num_threads(old)
    tasks = d / "tasks.txt"
    tasks.write_text("F p1\n", encoding="utf-8")
    return {"data": d / "data.zarr", "ck": [d / f"s{s}" / "plan.pt" for s in STEPS],
            "tasks": tasks}


@pytest.fixture(scope="module")
def env():
    e = make(ENV)
    yield e
    e.close()


def _through_wall(env) -> tuple[np.ndarray, np.ndarray]:
    """Two free cell centres two cells apart with a wall cell between them."""
    cells = np.asarray(env.cells, np.float64)
    for a in cells:
        for d in (np.array([0.0, 2.0]), np.array([2.0, 0.0])):
            b = a + d
            if (np.abs(cells - b).sum(1) < 1e-9).any() and \
                    env.wall_distance((a + d / 2)[None])[0] == 0:
                return a, b
    raise AssertionError("no wall between two free cells")


def _rows(obs: np.ndarray) -> np.ndarray:
    """Plan rows [action 0, obs] for obs rows (H, 4)."""
    return np.concatenate([np.zeros((len(obs), 2)), obs], axis=1)[None]


def test_windows_seen_are_steps_times_batch():
    assert B.windows_seen({"steps": 125_000, "batch_size": 512}) == 64_000_000


def test_tracking_errors_are_distances_between_reached_and_planned_positions():
    planned = np.zeros((2, 3, 2))
    reached = np.zeros((2, 3, 2))
    reached[0, 0] = [9.0, 9.0]  # row 0 is the start, not an executed step
    reached[0, 1], reached[0, 2] = [3.0, 4.0], [0.0, 1.0]
    mean, end = B.tracking_errors(planned, reached)
    assert mean.tolist() == [3.0, 0.0] and end.tolist() == [1.0, 0.0]


def test_a_plan_at_rest_is_tracked_exactly_and_is_wall_free(env):
    start = np.array([*env.cells[0], 0.0, 0.0])
    plan = _rows(np.repeat(start[None], H, axis=0))
    plans, reached = B.execute_open_loop(B.GivenPlans(plan), Models(loaded={}), ENV,
                                         start[None], seed=0)
    assert plans.shape == (1, H, 6) and reached.shape == (1, H, 4)
    np.testing.assert_array_equal(reached[0], np.repeat(start[None], H, axis=0))
    mean, end = B.tracking_errors(plans[..., 2:4], reached[..., :2])
    assert mean[0] == 0.0 and end[0] == 0.0
    assert B.plan_wall_free(env, plans[..., 2:4]).tolist() == [True]
    assert B.executed_wall_contact(env, reached[..., :2], RADIUS).tolist() == [False]


def test_a_plan_through_a_wall_is_not_wall_free_and_its_execution_meets_the_wall(env):
    a, b = _through_wall(env)
    # Two rows on either side of the wall: both free, the segment between them is not.
    assert env.is_free(np.stack([a, b])).all()
    assert B.plan_wall_free(env, np.stack([a, b])[None]).tolist() == [False]
    n = 60  # long enough for the ball to reach the wall: to b in 30 rows, then held there
    line = a + np.clip(np.linspace(0, 2, n), 0, 1)[:, None] * (b - a)
    plan = _rows(np.concatenate([line, np.zeros((n, 2))], axis=1))
    start = np.array([*a, 0.0, 0.0])
    plans, reached = B.execute_open_loop(B.GivenPlans(plan), Models(loaded={}), ENV,
                                         start[None], seed=0)
    assert B.plan_wall_free(env, plans[..., 2:4]).tolist() == [False]
    assert B.executed_wall_contact(env, reached[..., :2], RADIUS).tolist() == [True]
    _, end = B.tracking_errors(plans[..., 2:4], reached[..., :2])
    assert end[0] > 2 * RADIUS  # the ball stops at the wall, short of the plan's end


def test_sampled_plans_start_at_their_episodes_start_states(tiny):
    env_id, _, sims = B.dataset_starts(str(tiny["data"]), 5, seed=3)
    models = load_models(tiny["ck"][0].parent, ("plan",), env_id=env_id)
    plans, reached = B.execute_open_loop(get_method("diffuser"), models, env_id, sims,
                                         seed=0, batch=2)  # three chunks
    assert plans.shape == (5, H, 6) and reached.shape == (5, H, 4)
    np.testing.assert_allclose(reached[:, 0], sims, atol=1e-9)
    np.testing.assert_allclose(plans[:, 0, 2:], sims, atol=1e-5)  # inpainted start


def test_the_table_has_one_row_per_checkpoint_and_is_deterministic(tiny, capsys):
    argv = ["--dataset", str(tiny["data"]), "--plans", "3", "--seed", "1",
            "--tasks", str(tiny["tasks"]), "--starts", "1", "--data-windows", str(H)]
    for ck in tiny["ck"]:
        argv += ["--checkpoint", str(ck)]
    assert B.main(argv) == 0
    out = capsys.readouterr().out
    rows = [line for line in out.splitlines() if line.startswith("| ") and "plan.pt" in line]
    assert len(rows) == 2
    for row, steps in zip(rows, STEPS, strict=True):
        cells = [c.strip() for c in row.strip("|").split("|")]
        assert cells[1] == f"{steps * BATCH:,d}" and cells[2] == str(steps)
        assert cells[4:7] == [str(H), "8", "3"]  # H, the tiny preset's T, plans
        assert cells[11] == "1"  # one task x one start
    data = [line for line in out.splitlines() if "dataset windows" in line]
    assert len(data) == 1
    cells = [c.strip() for c in data[0].strip("|").split("|")]
    # no training; the data's own motion never enters a wall
    assert cells[1:4] == ["", "", ""] and cells[4] == str(H) and cells[7] == "100.0%"
    assert B.main(argv) == 0
    assert capsys.readouterr().out == out


def test_too_many_plans_is_a_one_line_input_error(tiny, capsys):
    rc = B.main(["--dataset", str(tiny["data"]), "--checkpoint", str(tiny["ck"][0]),
                 "--plans", str(10 ** 9)])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and "--plans" in err[0]


def test_data_windows_never_span_a_cut_between_unconnected_episodes(tiny, tmp_path):
    from doppler_cli.artifacts import open_dataset, write_dataset

    with open_dataset(tiny["data"]) as ds:
        attrs, arrays = dict(ds.attrs), ds.load_all()
    ends = np.asarray(arrays["meta/episode_ends"], np.int64)
    n = int(ends[-1])
    assert len(ends) >= 2  # some cut for a window to straddle
    rows = np.arange(n - H + 1)
    # The collector chains its episodes: every window inside the data is the data's motion.
    _, kept = B.dataset_windows(str(tiny["data"]), rows, H)
    assert kept.tolist() == rows.tolist()
    # Declared not chained: the episodes are unconnected, a window must end in its own one.
    attrs["collector"] = {**attrs["collector"], "chain": False}
    write_dataset(tmp_path / "unchained.zarr", arrays, attrs)
    plans, kept = B.dataset_windows(str(tmp_path / "unchained.zarr"), rows, H)
    own_end = {r: int(ends[ends > r][0]) for r in rows}
    want = [r for r in rows if r + H <= own_end[r]]
    assert kept.tolist() == want and len(want) < len(rows)
    np.testing.assert_array_equal(plans[:, :, 2:], arrays["data/obs"][np.asarray(want)[:, None]
                                                                      + np.arange(H)])
