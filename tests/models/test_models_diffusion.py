"""The schedule's closed forms, the normalizer, the U-Net and the loss."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from doppler_cli.models import DiffusionConfig, LimitsNormalizer, OptionDiffusion, Schedule
from doppler_cli.models.diffusion import cosine_alphas_cumprod, cosine_betas
from doppler_cli.models.unet import TemporalUnet, count_parameters


def _f(t: float, T: int, s: float = 0.008) -> float:
    return math.cos(((t / T) + s) / (1 + s) * math.pi / 2) ** 2


@pytest.mark.parametrize("T", [2, 8, 16, 100])
def test_cosine_alpha_bar_closed_form(T):
    abar = cosine_alphas_cumprod(T)
    for t in range(T + 1):
        assert abar[t] == pytest.approx(_f(t, T) / _f(0, T), rel=1e-12, abs=1e-15)
    sch = Schedule.cosine(T)
    assert np.all((sch.betas >= 0) & (sch.betas <= 0.999))
    # The cumulative product of (1 - beta) is the closed form except where the clip bites
    # (only the last step, where abar(T) = 0 would need beta = 1).
    for t in range(T - 1):
        assert sch.alphas_cumprod[t] == pytest.approx(abar[t + 1], rel=1e-10)
    assert sch.betas[-1] == 0.999
    assert sch.alphas_cumprod[-1] == pytest.approx(sch.alphas_cumprod[-2] * 0.001, rel=1e-10)
    assert np.all(np.diff(sch.alphas_cumprod) < 0)


def test_betas_definition():
    T = 16
    abar = cosine_alphas_cumprod(T)
    betas = cosine_betas(T)
    np.testing.assert_allclose(betas[:-1], 1 - abar[1:-1] / abar[:-2], rtol=1e-12)


def test_posterior_coefficients_match_gaussian_conditioning():
    """q(x_{t-1} | x_t, x0) from Bayes' rule on the two Gaussians, against DDPM's formulas."""
    sch = Schedule.cosine(16)
    for t in range(1, 16):
        ac_prev = sch.alphas_cumprod[t - 1]
        beta = sch.betas[t]
        alpha = 1 - beta
        # prior x_{t-1} | x0 ~ N(sqrt(ac_prev) x0, 1 - ac_prev); x_t | x_{t-1} ~ N(sqrt(a) x, b)
        precision = 1 / (1 - ac_prev) + alpha / beta
        var = 1 / precision
        coef1 = var * math.sqrt(ac_prev) / (1 - ac_prev)
        coef2 = var * math.sqrt(alpha) / beta
        assert sch.posterior_variance[t] == pytest.approx(var, rel=1e-9)
        assert sch.posterior_mean_coef1[t] == pytest.approx(coef1, rel=1e-9)
        assert sch.posterior_mean_coef2[t] == pytest.approx(coef2, rel=1e-9)
    # t = 0: the posterior is x0 itself.
    assert sch.posterior_variance[0] == 0
    assert sch.posterior_mean_coef1[0] == pytest.approx(1.0)
    assert sch.posterior_mean_coef2[0] == pytest.approx(0.0)
    assert sch.posterior_std()[0] == 0


def test_q_sample_moments():
    cfg = DiffusionConfig(obs_dim=2, act_dim=1, horizon=4, n_diffusion_steps=8, dim=8,
                          dim_mults=(1, 2))
    model = OptionDiffusion(cfg, LimitsNormalizer(-np.ones(3), np.ones(3)))
    x0 = torch.full((20000, 3, 4), 0.5)
    t = torch.full((20000,), 5)
    g = torch.Generator().manual_seed(0)
    xt = model.q_sample(x0, t, torch.randn(x0.shape, generator=g))
    ac = model.schedule.alphas_cumprod[5]
    assert xt.mean().item() == pytest.approx(0.5 * math.sqrt(ac), abs=0.01)
    assert xt.var().item() == pytest.approx(1 - ac, rel=0.02)


def test_normalizer_round_trip_and_range():
    rng = np.random.default_rng(0)
    data = rng.normal(size=(500, 5)) * [1, 10, 0.1, 3, 0] + [0, 5, -2, 1, 7]
    norm = LimitsNormalizer.fit(data)
    x = torch.as_tensor(data, dtype=torch.float32)
    y = norm.normalize(x)
    assert y.min().item() >= -1 - 1e-6 and y.max().item() <= 1 + 1e-6
    assert torch.allclose(y[:, :4].amin(0), -torch.ones(4), atol=1e-6)
    assert torch.allclose(y[:, :4].amax(0), torch.ones(4), atol=1e-6)
    assert torch.all(y[:, 4] == 0)  # a constant dimension maps to 0, not NaN
    assert torch.allclose(norm.unnormalize(y), x, atol=1e-5)
    again = LimitsNormalizer.from_state(norm.to_state())
    assert torch.equal(again.normalize(x), y)
    with pytest.raises(ValueError):
        LimitsNormalizer.fit(np.array([[np.nan, 1.0]]))


def test_unet_shapes_params_and_time_features():
    net = TemporalUnet(6, 32, (1, 4, 8))
    assert 3.6e6 < count_parameters(net) < 3.8e6  # DESIGN §6.1's reference size (3.7 M)
    small = TemporalUnet(6, 16, (1, 2, 4)).eval()
    x = torch.randn(3, 6, 32)
    t = torch.tensor([0, 5, 15])
    with torch.no_grad():
        y = small(x, t)
        feats = small.time_features(t)
        assert torch.equal(small(x, feats=feats), y)
    assert y.shape == x.shape
    long = TemporalUnet(6, 8, (1, 2, 4, 8))
    assert long(torch.randn(1, 6, 384), torch.tensor([3])).shape == (1, 6, 384)


def test_config_validation_and_round_trip():
    cfg = DiffusionConfig(obs_dim=4, act_dim=2, horizon=32, dim=16, dim_mults=(1, 2, 4))
    assert DiffusionConfig.from_dict(cfg.to_dict()) == cfg
    assert cfg.cond_channels == (2, 3, 4, 5)
    assert cfg.position_channels == (2, 3)
    assert DiffusionConfig(obs_dim=4, act_dim=2, inpaint="position").cond_channels == (2, 3)
    with pytest.raises(ValueError, match="multiple of 4"):
        DiffusionConfig(obs_dim=4, act_dim=2, horizon=30, dim_mults=(1, 2, 4))
    with pytest.raises(ValueError):
        DiffusionConfig(obs_dim=4, act_dim=2, inpaint="nope")


def test_loss_ignores_inpainted_start():
    cfg = DiffusionConfig(obs_dim=2, act_dim=1, horizon=8, n_diffusion_steps=4, dim=8,
                          dim_mults=(1, 2))
    torch.manual_seed(0)
    model = OptionDiffusion(cfg, LimitsNormalizer(-np.ones(3), np.ones(3)))
    x0 = torch.rand(5, 3, 8) * 2 - 1
    t = torch.randint(4, (5,))
    noise = torch.randn_like(x0)
    loss = model.loss(x0, t, noise)
    loss.backward()
    assert loss.item() > 0 and math.isfinite(loss.item())
    # The start obs channels are inpainted from x0, so a different noisy start changes nothing.
    x_t = model.inpaint(model.q_sample(x0, t, noise), x0[:, :, :1])
    assert torch.equal(x_t[:, 1:, 0], x0[:, 1:, 0])
    assert not torch.equal(x_t[:, 0, 0], x0[:, 0, 0])  # the action at step 0 is not inpainted

