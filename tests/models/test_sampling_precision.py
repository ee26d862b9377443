"""The sampler's denoiser precision (``plan --precision``): float32 unless a block says
otherwise, and bfloat16 a deterministic, finite variant close to float32."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from doppler_cli.models import DiffusionConfig, LimitsNormalizer, OptionDiffusion
from doppler_cli.models.sampling import (
    DEFAULT_PRECISION,
    PRECISIONS,
    current_precision,
    precision,
    sample,
    sample_diverse,
    sample_iid,
)


def _model() -> OptionDiffusion:
    cfg = DiffusionConfig(obs_dim=4, act_dim=2, horizon=16, n_diffusion_steps=6, dim=8,
                          dim_mults=(1, 2, 4))
    torch.manual_seed(3)
    lo = np.array([-1, -1, 0, 0, -5, -5], float)
    hi = np.array([1, 1, 7, 8, 5, 5], float)
    return OptionDiffusion(cfg, LimitsNormalizer(lo, hi)).eval()


START = torch.tensor([[0.5, -0.2, 3.0, 4.0], [-0.7, 0.1, 1.0, 6.0]])


def _draw(model, kind: str) -> torch.Tensor:
    gens = [torch.Generator().manual_seed(s) for s in (11, 12)]
    if kind == "diverse":
        return sample_diverse(model, START, 3, zeta=1.0, generator=gens, normalized=True)
    return sample_iid(model, START, 3, generator=gens, normalized=True)


def test_the_default_is_float32_and_an_explicit_float32_block_changes_nothing():
    assert DEFAULT_PRECISION == "float32" == current_precision()
    model = _model()
    for kind in ("diverse", "iid"):
        plain = _draw(model, kind)
        with precision("float32"):
            assert current_precision() == "float32"
            explicit = _draw(model, kind)
        assert plain.dtype == torch.float32
        assert plain.numpy().tobytes() == explicit.numpy().tobytes()


@pytest.mark.parametrize("kind", ["diverse", "iid"])
def test_bfloat16_is_finite_close_to_float32_deterministic_and_not_float32(kind):
    model = _model()
    ref = _draw(model, kind)
    with precision("bfloat16"):
        a = _draw(model, kind)
        b = _draw(model, kind)
    assert current_precision() == "float32"  # restored after the block
    assert a.dtype == torch.float32 and a.shape == ref.shape
    assert bool(torch.isfinite(a).all())
    assert a.numpy().tobytes() == b.numpy().tobytes()  # same seed, same bytes
    assert not torch.equal(a, ref)  # it did run in another precision
    gap = float((a - ref).abs().mean())
    if kind == "iid":
        # loose: bfloat16 keeps ~3 significant digits per denoiser call; units [-1, 1]
        assert float((a - ref).abs().max()) < 0.5 and gap < 0.05
    else:
        # the diversity gradient goes through the denoiser and amplifies its rounding (an
        # untrained net's nearly as much as a draw of other noise differs): only nearer
        other = sample_diverse(model, START, 3, zeta=1.0, normalized=True,
                               generator=[torch.Generator().manual_seed(s) for s in (21, 22)])
        assert gap < float((other - ref).abs().mean())
    # the start stays inpainted exactly (the condition is float32)
    np.testing.assert_array_equal(a[:, :, 0, 2:].numpy(), ref[:, :, 0, 2:].numpy())


def test_only_the_denoiser_runs_in_bfloat16_the_chain_stays_float32():
    model = _model()
    seen = []
    with precision("bfloat16"):
        sample(model, START, 2, guide=lambda x0, i: x0.sum(dim=(2, 3)), zeta=0.1,
               generator=torch.Generator().manual_seed(0),
               callback=lambda i, x, x0: seen.append((x.dtype, x0.dtype)))
    assert seen and all(d == (torch.float32, torch.float32) for d in seen)


def test_an_unknown_precision_is_refused_and_the_block_is_left_cleanly():
    assert PRECISIONS == ("float32", "bfloat16")
    with pytest.raises(ValueError, match="precision must be one of"):
        with precision("float16"):
            pass
    with pytest.raises(RuntimeError):
        with precision("bfloat16"):
            raise RuntimeError("inside")
    assert current_precision() == "float32"
