"""The sampler's fast paths compute the same floats as the plain definitions, bit for bit.

The U-Net blocks call ``torch.nn.functional`` on their submodules' parameters, and guided
sampling marks the weights as not requiring grad: the references here call the submodules
and keep the weights trainable, and must give identical outputs, gradients and samples.
"""

from __future__ import annotations

import numpy as np
import torch
import torch.nn.functional as F

from doppler_cli.models import DiffusionConfig, LimitsNormalizer, OptionDiffusion, sample
from doppler_cli.models.sampling import frozen, logdet_diversity, zeta_schedule


def _model(mults: tuple[int, ...] = (1, 2, 4), horizon: int = 16) -> OptionDiffusion:
    cfg = DiffusionConfig(obs_dim=4, act_dim=2, horizon=horizon, n_diffusion_steps=6, dim=8,
                          dim_mults=mults)
    torch.manual_seed(3)
    lo = np.array([-1, -1, 0, 0, -5, -5], float)
    hi = np.array([1, 1, 7, 8, 5, 5], float)
    return OptionDiffusion(cfg, LimitsNormalizer(lo, hi)).eval()


def _conv_block(cb, x):
    return F.mish(cb.norm(cb.conv(x)))


def _res_block(rb, x, bias):
    return _conv_block(rb.block2, _conv_block(rb.block1, x) + bias) + rb.residual(x)


def _time_biases(net, t):
    emb = net.time_mlp(torch.cat(_sin(t, net.dim), dim=-1))
    return [blk.time_linear(F.mish(emb)).unsqueeze(-1) for blk in net._blocks]


def _reference_net(net, x, feats):
    """Diffuser's temporal U-Net written with the submodules' own calls."""
    k, skips = 0, []
    for r1, r2, down in net.downs:
        x = _res_block(r2, _res_block(r1, x, feats[k]), feats[k + 1])
        k += 2
        skips.append(x)
        x = down(x)
    x = _res_block(net.mid2, _res_block(net.mid1, x, feats[k]), feats[k + 1])
    k += 2
    for r1, r2, up in net.ups:
        x = torch.cat((x, skips.pop()), dim=1)
        x = up(_res_block(r2, _res_block(r1, x, feats[k]), feats[k + 1]))
        k += 2
    return net.final_conv(_conv_block(net.final_block, x))


def _sin(t, dim):
    half = dim // 2
    freqs = torch.exp(torch.arange(half, dtype=torch.float32) * -(np.log(10000) / (half - 1)))
    args = t.float()[:, None] * freqs[None, :]
    return args.sin(), args.cos()


def test_unet_forward_and_gradients_equal_the_module_calls():
    model = _model().train()
    net = model.net
    x = torch.randn(5, 6, 16, generator=torch.Generator().manual_seed(0))
    t = torch.tensor([0, 1, 2, 3, 5])
    xa, xb = x.clone().requires_grad_(True), x.clone().requires_grad_(True)
    ya, yb = net(xa, t), _reference_net(net, xb, _time_biases(net, t))
    assert torch.equal(ya, yb)
    ga = torch.autograd.grad(ya.square().sum(), [xa, *net.parameters()])
    gb = torch.autograd.grad(yb.square().sum(), [xb, *net.parameters()])
    assert all(torch.equal(a, b) for a, b in zip(ga, gb, strict=True))  # training unchanged


def test_frozen_restores_only_what_it_froze():
    model = _model()
    model.net.final_conv.bias.requires_grad_(False)
    with frozen(model):
        assert not any(p.requires_grad for p in model.parameters())
    assert not model.net.final_conv.bias.requires_grad
    assert all(p.requires_grad for n, p in model.named_parameters() if n != "net.final_conv.bias")


def _reference_diverse(model, start, m, zeta, seeds):
    """Algorithm 2 as DESIGN §6.2 states it, trainable weights, per-start generators."""
    gens = [torch.Generator().manual_seed(s) for s in seeds]
    cfg, b = model.config, start.shape[0]
    shape = (m, cfg.transition_dim, cfg.horizon)

    def noise():
        return torch.cat([torch.randn(shape, generator=g) for g in gens])

    cond = model.start_condition(start).repeat_interleave(m, dim=0)
    zetas = zeta_schedule(zeta, model.n_steps)
    x = model.inpaint(noise(), cond)
    # every step's time biases from one call over all steps, as the sampler takes them
    with torch.no_grad():
        biases = _time_biases(model.net, torch.arange(model.n_steps))
    for i in reversed(range(model.n_steps)):
        xr = x.detach().requires_grad_(True)
        feats = [f[i:i + 1] for f in biases]
        x0 = model.inpaint(_reference_net(model.net, xr, feats).clamp(-1.0, 1.0), cond)
        grad = None
        if zetas[i] != 0.0:
            view = x0.view(b, m, cfg.transition_dim, cfg.horizon).transpose(2, 3)
            obj = logdet_diversity(view, cfg.position_channels)
            (grad,) = torch.autograd.grad(obj.sum(), xr)
        x0 = x0.detach()
        if i == 0:
            break
        x = model.coef1[i] * x0 + model.coef2[i] * x
        x = x.add(noise(), alpha=model.std[i])
        if grad is not None:
            x = x.add(grad, alpha=zetas[i])
        x = model.inpaint(x, cond)
    return x0.view(b, m, cfg.transition_dim, cfg.horizon).transpose(2, 3)


def test_guided_sample_equals_the_reference_loop_bit_for_bit():
    model = _model()
    start = torch.tensor([[3.0, 4.0, 0.0, 0.0], [1.0, 2.0, 1.0, -1.0]])
    got = sample(model, start, 3, guide=lambda x0, i: logdet_diversity(
        x0, model.config.position_channels), zeta=0.5,
        generator=[torch.Generator().manual_seed(s) for s in (7, 8)], normalized=True)
    # a batch this small runs on torch's native convolution (sampling._prefer_native_conv)
    old = torch.backends.mkldnn.enabled
    torch.backends.mkldnn.enabled = False
    try:
        want = _reference_diverse(model, start, 3, 0.5, (7, 8))
    finally:
        torch.backends.mkldnn.enabled = old
    assert torch.equal(got, want)
    assert all(p.requires_grad for p in model.parameters())
