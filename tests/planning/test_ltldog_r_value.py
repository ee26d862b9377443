"""ltldog-r with a value regressor (``train-regressor --target value``): guided by ∇R, and a
sample whose predicted value is positive is left where it is (the reference's early stop);
a classifier checkpoint keeps the ∇ log σ(R) guide."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from doppler_cli.ltl import parse
from doppler_cli.models.diffusion import DiffusionConfig, OptionDiffusion
from doppler_cli.models.normalizer import LimitsNormalizer
from doppler_cli.models.regressor import RegressorConfig, SatisfactionRegressor
from doppler_cli.planning.baselines.ltldog_r import regressor_guided_sample, value_objective

H, T = 8, 6
PROPS = ("p0", "p1")


def _models(target: str, high: float = 100.0):
    """An untrained tiny plan model (maze2d shapes) and a regressor whose R is a stub: about
    ``high`` for start 0 (far above 0 whatever x_t, by default), below 0 for start 1, both
    rising with the mean obs x."""
    torch.manual_seed(0)
    rows = torch.randn(500, 6)
    norm = LimitsNormalizer.fit(rows.numpy())
    plan = OptionDiffusion(DiffusionConfig(obs_dim=4, act_dim=2, horizon=H, n_diffusion_steps=T,
                                           dim=8, dim_mults=(1, 2)), norm).eval()
    reg = SatisfactionRegressor(RegressorConfig(obs_dim=4, act_dim=2, horizon=H,
                                                n_diffusion_steps=T, propositions=PROPS, dim=8,
                                                dim_mults=(1,), target=target),
                                LimitsNormalizer.fit(rows.numpy())).eval()

    def stub(x_t, t, emb):  # x_t (B, D, H): channel 2 is obs x
        mean_x = x_t[:, 2, 1:].mean(dim=-1)
        offset = torch.tensor([high, -100.0])[:x_t.shape[0]]
        return offset + mean_x + 0.0 * emb.sum(-1)

    reg.logits = stub  # type: ignore[method-assign]
    return plan, reg


def _draw(plan, reg, scale):
    start = torch.tensor([[1.0, 1.0, 0.0, 0.0], [2.0, 2.0, 0.0, 0.0]])
    gens = [torch.Generator().manual_seed(s) for s in (3, 4)]  # one per start, as the planner
    return regressor_guided_sample(plan, reg, start, [parse("F p0", PROPS)] * 2, scale=scale,
                                   generator=gens, normalized=True)


def test_the_value_objective_has_no_gradient_where_the_value_is_positive():
    v = torch.tensor([2.0, -1.0, 0.0], requires_grad=True)
    (g,) = torch.autograd.grad(value_objective(v).sum(), v)
    assert g.tolist() == [0.0, 1.0, 1.0]  # R > 0 stops; R = 0 is not yet satisfied (y > 0)


def test_a_sample_whose_value_is_positive_is_left_unchanged():
    plan, reg = _models("value")
    plain = _draw(plan, reg, 0.0)
    guided = _draw(plan, reg, 50.0)
    torch.testing.assert_close(guided[0], plain[0], rtol=0, atol=0)  # R > 0 throughout
    assert not torch.equal(guided[1], plain[1])  # the other (R < 0) is guided


def test_a_classifier_checkpoint_keeps_the_log_sigmoid_guide():
    plan, reg = _models("classifier", high=2.0)
    plain = _draw(plan, reg, 0.0)
    guided = _draw(plan, reg, 50.0)
    # ∇ log σ(R) does not stop at R > 0: the sample with R ~ 2 is moved too
    assert not torch.equal(guided[0], plain[0]) and not torch.equal(guided[1], plain[1])


@pytest.mark.parametrize("target", ["classifier", "value"])
def test_scale_zero_is_unguided_for_both_targets(target):
    plan, reg = _models(target)
    a, b = _draw(plan, reg, 0.0), _draw(plan, reg, 0.0)
    assert torch.equal(a, b) and np.isfinite(a.numpy()).all()
