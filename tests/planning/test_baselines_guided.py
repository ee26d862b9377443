"""The guided baselines ``q-guidance`` and ``ltldog-r`` on tiny models trained here: valid
plans, scale 0 is the unguided sampler bit for bit, the guidance gradient points up the
objective, and the CLI plans (and refuses a regressor trained for another plan model)."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest
import torch

from doppler_cli.cli import main
from doppler_cli.ltl import parse
from doppler_cli.models.sampling import sample
from doppler_cli.planning.baselines.ltldog_r import LtldogRMethod, regressor_guided_sample
from doppler_cli.planning.baselines.q_guidance import QGuidanceMethod
from doppler_cli.planning.methods import get_method, load_models

ENV = "maze2d-medium"
TASKS = ["~p2 U (p5 & (~p3 U p0))", "~p2 U p3"]


def _cli(*args) -> int:
    return main([str(a) for a in args])


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    """A run folder with diffusion.pt + critic.pt (tiny, k = 7) and plan.pt (tiny, H = 16) +
    regressor.pt, a second plan model, a task file, and dataset start states."""
    old = torch.get_num_threads()
    torch.set_num_threads(1)
    d = tmp_path_factory.mktemp("guided")
    tasks = d / "tasks-train.txt"
    tasks.write_text("\n".join(TASKS) + "\n", encoding="utf-8")
    run = d / "run"
    try:
        assert _cli("collect", "--env", ENV, "--steps", 2000, "--seed", 0, "-o",
                    d / "data.zarr") == 0
        assert _cli("label", d / "data.zarr") == 0
        assert _cli("closure", tasks, "--env", ENV, "-o", d / "closure.json") == 0
        common = ["--preset", "tiny", "--threads", 1]
        assert _cli("train-diffusion", d / "data.zarr", "-o", run / "diffusion.pt",
                    "--steps", 20, *common) == 0
        assert _cli("train-critic", d / "data.zarr", "--diffusion", run / "diffusion.pt",
                    "--closure", d / "closure.json", "-o", run / "critic.pt", "--steps", 10,
                    "--eval-pairs", 0, *common) == 0
        assert _cli("train-diffusion", d / "data.zarr", "-o", run / "plan.pt", "--horizon", 16,
                    "--steps", 20, *common) == 0
        assert _cli("train-regressor", d / "data.zarr", "--plan", run / "plan.pt", "--closure",
                    d / "closure.json", "-o", run / "regressor.pt", "--steps", 20,
                    *common) == 0
        assert _cli("train-diffusion", d / "data.zarr", "-o", d / "other-plan.pt", "--horizon",
                    16, "--steps", 20, "--seed", 1, *common) == 0
    finally:
        torch.set_num_threads(old)
    from doppler_cli.artifacts import open_dataset

    with open_dataset(d / "data.zarr") as ds:
        obs = np.array(ds["data/obs"])
    states = obs[[10, 500, 1500]].astype(np.float64)
    return {"dir": d, "run": run, "tasks": tasks, "states": states}


def _formulas(n: int):
    return [parse(TASKS[i % len(TASKS)]) for i in range(n)]


def _gen(seed: int = 0) -> torch.Generator:
    return torch.Generator().manual_seed(seed)


@pytest.mark.parametrize("name", ["q-guidance", "ltldog-r"])
def test_each_method_plans_a_valid_trajectory(tiny, name):
    method = get_method(name)
    models = load_models(tiny["run"], method.requires, env_id=ENV)
    states = tiny["states"]
    settings = method.settings(4, 1.0)
    decision = method.decide(models, states, _formulas(len(states)), settings, _gen())
    h = method.horizon(models)
    assert h == (16 if name == "ltldog-r" else 8)
    assert decision.plans.shape == (3, h, 6)
    assert np.isfinite(decision.plans).all() and np.isfinite(decision.scores).all()
    np.testing.assert_allclose(decision.plans[:, 0, 2:], states, atol=1e-5)  # row 0 = start
    if name == "ltldog-r":
        assert method.open_loop and settings == {"m": 1, "guide_scale": 50.0,
                                                 "n_guide_steps": 10, "guide_off_last": 2}
        assert ((decision.scores >= 0) & (decision.scores <= 1)).all()  # σ(R)
    else:
        assert not method.open_loop and settings["q_scale"] == 1.0
        assert decision.candidates is not None and decision.candidates.shape == (3, 4, h, 6)
        # the executed option is the critic's argmax among the candidates
        from doppler_cli.models.critic import score

        q = score(models["critic"].critic, states, _formulas(3), decision.candidates)
        np.testing.assert_allclose(decision.scores, q.max(dim=1).values.numpy(), rtol=1e-6)


def test_q_guidance_at_scale_zero_is_doppler_iid_bit_for_bit(tiny):
    iid = get_method("doppler-iid")
    models = load_models(tiny["run"], iid.requires, env_id=ENV)
    states, formulas = tiny["states"], _formulas(3)
    a = iid.decide(models, states, formulas, iid.settings(4, 0.0), _gen(5))
    q0 = QGuidanceMethod(scale=0.0)
    b = q0.decide(models, states, formulas, q0.settings(4, 0.0), _gen(5))
    assert np.array_equal(a.candidates, b.candidates) and np.array_equal(a.plans, b.plans)
    # and a nonzero scale changes the draw
    q1 = QGuidanceMethod()
    c = q1.decide(models, states, formulas, q1.settings(4, 0.0), _gen(5))
    assert not np.array_equal(a.candidates, c.candidates)


def test_ltldog_r_at_scale_zero_is_the_unguided_sampler_bit_for_bit(tiny):
    models = load_models(tiny["run"], ("plan", "regressor"), env_id=ENV)
    plan, reg = models["plan"].model, models["regressor"].model
    start = torch.as_tensor(tiny["states"], dtype=torch.float32)
    want = sample(plan, start, 1, generator=_gen(3))[:, 0]
    for kwargs in ({"scale": 0.0}, {"n_guide_steps": 0}):
        got = regressor_guided_sample(plan, reg, start, _formulas(3), generator=_gen(3),
                                      **kwargs)
        assert torch.equal(got, want), kwargs
    method = LtldogRMethod(scale=0.0)
    dec = method.decide(models, tiny["states"], _formulas(3), method.settings(1, 0.0), _gen(3))
    np.testing.assert_array_equal(dec.plans, want.numpy().astype(np.float64))
    guided = regressor_guided_sample(plan, reg, start, _formulas(3), generator=_gen(3))
    assert not torch.equal(guided, want)
    # ... so ltldog-r at scale 0 and diffuser are the same plans: the baselines differ only
    # by the guidance
    diffuser = get_method("diffuser")
    ref = diffuser.decide(models, tiny["states"], _formulas(3), diffuser.settings(1, 0.0),
                          _gen(3))
    np.testing.assert_array_equal(dec.plans, ref.plans)


def _mean_x(traj: torch.Tensor) -> torch.Tensor:
    """Mean normalized x position over the rows after the start (channel 2 = obs x)."""
    return traj[..., 1:, 2].mean(dim=-1)


class _IdentityDenoiser(torch.nn.Module):
    """x0_hat(x_t) = x_t. The tiny models trained here predict nearly the same x0_hat from
    any x_t (20 steps of training), so no guidance through them can move a sample; with this
    stand-in the guided update's direction is visible and exact."""

    def time_features(self, t: torch.Tensor) -> list[torch.Tensor]:
        return [torch.zeros(len(t), 1, 1)]

    def forward(self, x, t=None, feats=None):
        return x


