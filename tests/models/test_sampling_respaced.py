"""Fewer reverse steps (``plan --sampling-steps K``): the respaced schedule of Nichol &
Dhariwal's Improved DDPM, the same trained model called at the kept original steps, and K = T
the default path bit for bit."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from doppler_cli.models import DiffusionConfig, LimitsNormalizer, OptionDiffusion
from doppler_cli.models.diffusion import Schedule
from doppler_cli.models.sampling import (
    _step_features,
    current_sampling_steps,
    sample,
    sample_diverse,
    sample_iid,
    sampling_steps,
)

T = 10


def _model(n_steps: int = T) -> OptionDiffusion:
    cfg = DiffusionConfig(obs_dim=4, act_dim=2, horizon=16, n_diffusion_steps=n_steps, dim=8,
                          dim_mults=(1, 2, 4))
    torch.manual_seed(3)
    lo = np.array([-1, -1, 0, 0, -5, -5], float)
    hi = np.array([1, 1, 7, 8, 5, 5], float)
    return OptionDiffusion(cfg, LimitsNormalizer(lo, hi)).eval()


START = torch.tensor([[0.5, -0.2, 3.0, 4.0], [-0.7, 0.1, 1.0, 6.0]])


def _gens() -> list[torch.Generator]:
    return [torch.Generator().manual_seed(s) for s in (11, 12)]


# -- the schedule -------------------------------------------------------------------------------
def test_all_steps_is_the_schedule_itself():
    sch = Schedule.cosine(T)
    same, kept = sch.respaced(T)
    assert kept == tuple(range(T))
    np.testing.assert_array_equal(same.alphas_cumprod, sch.alphas_cumprod)
    np.testing.assert_array_equal(same.betas, sch.betas)


@pytest.mark.parametrize("n_steps", [10, 16, 100])
def test_kept_steps_are_evenly_spaced_increasing_and_include_both_ends(n_steps):
    sch = Schedule.cosine(n_steps)
    for k in range(2, n_steps + 1):
        _, kept = sch.respaced(k)
        assert len(kept) == k and kept[0] == 0 and kept[-1] == n_steps - 1
        assert all(b > a for a, b in zip(kept[:-1], kept[1:], strict=True))
        stride = (n_steps - 1) / (k - 1)
        assert all(abs(t - j * stride) <= 0.5 for j, t in enumerate(kept))  # rounded grid
    _, one = sch.respaced(1)
    assert one == (n_steps - 1,)  # a single step denoises the noise itself


@pytest.mark.parametrize("k", [1, 2, 5, 9])
def test_the_respaced_schedule_keeps_the_noise_levels_of_the_kept_steps(k):
    sch = Schedule.cosine(T)
    new, kept = sch.respaced(k)
    ac = sch.alphas_cumprod[list(kept)]
    # the definition: abar'_j = abar_{t_j}, beta'_j = 1 - abar'_j / abar'_{j-1}
    np.testing.assert_allclose(new.alphas_cumprod, ac, rtol=1e-12)
    prev = np.concatenate([[1.0], ac[:-1]])
    np.testing.assert_allclose(new.betas, 1.0 - ac / prev, rtol=1e-12)
    # DDPM's posterior q(x_{t_{j-1}} | x_{t_j}, x0) between kept steps
    var = new.betas * (1.0 - prev) / (1.0 - ac)
    np.testing.assert_allclose(new.posterior_variance, var, rtol=1e-10, atol=1e-15)
    np.testing.assert_allclose(new.posterior_mean_coef1, new.betas * np.sqrt(prev) / (1 - ac),
                               rtol=1e-10)


def test_steps_out_of_range_are_refused():
    sch = Schedule.cosine(T)
    for k in (0, T + 1):
        with pytest.raises(ValueError):
            sch.respaced(k)
    model = _model()
    for k in (0, T + 1):
        with pytest.raises(ValueError, match="sampling steps"):
            sample(model, START, 2, steps=k)
    with pytest.raises(ValueError, match="sampling steps"):
        with sampling_steps(0):
            pass
    assert current_sampling_steps() is None


# -- the sampler --------------------------------------------------------------------------------
@pytest.mark.parametrize("kind", ["iid", "diverse"])
def test_all_steps_is_the_default_path_bit_for_bit(kind):
    model = _model()
    draw = (sample_iid if kind == "iid"
            else lambda *a, **kw: sample_diverse(*a, zeta=1.0, **kw))
    plain = draw(model, START, 3, generator=_gens(), normalized=True)
    explicit = sample(model, START, 3, generator=_gens(), normalized=True, steps=T,
                      **({} if kind == "iid" else
                         {"guide": _diversity(model), "zeta": 1.0}))
    with sampling_steps(T):
        block = draw(model, START, 3, generator=_gens(), normalized=True)
    assert current_sampling_steps() is None
    assert plain.numpy().tobytes() == explicit.numpy().tobytes() == block.numpy().tobytes()


def _diversity(model):
    from doppler_cli.models.sampling import diversity_guide

    return diversity_guide(model)


def _counting(model: OptionDiffusion, monkeypatch) -> list[int]:
    """Record the original step of every denoiser call (by which step's time features the
    network is given)."""
    ref = _step_features(model, torch.device("cpu"))
    real = model.predict_x0
    seen: list[int] = []

    def spy(x_t, cond, t=None, feats=None):
        (step,) = [s for s, fs in enumerate(ref)
                   if all(torch.equal(a, b) for a, b in zip(fs, feats, strict=True))]
        seen.append(step)
        return real(x_t, cond, t, feats)

    monkeypatch.setattr(model, "predict_x0", spy)
    return seen


@pytest.mark.parametrize("k", [1, 3, 6])
def test_k_steps_call_the_denoiser_k_times_at_the_original_steps(k, monkeypatch):
    model = _model()
    _, kept = model.schedule.respaced(k)
    seen = _counting(model, monkeypatch)
    out = sample(model, START, 3, generator=_gens(), steps=k)
    assert seen == list(reversed(kept))  # T-1 first, 0 last, nothing else
    seen.clear()
    assert out.shape == (2, 3, 16, 6) == sample_iid(model, START, 3).shape
    assert len(seen) == T  # the default runs all T
    seen.clear()
    with sampling_steps(k):
        out = sample_iid(model, START, 3, generator=_gens())
    assert seen == list(reversed(kept)) and len(seen) == k
    assert out.shape == (2, 3, 16, 6) and bool(torch.isfinite(out).all())


def test_fewer_steps_are_deterministic_and_not_the_default():
    model = _model()
    full = sample_iid(model, START, 3, generator=_gens())
    with sampling_steps(4):
        a = sample_iid(model, START, 3, generator=_gens())
        b = sample_iid(model, START, 3, generator=_gens())
    assert a.numpy().tobytes() == b.numpy().tobytes()
    assert not torch.equal(a, full)
    # the start stays inpainted exactly
    np.testing.assert_array_equal(a[:, :, 0, 2:].numpy(), full[:, :, 0, 2:].numpy())


def test_the_guide_sees_original_steps_and_the_last_off_last_loop_steps_are_unguided():
    model = _model()
    k, off_last = 5, 2
    _, kept = model.schedule.respaced(k)
    seen: list[int] = []

    def guide(x0, i):
        seen.append(i)
        return x0.sum(dim=(2, 3))

    with sampling_steps(k):
        sample(model, START, 2, guide=guide, zeta=0.1, off_last=off_last,
               generator=_gens())
    assert seen == [kept[j] for j in reversed(range(off_last, k))]


def test_a_zeta_sequence_is_read_at_the_original_steps():
    model = _model()
    k = 4
    _, kept = model.schedule.respaced(k)
    # guidance only at original step kept[2]: one guided step, at that index
    zeta = [0.0] * T
    zeta[kept[2]] = 0.1
    seen: list[int] = []

    def guide(x0, i):
        seen.append(i)
        return x0.sum(dim=(2, 3))

    sample(model, START, 2, guide=guide, zeta=zeta, off_last=0, generator=_gens(), steps=k)
    assert seen == [kept[2]]


def test_posterior_sampling_steps_judge_at_the_next_kept_step():
    model = _model()
    k = 4
    _, kept = model.schedule.respaced(k)
    seen: list[int] = []

    def guide(x0, i):
        seen.append(i)
        return torch.full(x0.shape[:2], -1.0) + 0 * x0.sum(dim=(2, 3))  # never satisfied

    sample(model, START, 1, guide=guide, zeta=0.1, off_last=1, ps_steps=1, generator=_gens(),
           steps=k)
    assert seen and set(seen) <= set(kept)
    assert kept[0] in seen  # the check at step j looks at x_{t_{j-1}} with t_{j-1}'s index


@pytest.mark.parametrize("k", [2, 4])
def test_the_loop_takes_the_posterior_between_kept_steps(k, monkeypatch):
    """A K-step chain with a fixed denoiser against DDPM's posterior written out from the
    definition: from x_{t_j} to x_{t_{j-1}} with abar' = abar at the kept steps, mean
    ``beta' sqrt(abar'_{j-1}) / (1 - abar'_j) x0 + (1 - abar'_{j-1}) sqrt(1 - beta') /
    (1 - abar'_j) x_t`` and variance ``beta' (1 - abar'_{j-1}) / (1 - abar'_j)``."""
    from doppler_cli.models.sampling import _randn

    model = _model()
    m, b = 3, START.shape[0]

    def denoise(x_t, cond, t=None, feats=None):
        return model.inpaint((0.5 * x_t + 0.1).clamp(-1.0, 1.0), cond)

    monkeypatch.setattr(model, "predict_x0", denoise)
    got = sample(model, START, m, generator=_gens(), normalized=True, steps=k)

    _, kept = model.schedule.respaced(k)
    ac = model.schedule.alphas_cumprod[list(kept)]
    prev = np.concatenate([[1.0], ac[:-1]])
    cfg = model.config
    shape = (b * m, cfg.transition_dim, cfg.horizon)
    gens = _gens()
    cond = model.start_condition(START).repeat_interleave(m, dim=0)
    x = model.inpaint(_randn(shape, gens, torch.device("cpu"), b), cond)
    for j in reversed(range(k)):
        x0 = denoise(x, cond)
        if j == 0:
            break
        beta = 1.0 - ac[j] / prev[j]
        mean = (beta * np.sqrt(prev[j]) / (1.0 - ac[j]) * x0
                + (1.0 - prev[j]) * np.sqrt(1.0 - beta) / (1.0 - ac[j]) * x)
        std = np.sqrt(beta * (1.0 - prev[j]) / (1.0 - ac[j]))
        x = model.inpaint(mean + std * _randn(shape, gens, torch.device("cpu"), b), cond)
    want = x0.view(b, m, cfg.transition_dim, cfg.horizon).transpose(2, 3)
    torch.testing.assert_close(got, want.float(), atol=1e-5, rtol=1e-5)


def test_no_more_steps_than_off_last_leaves_no_guided_step():
    model = _model()
    seen: list[int] = []

    def guide(x0, i):
        seen.append(i)
        return x0.sum(dim=(2, 3))

    guided = sample(model, START, 2, guide=guide, zeta=0.1, off_last=2, generator=_gens(),
                    steps=2)
    assert seen == []
    plain = sample(model, START, 2, generator=_gens(), steps=2)
    assert guided.numpy().tobytes() == plain.numpy().tobytes()
