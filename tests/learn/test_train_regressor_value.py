"""`train-regressor --target value`: LTLDoG-R's regressor as its reference trains it, a
regression (MSE) of the continuous satisfaction value tanh(rho) of each window, rho the smooth
robustness of models.ltl_score; the default target (classifier) is unchanged."""

from __future__ import annotations

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from doppler_cli.envs.regions import Region, RegionSpec
from doppler_cli.learn import regressor_config, train_regressor
from doppler_cli.learn.train_critic import CriticData
from doppler_cli.learn.train_regressor import resolve_config, train
from doppler_cli.learn.windows import transitions
from doppler_cli.ltl import build_closure
from doppler_cli.models import regressor
from doppler_cli.models.diffusion import DiffusionConfig, OptionDiffusion
from doppler_cli.models.ltl_score import LTLScore
from doppler_cli.models.normalizer import LimitsNormalizer
from doppler_cli.models.regressor import load_regressor

H = 12
# p0 at x <= -0.8, p1 at x >= 0.8 of a corridor x in [-1, 1] (y = 0), as boxes
REGIONS = RegionSpec((Region("p0", "box", (-0.9, 0.0), half=(0.1, 0.5)),
                      Region("p1", "box", (0.9, 0.0), half=(0.1, 0.5))))


def _corridor(n_episodes: int = 30, length: int = 40, seed: int = 0) -> CriticData:
    """x moves 0.1 per step in a held direction; labels by REGIONS."""
    rng = np.random.default_rng(seed)
    obs, act = [], []
    for _ in range(n_episodes):
        x, d = rng.uniform(-0.7, 0.7), rng.choice([-1, 0, 1])
        for _ in range(length):
            if rng.random() < 0.08:
                d = rng.choice([-1, 0, 1], p=[0.4, 0.2, 0.4])
            obs.append((x, 0.0))
            act.append((float(d),))
            x = float(np.clip(x + 0.1 * d, -1.0, 1.0))
    o = np.asarray(obs, np.float32)
    arrays = {"data/obs": o, "data/action": np.asarray(act, np.float32),
              "meta/episode_ends": np.arange(1, n_episodes + 1, dtype=np.int64) * length,
              "data/labels": REGIONS.label(o)}
    return CriticData.from_arrays(arrays, {"env_id": "corridor", "propositions": ["p0", "p1"]},
                                  content_hash="synthetic")


def _plan_model(data) -> OptionDiffusion:
    torch.manual_seed(0)
    cfg = DiffusionConfig(obs_dim=2, act_dim=1, horizon=H, n_diffusion_steps=8, dim=8,
                          dim_mults=(1, 2), position_dims=(0, 1))
    return OptionDiffusion(cfg, LimitsNormalizer.fit(transitions(data.obs, data.action)))


def _train(tmp_path, target: str, steps: int = 3, **over):
    data = _corridor()
    closure = build_closure(["F p1", "~p0 U p1"], ["p0", "p1"])
    config = resolve_config("tiny", {"steps": steps, "batch_size": 16, "eval_pairs": 0,
                                     "log_every": 1, "target": target, **over})
    out = tmp_path / f"{target}.pt"
    summary = train(data, closure, _plan_model(data), config, out, plan_hash="h", seed=0,
                    show_progress=False, threads=1, regions=REGIONS)
    return summary, out, data


def test_the_cli_mirror_of_the_targets_is_the_models():
    assert regressor_config.TARGETS == regressor.TARGETS


@pytest.mark.parametrize("target", ["classifier", "value"])
def test_a_tiny_run_of_each_target_loads_weights_only(tmp_path, target):
    summary, out, _ = _train(tmp_path, target)
    payload = torch.load(out, weights_only=True)
    if target == "classifier":  # the default records nothing new
        assert "target" not in payload["config"] and "target" not in summary
        assert "target" not in payload["training"]
    else:
        assert payload["config"]["target"] == "value" and summary["target"] == "value"
    assert load_regressor(out, env_id="corridor").target == target
    state = torch.load(out.with_name(f"{target}.train.pt"), weights_only=True)
    assert ("target" in state["train_config"]) == (target == "value")


def test_the_value_loss_is_mse_against_tanh_of_the_smooth_score(tmp_path, monkeypatch):
    calls, windows = [], []
    real_mse, real_values = F.mse_loss, train_regressor.window_values

    def mse(inp, tgt, *a, **k):
        out = real_mse(inp, tgt, *a, **k)
        calls.append((inp.detach().clone(), tgt.detach().clone(), float(out.detach())))
        return out

    def values(score, xy, formulas, starts, horizon, scale):
        out = real_values(score, xy, formulas, starts, horizon, scale)
        windows.append((list(formulas), np.array(starts), out.clone()))
        return out

    monkeypatch.setattr(F, "mse_loss", mse)
    monkeypatch.setattr(train_regressor, "window_values", values)
    summary, _, data = _train(tmp_path, "value", steps=1, value_scale=2.0)
    assert len(calls) == 1 and len(windows) == 1  # one step, no held-out pairs
    inp, tgt, loss = calls[0]
    formulas, starts, v = windows[0]
    # the definition: tanh of the smooth robustness of rows start+1 .. start+H-1's positions,
    # over the value scale
    score = LTLScore(REGIONS)
    for j, (f, s) in enumerate(zip(formulas, starts, strict=True)):
        xy = torch.as_tensor(data.obs[s + 1:s + H, :2], dtype=torch.float32)[None]
        want = float(torch.tanh(score([f], xy) / 2.0)[0])
        assert float(v[j]) == pytest.approx(want, abs=1e-6)
    torch.testing.assert_close(tgt, v)
    assert loss == pytest.approx(float(((inp - tgt) ** 2).mean()), rel=1e-6)
    assert summary["final_loss"] == pytest.approx(loss, rel=1e-6)
    assert ((v >= -1) & (v <= 1)).all() and (v > 0).any() and (v < 0).any()


def test_a_target_not_known_is_refused():
    with pytest.raises(ValueError, match="target must be one of"):
        regressor.RegressorConfig(obs_dim=2, act_dim=1, horizon=H, n_diffusion_steps=8,
                                  propositions=("p0",), dim=8, target="ranking")
