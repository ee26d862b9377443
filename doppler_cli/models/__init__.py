"""Models: the option diffusion model (temporal U-Net, cosine DDPM with x0 prediction and
start inpainting, limits normalizer, EMA), its samplers (i.i.d., diversity-guided batch
sampling of Algorithm 2, and a generic gradient-guidance hook) and checkpoints.

Later additions (the R-GCN formula encoder, the option critic) live beside these.
"""

from .checkpoint import FORMAT, LoadedDiffusion, diffusion_payload, load_diffusion, save_diffusion
from .diffusion import DiffusionConfig, OptionDiffusion, Schedule, build_model
from .ema import EMA
from .normalizer import LimitsNormalizer
from .sampling import (
    Guide,
    diversity_guide,
    logdet_diversity,
    sample,
    sample_diverse,
    sample_iid,
    zeta_schedule,
)
from .unet import TemporalUnet

__all__ = [
    "EMA",
    "FORMAT",
    "DiffusionConfig",
    "Guide",
    "LimitsNormalizer",
    "LoadedDiffusion",
    "OptionDiffusion",
    "Schedule",
    "TemporalUnet",
    "build_model",
    "diffusion_payload",
    "diversity_guide",
    "load_diffusion",
    "logdet_diversity",
    "sample",
    "sample_diverse",
    "sample_iid",
    "save_diffusion",
    "zeta_schedule",
]