def test_q_guidance_gradient_raises_q_on_a_stub_critic(tiny):
    """A stub Q1 = mean normalized x of the option: guidance must move the options (and the
    chosen one) toward larger x than the unguided draw from the same noise."""
    method = get_method("q-guidance")
    models = load_models(tiny["run"], method.requires, env_id=ENV)
    models["diffusion"].model.net = _IdentityDenoiser()
    critic = models["critic"].critic
    k, obs_dim = critic.config.k, critic.config.obs_dim

    def stub_q(state, option, emb, nxt=None):  # option features: obs of steps 1..k flattened
        return option.reshape(*option.shape[:-1], k, obs_dim)[..., 0].mean(dim=-1) \
            + 0.0 * state.sum(-1) + 0.0 * emb.sum(-1)

    critic.q1.value = stub_q  # type: ignore[method-assign]
    states = np.repeat(tiny["states"], 3, axis=0)  # 9 decisions
    formulas = _formulas(len(states))
    plain = QGuidanceMethod(scale=0.0)
    guided = QGuidanceMethod()  # the default scale
    a = plain.decide(models, states, formulas, plain.settings(4, 0.0), _gen(1))
    b = guided.decide(models, states, formulas, guided.settings(4, 0.0), _gen(1))
    assert b.scores.mean() > a.scores.mean() + 0.1, (a.scores, b.scores)
    norm = models["diffusion"].model.normalizer
    xa = _mean_x(norm.normalize(torch.as_tensor(a.candidates, dtype=torch.float32)))
    xb = _mean_x(norm.normalize(torch.as_tensor(b.candidates, dtype=torch.float32)))
    assert (xb > xa).all(), (xa, xb)


