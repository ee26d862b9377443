"""Samplers: inpainting, i.i.d. vs diversity-guided (Algorithm 2), the guidance hook."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from doppler_cli.models import (
    DiffusionConfig,
    LimitsNormalizer,
    OptionDiffusion,
    load_diffusion,
    logdet_diversity,
    sample,
    sample_diverse,
    sample_iid,
    zeta_schedule,
)


def _untrained(horizon: int = 8, steps: int = 6) -> OptionDiffusion:
    cfg = DiffusionConfig(obs_dim=4, act_dim=2, horizon=horizon, n_diffusion_steps=steps, dim=8,
                          dim_mults=(1, 2))
    torch.manual_seed(1)
    lo = np.array([-1, -1, 0, 0, -5, -5], float)
    hi = np.array([1, 1, 7, 8, 5, 5], float)
    return OptionDiffusion(cfg, LimitsNormalizer(lo, hi)).eval()


def _gen(seed: int = 0) -> torch.Generator:
    return torch.Generator().manual_seed(seed)


def _mean_pairwise(traj: torch.Tensor, ch: tuple[int, ...]) -> float:
    """Mean over start states and pairs of the mean per-step distance of position paths."""
    pos = traj[..., list(ch)]  # (B, M, H, 2)
    d = (pos[:, :, None] - pos[:, None, :]).norm(dim=-1).mean(-1)  # (B, M, M)
    m = pos.shape[1]
    return float(d.sum((1, 2)).mean() / (m * (m - 1)))


def test_shapes_and_zeta_schedule():
    model = _untrained()
    start = torch.tensor([[3.0, 4.0, 0.0, 0.0], [1.0, 2.0, 1.0, -1.0]])
    out = sample_iid(model, start, 3, generator=_gen())
    assert out.shape == (2, 3, 8, 6)
    assert out.requires_grad is False and not out.is_inference()
    z = zeta_schedule(1.0, 6)
    assert z == [0.0, 0.0, 1.0, 1.0, 1.0, 1.0]  # off for the last two reverse steps (i = 1, 0)
    assert zeta_schedule([0.5] * 6, 6, off_last=0) == [0.5] * 6
    with pytest.raises(ValueError):
        zeta_schedule([1.0, 2.0], 6)


@pytest.mark.parametrize("mode", ["iid", "diverse", "position"])
def test_inpainting_keeps_start_fixed_through_sampling(mode):
    model = _untrained()
    if mode == "position":
        cfg = DiffusionConfig(**{**model.config.to_dict(), "inpaint": "position"})
        model = OptionDiffusion(cfg, model.normalizer).eval()
    start = torch.tensor([[3.0, 4.0, 0.5, -0.5], [5.0, 1.0, 2.0, 2.0]])
    cond = model.start_condition(start).repeat_interleave(4, 0)
    ch = list(model.config.cond_channels)
    seen = []

    def check(i, x, x0):
        seen.append(i)
        assert torch.equal(x[:, ch, 0], cond[:, ch, 0])
        assert torch.equal(x0[:, ch, 0], cond[:, ch, 0])

    guide = None if mode == "iid" else (lambda x0, i: logdet_diversity(x0, (2, 3)))
    out = sample(model, start, 4, guide=guide, generator=_gen(), callback=check)
    assert seen == list(reversed(range(model.n_steps)))
    obs_ch = [c - model.config.act_dim for c in ch]
    expect = start[:, None, obs_ch].expand(-1, 4, -1)
    torch.testing.assert_close(out[:, :, 0, ch], expect, atol=1e-5, rtol=0)


def test_zeta_zero_equals_iid_bit_for_bit():
    model = _untrained()
    start = torch.tensor([[3.0, 4.0, 0.0, 0.0]] * 3)
    iid = sample_iid(model, start, 4, generator=_gen(7))
    div0 = sample_diverse(model, start, 4, zeta=0.0, generator=_gen(7))
    assert torch.equal(iid, div0)
    # A vanishing step through the autograd path stays next to the i.i.d. draw...
    tiny = sample_diverse(model, start, 4, zeta=1e-7, generator=_gen(7))
    torch.testing.assert_close(tiny, iid, atol=1e-3, rtol=0)
    # ...and a real one moves it.
    div = sample_diverse(model, start, 4, zeta=1.0, generator=_gen(7))
    assert not torch.allclose(div, iid, atol=1e-3)


def test_same_generator_same_samples():
    model = _untrained()
    start = torch.tensor([[3.0, 4.0, 0.0, 0.0]])
    assert torch.equal(sample_iid(model, start, 4, generator=_gen(3)),
                       sample_iid(model, start, 4, generator=_gen(3)))
    assert torch.equal(sample_diverse(model, start, 4, generator=_gen(3)),
                       sample_diverse(model, start, 4, generator=_gen(3)))


@pytest.mark.parametrize("mode", ["iid", "diverse"])
def test_one_generator_per_start_makes_each_start_independent_of_its_batch(mode):
    model = _untrained()
    starts = torch.tensor([[3.0, 4.0, 0.0, 0.0], [1.0, 2.0, 1.0, -1.0], [5.0, 6.0, 0.0, 0.0]])
    draw = sample_iid if mode == "iid" else sample_diverse
    together = draw(model, starts, 4, generator=[_gen(10 + j) for j in range(3)])
    for j in range(3):
        alone = draw(model, starts[j:j + 1], 4, generator=[_gen(10 + j)])
        torch.testing.assert_close(together[j:j + 1], alone, atol=1e-5, rtol=0)
    # a start's draw depends on its own generator, not on its neighbours'
    swapped = draw(model, starts, 4, generator=[_gen(10), _gen(99), _gen(12)])
    torch.testing.assert_close(swapped[[0, 2]], together[[0, 2]], atol=1e-5, rtol=0)
    assert not torch.allclose(swapped[1], together[1], atol=1e-3)
    with pytest.raises(ValueError, match="one generator per start"):
        draw(model, starts, 4, generator=[_gen(0)])


def test_logdet_gradient_matches_finite_differences():
    torch.manual_seed(0)
    x = torch.randn(2, 3, 5, 4, dtype=torch.float64, requires_grad=True)
    f = lambda v: logdet_diversity(v, (1, 2), eps=1e-3).sum()  # noqa: E731
    (g,) = torch.autograd.grad(f(x), x)
    num = torch.zeros_like(x)
    h = 1e-6
    flat, nflat = x.detach().view(-1), num.view(-1)
    for k in range(flat.numel()):
        e = torch.zeros_like(flat)
        e[k] = h
        nflat[k] = (f((flat + e).view_as(x)) - f((flat - e).view_as(x))) / (2 * h)
    torch.testing.assert_close(g, num, atol=1e-6, rtol=1e-5)
    # Only the position channels of steps 1.. carry gradient (step 0 is the shared start
    # only through the relative shift).
    assert torch.all(g[..., [0, 3]] == 0)


def test_logdet_gradient_through_the_denoiser_matches_finite_differences():
    """The gradient Algorithm 2 adds: d log det(L(x0_hat(x_t))) / d x_t, through the net."""
    model = _untrained().double()
    start = torch.tensor([[3.0, 4.0, 0.0, 0.0]], dtype=torch.float64)
    cond = model.start_condition(start).repeat_interleave(3, 0)
    g0 = torch.Generator().manual_seed(0)
    x = model.inpaint(torch.randn(3, 6, 8, generator=g0, dtype=torch.float64), cond)
    t = torch.full((3,), 4)
    # Keep the estimate inside (-1, 1): the clip is not differentiable at its edges.
    model.net.final_conv.weight.data *= 0.1
    model.net.final_conv.bias.data *= 0.1

    def f(v):
        x0 = model.predict_x0(v, cond, t)
        assert x0.abs().max() < 1
        return logdet_diversity(x0.view(1, 3, 6, 8).transpose(2, 3), (2, 3)).sum()

    xr = x.clone().requires_grad_(True)
    (g,) = torch.autograd.grad(f(xr), xr)
    rng = np.random.default_rng(0)
    h = 1e-6
    for _ in range(12):
        idx = (int(rng.integers(3)), int(rng.integers(6)), int(rng.integers(1, 8)))
        e = torch.zeros_like(x)
        e[idx] = h
        num = (f(x + e) - f(x - e)) / (2 * h)
        assert g[idx].item() == pytest.approx(num.item(), rel=1e-4, abs=1e-7)


def test_logdet_is_finite_for_identical_and_static_options():
    same = torch.zeros(1, 4, 6, 3)  # four options that never move: the norm floor and eps
    val = logdet_diversity(same, (0, 1))
    assert torch.isfinite(val).all()
    x = same.clone().requires_grad_(True)
    (g,) = torch.autograd.grad(logdet_diversity(x, (0, 1)).sum(), x)
    assert torch.isfinite(g).all()


def test_generic_guide_hook_steers_samples(trained_tiny, starts_of):
    path, data = trained_tiny
    model = load_diffusion(path).model
    start = starts_of(data, 8, model.config.horizon, seed=2)
    x_ch = model.config.position_channels[0]
    seen = []

    def guide(x0_hat, i):  # per-sample objective (B, M): how far along x the path lies
        seen.append(i)
        assert x0_hat.shape == (8, 2, model.config.horizon, 6)
        return 10 * x0_hat[:, :, :, x_ch].sum(-1)

    base = sample_iid(model, start, 2, generator=_gen(1))[..., x_ch].mean()
    weak = sample(model, start, 2, guide=guide, zeta=1.0, generator=_gen(1))[..., x_ch].mean()
    assert seen == list(range(model.n_steps - 1, 1, -1))  # guided steps; the last two plain
    strong = sample(model, start, 2, guide=guide, zeta=5.0, generator=_gen(1))[..., x_ch].mean()
    assert base < weak < strong, (base, weak, strong)


def test_diversity_guidance_spreads_a_trained_model(trained_tiny, starts_of):
    path, data = trained_tiny
    model = load_diffusion(path, env_id="maze2d-medium", obs_dim=4).model
    start = starts_of(data, 24, model.config.horizon, seed=1)
    ch = model.config.position_channels
    iid = sample_iid(model, start, 4, generator=_gen(5))
    div = sample_diverse(model, start, 4, zeta=1.0, generator=_gen(5))
    d_iid, d_div = _mean_pairwise(iid, ch), _mean_pairwise(div, ch)
    assert d_div > 1.2 * d_iid, (d_iid, d_div)


def test_a_guide_on_x_i_sees_the_noisy_sample_not_the_denoised_one():
    model = _untrained()
    start = torch.zeros(2, model.config.obs_dim)
    seen: list[torch.Tensor] = []
    inputs: list[torch.Tensor] = []

    def guide(view: torch.Tensor, i: int) -> torch.Tensor:
        seen.append(view.detach().clone())
        return view.sum(dim=(2, 3))

    def record(i: int, x: torch.Tensor, x0: torch.Tensor) -> None:
        inputs.append(x.detach().clone())

    sample(model, start, 1, guide=guide, zeta=0.0, off_last=0, n_guide_steps=1,
           guide_on="xt", generator=_gen(), normalized=True)
    assert not seen  # zeta 0: no guidance step at all
    sample(model, start, 1, guide=guide, zeta=1e-9, off_last=0, n_guide_steps=1,
           guide_on="xt", generator=_gen(), normalized=True, callback=record)
    # with a vanishing step the guide's input is x_i itself, as the chain's callback sees it
    first = seen[0][:, 0].transpose(1, 2)
    assert torch.allclose(first, inputs[0], atol=1e-6)
    with pytest.raises(ValueError, match="guide_on"):
        sample(model, start, 1, guide=guide, guide_on="xt", generator=_gen())
    with pytest.raises(ValueError, match="guide_on"):
        sample(model, start, 1, guide=guide, n_guide_steps=1, guide_on="x_t", generator=_gen())
