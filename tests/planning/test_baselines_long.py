"""The open-loop long-horizon baselines ``diffuser`` and ``ltldog-s`` on a tiny plan model
trained here (seconds), the planner's open-loop path, and the cross-episode windows the plan
model is trained on."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest
import torch
from planning_stubs import LineMethod

from doppler_cli.cli import main
from doppler_cli.envs.registry import make
from doppler_cli.evaluation.metrics import method_label
from doppler_cli.ltl import parse, progress
from doppler_cli.planning.methods import get_method, load_models
from doppler_cli.planning.perturb import PerturbConfig
from doppler_cli.planning.planner import EpisodeSpec, PlannerConfig, run_episodes, sampling_seed
from doppler_cli.planning.starts import start_state

ENV = "maze2d-medium"
H = 16  # the tiny plan model's horizon (the small preset's is 256)
TASKS = ["~p2 U (p5 & (~p3 U p0))", "~p2 U p3", "F p1"]


def _cli(*args) -> int:
    return main([str(a) for a in args])


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    """A run folder holding a tiny plan.pt trained on cross-episode windows."""
    old = torch.get_num_threads()
    torch.set_num_threads(1)
    d = tmp_path_factory.mktemp("long")
    try:
        assert _cli("collect", "--env", ENV, "--steps", 3000, "--seed", 0, "-o",
                    d / "data.zarr") == 0
        assert _cli("train-diffusion", d / "data.zarr", "-o", d / "run" / "plan.pt",
                    "--preset", "tiny", "--horizon", H, "--steps", 30, "--threads", 1,
                    "--cross-episodes") == 0
    finally:
        torch.set_num_threads(old)
    tasks = d / "tasks-train.txt"
    tasks.write_text("\n".join(TASKS) + "\n", encoding="utf-8")
    return {"dir": d, "run": d / "run", "tasks": tasks}


@pytest.fixture(scope="module")
def models(tiny):
    return load_models(tiny["run"], ("plan",), env_id=ENV)


@pytest.fixture(scope="module")
def env():
    e = make(ENV)
    yield e
    e.close()


def _starts(env, n: int) -> np.ndarray:
    return np.stack([env.set_sim_state(start_state(env, parse(TASKS[0]), j)) for j in range(n)])


# -- the methods -----------------------------------------------------------------------------
def test_registered_as_open_loop_plan_model_methods_without_torch_at_import():
    for name in ("diffuser", "ltldog-s"):
        m = get_method(name)
        assert m.open_loop and m.requires == ("plan",) and m.settings(4, 1.0)["m"] == 1
    code = ("import sys, doppler_cli.planning.methods as m; "
            "assert 'diffuser' in m.method_names() and 'ltldog-s' in m.method_names(); "
            "assert 'torch' not in sys.modules")
    assert subprocess.run([sys.executable, "-c", code]).returncode == 0


def test_the_cli_temperature_mirror_is_the_scores_default():
    from doppler_cli.models.ltl_score import DEFAULT_TEMPERATURE
    from doppler_cli.planning.baselines import ltldog_s

    assert ltldog_s._DEFAULT_TEMPERATURE == DEFAULT_TEMPERATURE


@pytest.mark.parametrize("name", ["diffuser", "ltldog-s"])
def test_each_method_plans_one_valid_trajectory_from_the_start(name, models, env):
    method = get_method(name)
    assert method.horizon(models) == H
    states = _starts(env, 3)
    formulas = [parse(t) for t in TASKS]
    gen = torch.Generator().manual_seed(0)
    d = method.decide(models, states, formulas, method.settings(4, 1.0), gen)
    act = env.act_dim
    assert d.plans.shape == (3, H, act + env.obs_dim) and np.isfinite(d.plans).all()
    np.testing.assert_allclose(d.plans[:, 0, act:], states, atol=1e-5)  # inpainted start
    if name == "diffuser":
        assert np.isnan(d.scores).all()  # no score: the task is ignored
    else:
        from doppler_cli.models.ltl_score import LTLScore

        score = LTLScore(env.region_spec)
        want = score(formulas, torch.as_tensor(d.plans[:, 1:, act:act + 2]))
        np.testing.assert_allclose(d.scores, want.numpy(), rtol=1e-5, atol=1e-5)


def test_scale_zero_is_the_unguided_sampler_bit_for_bit(models, env):
    from doppler_cli.models.sampling import sample
    from doppler_cli.planning.baselines.diffuser import DiffuserMethod
    from doppler_cli.planning.baselines.ltldog_s import LTLDoGSMethod, ltl_guide

    states = _starts(env, 3)
    formulas = [parse(t) for t in TASKS]
    plans = []
    for method in (DiffuserMethod(), LTLDoGSMethod(scale=0.0)):
        gen = torch.Generator().manual_seed(5)
        plans.append(method.decide(models, states, formulas, method.settings(1, 0.0),
                                   gen).plans)
    assert np.array_equal(plans[0], plans[1])
    # the sampler itself: a guide at zeta 0 with K guide steps and variance scaling
    from doppler_cli.models.ltl_score import LTLScore

    model = models["plan"].model
    start = torch.as_tensor(states, dtype=torch.float32)
    guide = ltl_guide(model, LTLScore(env.region_spec), formulas)
    a = sample(model, start, 2, generator=torch.Generator().manual_seed(3))
    b = sample(model, start, 2, guide=guide, zeta=0.0, n_guide_steps=10,
               scale_by_variance=True, generator=torch.Generator().manual_seed(3))
    c = sample(model, start, 2, guide=guide, zeta=0.0, ps_steps=10,
               generator=torch.Generator().manual_seed(3))
    assert torch.equal(a, b) and torch.equal(a, c)


def test_ps_steps_leave_samples_that_already_satisfy_alone(models, env):
    # LTLDoG-S's update only acts on a sample whose estimate is not above the threshold: an
    # objective above it everywhere gives the unguided draw, bit for bit, at any scale
    from doppler_cli.models.sampling import sample

    model = models["plan"].model
    start = torch.as_tensor(_starts(env, 2), dtype=torch.float32)
    calls = []

    def happy(x0_hat, i):
        calls.append(i)
        return 1.0 + 0.0 * x0_hat.sum(dim=(2, 3))

    a = sample(model, start, 3, generator=torch.Generator().manual_seed(4))
    b = sample(model, start, 3, guide=happy, zeta=10.0, ps_steps=10,
               generator=torch.Generator().manual_seed(4))
    assert torch.equal(a, b) and calls  # the guide was asked, and nothing was moved

    def never(x0_hat, i):  # never satisfied: every guided step moves toward larger x
        return -1.0 + 1e-3 * x0_hat[..., -1, model.config.act_dim]

    c = sample(model, start, 3, guide=never, zeta=10.0, ps_steps=3,
               generator=torch.Generator().manual_seed(4))
    assert not torch.equal(a, c) and torch.isfinite(c).all()
    with pytest.raises(ValueError, match="give one"):
        sample(model, start, 1, guide=never, n_guide_steps=2, ps_steps=2)


def test_ltl_guidance_raises_the_satisfaction_score(models, env):
    from doppler_cli.planning.baselines.ltldog_s import LTLDoGSMethod

    states = _starts(env, 6)
    formulas = [parse("F p0")] * 6
    means = []
    for scale in (0.0, 10.0):
        m = LTLDoGSMethod(scale=scale)
        d = m.decide(models, states, formulas, m.settings(1, 0.0),
                     torch.Generator().manual_seed(1))
        means.append(float(np.mean(d.scores)))
    assert means[1] > means[0]


# -- the planner's open-loop path ------------------------------------------------------------
def _specs(env, n: int) -> list[EpisodeSpec]:
    out = []
    for i in range(n):
        f = parse(TASKS[i % len(TASKS)])
        out.append(EpisodeSpec(key=f"t:{i}#0", task=f"t:{i}", formula=f,
                               start=start_state(env, f, 0), seed=0, settings={"m": 1}))
    return out


@pytest.mark.parametrize("name", ["diffuser", "ltldog-s"])
def test_planning_mode_executes_the_one_plan_to_its_end(name, models, env):
    method = get_method(name)
    specs = _specs(env, 3)
    config = PlannerConfig(batch=8).resolve(H - 1, env.max_episode_steps, method.open_loop)
    results = list(run_episodes(specs, method=method, models=models, config=config,
                                mode="planning", make_env=lambda: make(ENV),
                                act_dim=env.act_dim))
    # the same decision, drawn from each episode's generator as the planner draws it
    gen = [torch.Generator().manual_seed(sampling_seed(s)) for s in specs]
    states = np.stack([env.set_sim_state(s.start) for s in specs])
    phis = [progress(s.formula, set(np.array(env.region_spec.propositions)[lab.astype(bool)]))
            for s, lab in zip(specs, env.label(states), strict=True)]
    plans = method.decide(models, states.astype(np.float64), phis, {"m": 1}, gen).plans
    for r, plan in zip(results, plans, strict=True):
        assert r.decision_steps == [0]  # one decision per episode
        assert r.steps <= H - 1
        if r.end == "open":
            assert r.steps == H - 1  # ran to the plan's end, then judged (LTLf)
        np.testing.assert_allclose(r.obs, plan[:r.steps + 1, env.act_dim:].astype(np.float32),
                                   atol=1e-6)


@pytest.mark.parametrize("name", ["diffuser", "ltldog-s"])
def test_rollout_with_a_perturbation_keeps_the_one_plan(name, models, env):
    method = get_method(name)
    specs = _specs(env, 2)
    config = PlannerConfig(batch=8, perturb=PerturbConfig(count=1, window=(3, 4))).resolve(
        H - 1, env.max_episode_steps, method.open_loop)
    results = list(run_episodes(specs, method=method, models=models, config=config,
                                mode="rollout", make_env=lambda: make(ENV),
                                act_dim=env.act_dim))
    for r in results:
        assert r.decision_steps == [0]
        if r.end == "open":  # the perturbation step takes a step without using the plan
            assert r.steps == H - 1 + len(r.perturbations) and len(r.perturbations) == 1


def test_open_loop_stub_is_not_replanned_after_a_perturbation(env, no_models):
    class OpenLine(LineMethod):
        open_loop = True

    method = OpenLine(target=(3.45, 1.95), horizon=12)
    spec = EpisodeSpec(key="t:1#0", task="t:1", formula=parse("F p3"),
                       start=np.array([1.95, 2.0, 0.0, 0.0]), seed=0, settings={})
    config = PlannerConfig(perturb=PerturbConfig(count=1, window=(2, 2))).resolve(11, 600, True)
    (r,) = list(run_episodes([spec], method=method, models=no_models, config=config,
                             mode="rollout", make_env=lambda: make(ENV), act_dim=2))
    assert method.calls == [1] and r.decision_steps == [0] and r.perturbed[2] == 1
    assert r.steps == 12  # 11 plan steps + the teleport, then the plan is used up


# -- the command line ------------------------------------------------------------------------
@pytest.mark.parametrize("name", ["diffuser", "ltldog-s"])
def test_plan_and_rollout_commands_run_the_baseline(name, tiny, tmp_path):
    plans = tmp_path / f"{name}.jsonl"
    assert _cli("plan", "--ltl-file", tiny["tasks"], "--env", ENV, "--models", tiny["run"],
                "--method", name, "--starts", 1, "--threads", 1, "-o", plans) == 0
    def strict(token: str) -> float:
        raise AssertionError(f"{token} in a plan stream: not JSON (jq refuses it)")

    recs = [json.loads(x, parse_constant=strict) for x in plans.read_text().splitlines()[1:]]
    assert len(recs) == 3 and all(r["replans"] == 1 and r["method"] == name for r in recs)
    if name == "diffuser":  # no score of its own: null, not NaN
        assert all(r["scores"] == [None] for r in recs)
    assert all(set(r["models"]) == {"plan"} and r["steps"] <= H - 1 for r in recs)
    out = tmp_path / f"{name}.zarr"
    assert _cli("rollout", plans, "--perturb", "-o", out) == 0


def test_guide_scale_reaches_the_sampler_and_the_records(tiny, tmp_path, capsys):
    """plan --guide-scale: at 0, ltldog-s's plans are diffuser's bit for bit (the scale is the
    one the sampler used, not only a label); the records carry it, so the report's label
    names it; a method without LTL guidance refuses the flag (one line, exit 2)."""
    def plans(method: str, *extra) -> list[dict]:
        out = tmp_path / f"{method}{''.join(map(str, extra))}.jsonl"
        assert _cli("plan", "--ltl-file", tiny["tasks"], "--env", ENV, "--models",
                    tiny["run"], "--method", method, "--starts", 1, "--threads", 1, *extra,
                    "-o", out) == 0
        return [json.loads(x) for x in out.read_text().splitlines()[1:]]

    plain = plans("diffuser")
    zero = plans("ltldog-s", "--guide-scale", 0)
    assert [r["states"] for r in zero] == [r["states"] for r in plain]
    assert all(r["settings"]["scale"] == 0.0 for r in zero)
    assert method_label("ltldog-s", zero[0]["settings"]) == "ltldog-s (scale=0)"
    default = plans("ltldog-s")
    assert method_label("ltldog-s", default[0]["settings"]) == "ltldog-s"
    capsys.readouterr()
    assert _cli("plan", "--ltl-file", tiny["tasks"], "--env", ENV, "--models", tiny["run"],
                "--method", "diffuser", "--guide-scale", 1, "-o", tmp_path / "no.jsonl") == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--guide-scale" in err[0] and not (tmp_path / "no.jsonl").exists()


def test_a_run_folder_without_plan_pt_is_a_one_line_error(tiny, tmp_path, capsys):
    (tmp_path / "empty").mkdir()
    assert _cli("plan", "--ltl-file", tiny["tasks"], "--env", ENV, "--models",
                tmp_path / "empty", "--method", "diffuser", "-o", tmp_path / "x.jsonl") == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "plan.pt" in err[0]


# -- cross-episode windows (the plan model's training data) ----------------------------------
def test_merge_episodes_joins_only_continuing_cuts():
    from doppler_cli.learn.windows import merge_episodes, window_starts

    ends = np.array([5, 9, 20, 24])
    merged = merge_episodes(ends, np.array([True, False, True]))
    assert merged.tolist() == [9, 24]
    starts = window_starts(merged, 6)
    assert starts.tolist() == [0, 1, 2, 3, *range(9, 19)]  # spans 5 and 20, never 9
    with pytest.raises(ValueError):
        merge_episodes(ends, np.array([True]))


def test_chained_maze2d_data_is_one_stream_and_reset_data_is_not():
    from doppler_cli.envs.collect import collect
    from doppler_cli.errors import InputError
    from doppler_cli.learn.train_diffusion import TrainingData
    from doppler_cli.learn.windows import continuous_boundaries

    for chain in (True, False):
        got = collect(ENV, steps=4000, seed=1, collector_settings={"chain": chain})
        data = TrainingData.from_arrays(got.arrays, got.attrs)
        cont = continuous_boundaries(data.obs[:, :2], data.episode_ends)
        if chain:
            assert cont.all() and data.chained
            assert data.window_ends(True).tolist() == [4000]
            assert data.window_ends(False) is data.episode_ends
        else:
            assert cont.mean() < 0.2  # a reset jumps across the maze
            with pytest.raises(InputError, match="--cross-episodes"):
                data.window_ends(True)


def test_shard_parts_never_share_a_window(tmp_path):
    from doppler_cli.learn.train_diffusion import load_training_data

    for i in range(2):
        assert _cli("collect", "--env", ENV, "--steps", 2000, "--seed", 0, "--shard",
                    f"{i}/2", "-o", tmp_path / "parts") == 0
    data = load_training_data(tmp_path / "parts")
    ends = data.window_ends(True)
    assert data.part_ends is not None and len(data.part_ends) == 2
    assert ends.tolist() == data.part_ends.tolist() == [1000, 2000]