def test_ltldog_r_gradient_points_up_a_stub_regressor(tiny):
    """A stub R = 5 * mean normalized x: the guided plan ends up further in +x."""
    models = load_models(tiny["run"], ("plan", "regressor"), env_id=ENV)
    plan, reg = models["plan"].model, models["regressor"].model
    plan.net = _IdentityDenoiser()

    def stub_logits(x_t, t, emb):  # x_t (B, D, H): channel 2 is obs x
        return 5.0 * x_t[:, 2, 1:].mean(dim=-1) + 0.0 * emb.sum(-1)

    reg.logits = stub_logits  # type: ignore[method-assign]
    start = torch.as_tensor(np.repeat(tiny["states"], 2, axis=0), dtype=torch.float32)
    f = _formulas(len(start))
    plain = regressor_guided_sample(plan, reg, start, f, scale=0.0, generator=_gen(2),
                                    normalized=True)
    guided = regressor_guided_sample(plan, reg, start, f, generator=_gen(2), normalized=True)
    assert (_mean_x(guided) > _mean_x(plain) + 0.1).all(), (_mean_x(plain), _mean_x(guided))
    # the last off_last = 2 steps are unguided: guidance stops where the reference stops it
    seen = []
    regressor_guided_sample(plan, _Recorder(reg, seen), start, f, generator=_gen(2))
    assert sorted(set(seen)) == list(range(2, plan.n_steps)) and len(seen) == 10 * (
        plan.n_steps - 2)


class _Recorder:
    """A regressor stand-in that records the diffusion step of every guidance call."""

    def __init__(self, reg, seen: list[int]) -> None:
        self.config, self.embed, self._reg, self._seen = reg.config, reg.embed, reg, seen

    def logits(self, x_t, t, emb):
        self._seen.append(int(t[0]))
        return self._reg.logits(x_t, t, emb)


def test_regressor_guided_sample_checks_its_inputs(tiny):
    models = load_models(tiny["run"], ("plan", "regressor", "diffusion"), env_id=ENV)
    plan, reg = models["plan"].model, models["regressor"].model
    start = torch.as_tensor(tiny["states"], dtype=torch.float32)
    with pytest.raises(ValueError, match="regressor is for horizon 16"):
        regressor_guided_sample(models["diffusion"].model, reg, start, _formulas(3))
    with pytest.raises(ValueError, match="2 formulas for 3 starts"):
        regressor_guided_sample(plan, reg, start, _formulas(2))


# -- the CLI ------------------------------------------------------------------------------------
def _plan_args(tiny, run, method, out):
    return ["plan", "--ltl-file", tiny["tasks"], "--env", ENV, "--models", run, "--method",
            method, "--starts", 1, "--max-options", 3, "--threads", 1, "-o", out]


