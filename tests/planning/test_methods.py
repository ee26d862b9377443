"""The methods with real (tiny) models: one sampler call and one critic call per batch of
decisions, argmax-Q selection, model loading and its refusals."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from doppler_cli.cli import main
from doppler_cli.errors import InputError
from doppler_cli.ltl import parse
from doppler_cli.planning.methods import get_method, load_models, method_names

ENV = "maze2d-medium"


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    d = tmp_path_factory.mktemp("methods")
    (d / "tasks.txt").write_text("~p2 U p3\n~p0 U (p1 & (~p2 U p4))\n", encoding="utf-8")
    old = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        for args in (
            ["collect", "--env", ENV, "--steps", "2000", "-o", str(d / "data.zarr")],
            ["label", str(d / "data.zarr")],
            ["closure", str(d / "tasks.txt"), "--env", ENV, "-o", str(d / "closure.json")],
            ["train-diffusion", str(d / "data.zarr"), "-o", str(d / "run" / "diffusion.pt"),
             "--preset", "tiny", "--steps", "20", "--threads", "1"],
            ["train-critic", str(d / "data.zarr"), "--diffusion", str(d / "run" / "diffusion.pt"),
             "--closure", str(d / "closure.json"), "-o", str(d / "run" / "critic.pt"),
             "--preset", "tiny", "--steps", "10", "--threads", "1", "--eval-pairs", "0"],
        ):
            assert main(args) == 0, args
    finally:
        torch.set_num_threads(old)
    return d / "run"


def test_registry_has_doppler_and_its_ablation():
    assert method_names()[:2] == ["doppler", "doppler-iid"]
    with pytest.raises(InputError, match="unknown method 'nope'.*doppler"):
        get_method("nope")


@pytest.mark.parametrize("name, sampler", [("doppler", "sample_diverse"),
                                           ("doppler-iid", "sample_iid")])
def test_one_sampler_call_and_one_critic_call_per_batch(run_dir, monkeypatch, name, sampler):
    import doppler_cli.models.critic as critic_mod
    import doppler_cli.models.sampling as sampling

    method = get_method(name)
    models = load_models(run_dir, method.requires, env_id=ENV)
    calls = {"sample": [], "score": []}
    real_sample, real_score = getattr(sampling, sampler), critic_mod.score

    def counting_sample(model, start, m=1, **kw):
        calls["sample"].append((tuple(start.shape), m))
        return real_sample(model, start, m, **kw)

    def counting_score(critic, states, formulas, options, **kw):
        q = real_score(critic, states, formulas, options, **kw)
        calls["score"].append(q)
        return q

    monkeypatch.setattr(sampling, sampler, counting_sample)
    monkeypatch.setattr(critic_mod, "score", counting_score)
    states = np.array([[1.0, 1.0, 0, 0], [3.0, 3.0, 0, 0], [5.0, 1.0, 0, 0]])
    formulas = [parse("~p2 U p3"), parse("~p0 U (p1 & (~p2 U p4))"), parse("~p2 U p3")]
    d = method.decide(models, states, formulas, method.settings(4, 1.0),
                      torch.Generator().manual_seed(0))
    assert calls["sample"] == [((3, 4), 4)]  # 3 states x M = 4 in ONE call
    (q,) = calls["score"]
    assert q.shape == (3, 4)
    h = models["diffusion"].model.config.horizon
    assert d.plans.shape == (3, h, 6) and d.candidates.shape == (3, 4, h, 6)
    best = q.argmax(dim=1).numpy()
    assert np.allclose(d.plans, d.candidates[np.arange(3), best])
    assert np.allclose(d.scores, q.max(dim=1).values.numpy())
    assert np.allclose(d.plans[:, 0, 2:], states, atol=1e-5)  # options start at the state


@pytest.mark.parametrize("value", ["min", "mean"])
def test_critic_value_ranks_the_options_by_that_twin_value(run_dir, monkeypatch, value):
    import doppler_cli.models.critic as critic_mod

    method = get_method("doppler")
    models = load_models(run_dir, method.requires, env_id=ENV)
    seen, real_score = {}, critic_mod.score

    def spy(critic, states, formulas, options, **kw):
        seen["which"] = kw.get("which")
        seen["options"] = options
        return real_score(critic, states, formulas, options, **kw)

    monkeypatch.setattr(critic_mod, "score", spy)
    states = np.array([[1.0, 1.0, 0, 0], [3.0, 3.0, 0, 0]])
    formulas = [parse("~p2 U p3"), parse("~p0 U (p1 & (~p2 U p4))")]
    d = method.decide(models, states, formulas, {**method.settings(4, 1.0), "value": value},
                      torch.Generator().manual_seed(0))
    assert seen["which"] == value
    # the twin values, recomputed here from the two heads (Fujimoto et al.'s clipped double Q)
    critic = models["critic"].critic
    q1 = real_score(critic, states, formulas, seen["options"], which="q1")
    q_min = real_score(critic, states, formulas, seen["options"], which="min")
    q_mean = real_score(critic, states, formulas, seen["options"], which="mean")
    q2 = 2 * q_mean - q1
    want = torch.minimum(q1, q2) if value == "min" else 0.5 * (q1 + q2)
    torch.testing.assert_close(q_min if value == "min" else q_mean, want, atol=1e-5, rtol=0)
    best = want.argmax(dim=1).numpy()
    assert np.allclose(d.plans, d.candidates[np.arange(2), best])
    assert np.allclose(d.scores, want.max(dim=1).values.numpy(), atol=1e-5)


@pytest.mark.parametrize("name", ["doppler", "doppler-iid"])
def test_an_episode_does_not_depend_on_the_batch_it_runs_in(run_dir, name):
    from doppler_cli.envs.registry import make
    from doppler_cli.planning.planner import EpisodeSpec, PlannerConfig, run_episodes
    from doppler_cli.planning.starts import start_states

    method = get_method(name)
    models = load_models(run_dir, method.requires, env_id=ENV)
    env = make(ENV)
    starts = start_states(env, "t", 3)
    env.close()
    specs = [EpisodeSpec(key=f"t#{j}", task="t", formula=parse("~p2 U p3"), start=s, seed=0,
                         settings=method.settings(4, 1.0)) for j, s in enumerate(starts)]
    h = models["diffusion"].model.config.horizon

    def run(batch):
        config = PlannerConfig(batch=batch, max_steps=24).resolve(h - 1, 600)
        return list(run_episodes(specs, method=method, models=models, config=config,
                                 mode="rollout", make_env=lambda: make(ENV), act_dim=2))

    alone, together = run(1), run(3)
    for a, b in zip(alone, together, strict=True):
        assert a.verdict == b.verdict and a.decision_steps == b.decision_steps
        np.testing.assert_allclose(a.obs, b.obs, atol=1e-4)


def test_load_models_refuses_other_hashes_envs_and_folders(run_dir, tmp_path):
    models = load_models(run_dir, ("diffusion", "critic"), env_id=ENV)
    files = models.files
    assert set(files) == {"diffusion", "critic"}
    with pytest.raises(InputError, match="incompatible or retrained"):
        load_models(run_dir, ("diffusion", "critic"),
                    expect={"diffusion": files["diffusion"]["content_hash"],
                            "critic": "sha256:" + "1" * 64})
    with pytest.raises(InputError, match="not 'maze2d-large'"):
        load_models(run_dir, ("diffusion",), env_id="maze2d-large")
    with pytest.raises(InputError, match="no diffusion model"):
        load_models(tmp_path, ("diffusion",))
    # a critic next to a diffusion model it was not trained on
    other = tmp_path / "other"
    other.mkdir()
    payload = torch.load(run_dir / "diffusion.pt", weights_only=True)
    payload["content_hash"] = "sha256:" + "2" * 64
    torch.save(payload, other / "diffusion.pt")
    (other / "critic.pt").write_bytes((run_dir / "critic.pt").read_bytes())
    with pytest.raises(InputError, match="trained on diffusion model"):
        load_models(other, ("diffusion", "critic"))