@pytest.mark.parametrize("method", ["q-guidance", "ltldog-r"])
def test_cli_plans_and_rolls_out(tiny, method, tmp_path):
    out = tmp_path / "plans.jsonl"
    assert _cli(*_plan_args(tiny, tiny["run"], method, out)) == 0
    recs = [json.loads(x) for x in out.read_text().splitlines()[1:]]
    assert len(recs) == 2 and all(r["method"] == method for r in recs)
    roles = {"q-guidance": {"diffusion", "critic"}, "ltldog-r": {"plan", "regressor"}}[method]
    assert set(recs[0]["models"]) == roles
    if method == "ltldog-r":  # one open-loop plan: 15 steps, one decision
        assert all(r["steps"] <= 15 for r in recs)
    assert _cli("rollout", out, "-o", tmp_path / "roll.zarr") == 0


def test_cli_refuses_a_regressor_of_another_plan_model(tiny, tmp_path, run_cli):
    run = tmp_path / "run"
    run.mkdir()
    shutil.copy(tiny["run"] / "regressor.pt", run / "regressor.pt")
    shutil.copy(tiny["dir"] / "other-plan.pt", run / "plan.pt")
    out = tmp_path / "plans.jsonl"
    res = run_cli(*_plan_args(tiny, run, "ltldog-r", out))
    assert res.code == 2, res.err
    # Refused when the run folder is loaded (the regressor names its plan model's hash).
    errors = [x for x in res.err.strip().splitlines() if x.startswith("doppler: error:")]
    assert len(errors) == 1 and "trained for plan model" in errors[0], res.err
    assert str(run / "regressor.pt") in errors[0] and not out.exists()


def test_q_guidance_feeds_a_next_formula_critic_phi_progressed_along_the_rows():
    """With ``next_formula`` the guide's H reads φ_k of the options' rows as they stand (the
    labels are piecewise constant in the rows, so the gradient flows through H alone)."""
    from types import SimpleNamespace

    from doppler_cli.ltl import progress_trace
    from doppler_cli.models.critic import CriticConfig, TwinCritic
    from doppler_cli.models.normalizer import LimitsNormalizer
    from doppler_cli.models.rgcn import FormulaGraphs
    from doppler_cli.planning.baselines.q_guidance import q_guide

    regions = {"propositions": ["p0", "p1"], "position_dims": [0, 1], "regions": [
        {"name": "p0", "kind": "box", "center": [-0.9, 0.0], "half": [0.1, 1.0]},
        {"name": "p1", "kind": "box", "center": [0.9, 0.0], "half": [0.1, 1.0]}]}
    torch.manual_seed(0)
    cfg = CriticConfig(obs_dim=2, act_dim=1, horizon=3, propositions=("p0", "p1"),
                       hidden=(8,), gnn_layers=1, option_labels=regions,
                       known_reward={"gamma": 0.5, "true_terminal": True}, next_formula=True)
    critic = TwinCritic(cfg, LimitsNormalizer(np.array([-1, -1, -1], np.float32),
                                              np.array([1, 1, 1], np.float32)))
    phi = "~p1 U (p0 & (~p1 U p1))"
    guide = q_guide(critic, SimpleNamespace(unnormalize=lambda x: x),
                    torch.zeros(1, 2), [phi])
    seen = {}
    real = critic.q1.value

    def spy(state, option, emb, nxt=None):
        seen["nxt"] = nxt
        return real(state, option, emb, nxt)

    critic.q1.value = spy  # type: ignore[method-assign]
    x0 = torch.zeros(1, 2, 3, 3, requires_grad=True)  # two options: p0 at row 1, all free
    with torch.no_grad():
        x0[0, 0, 1, 1] = -0.9
    q = guide(x0, 0)
    q.sum().backward()
    assert x0.grad is not None and q.shape == (1, 2)
    f = parse(phi, ("p0", "p1"))
    want = [progress_trace(f, [{"p0"}, set()])[-1], progress_trace(f, [set(), set()])[-1]]
    assert want[0] != want[1]
    emb = critic.embed1(FormulaGraphs(want, ("p0", "p1")).all())
    torch.testing.assert_close(seen["nxt"], emb[None])
