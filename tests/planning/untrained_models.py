"""Untrained option model and critic of maze2d-medium's shapes (horizon 8, T = 4 diffusion
steps), and one planning episode of ``doppler`` over them: for the tests of the planner's
per-record sampler settings (``precision``, ``sampling_steps``), which compare episodes of
the same seed under different settings byte for byte. Imported by those tests."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import torch

from doppler_cli.envs.registry import make
from doppler_cli.ltl import parse
from doppler_cli.planning.methods import Models, get_method
from doppler_cli.planning.planner import EpisodeSpec, PlannerConfig, run_episodes
from doppler_cli.planning.records import plan_record

ENV = "maze2d-medium"
START = np.array([1.0, 1.0, 0.0, 0.0])
T = 4


def nets() -> tuple[torch.nn.Module, torch.nn.Module]:
    """The option model and the twin critic, seeded (torch.manual_seed(0)), in eval mode."""
    from doppler_cli.models.critic import CriticConfig, TwinCritic
    from doppler_cli.models.diffusion import DiffusionConfig, build_model
    from doppler_cli.models.normalizer import LimitsNormalizer

    env = make(ENV)
    props = tuple(env.region_spec.propositions)
    env.close()
    torch.manual_seed(0)
    lo = np.array([-1, -1, 0, 0, -5, -5], np.float32)
    hi = np.array([1, 1, 6.5, 6.5, 5, 5], np.float32)
    cfg = DiffusionConfig(obs_dim=4, act_dim=2, horizon=8, n_diffusion_steps=T, dim=8,
                          dim_mults=(1, 2))
    critic = TwinCritic(CriticConfig(obs_dim=4, act_dim=2, horizon=8, propositions=props,
                                     hidden=(16,), gnn_hidden=8, gnn_layers=1),
                        LimitsNormalizer(lo, hi)).eval()
    return build_model(cfg, LimitsNormalizer(lo, hi)).eval(), critic


def loaded_models() -> Models:
    """:func:`nets` as the planner's model set (no files behind them)."""
    from doppler_cli.models.checkpoint import LoadedDiffusion
    from doppler_cli.models.critic import LoadedCritic

    diffusion, critic = nets()
    path = Path("<random>")
    return Models(loaded={
        "diffusion": LoadedDiffusion(model=diffusion, env_id=ENV, env_spec={}, training={},
                                     content_hash=None, path=path),
        "critic": LoadedCritic(critic=critic, env_id=ENV, env_spec={}, training={},
                               content_hash=None, path=path)})


def plan_episode(models: Models, settings: dict[str, Any]) -> tuple[Any, dict]:
    """One ``doppler`` planning episode of ``F p0`` from :data:`START` (seed 0, 2 options)
    under ``settings``: the planner's result and its plan record."""
    method = get_method("doppler")
    spec = EpisodeSpec(key="t:1#0", task="t:1", formula=parse("F p0"), start=START, seed=0,
                       settings=settings)
    config = PlannerConfig(max_options=2).resolve(method.horizon(models) - 1, 600)
    env = make(ENV)
    try:
        (r,) = list(run_episodes([spec], method=method, models=models, config=config,
                                 mode="planning", make_env=lambda: make(ENV),
                                 act_dim=env.act_dim))
        record = plan_record(r, env_id=ENV, method="doppler", models={}, planner={},
                             split="train", start_index=0,
                             propositions=list(env.region_spec.propositions))
    finally:
        env.close()
    return r, record


def trajectory_bytes(r: Any) -> bytes:
    """An episode's executed obs and actions as bytes, for exact comparisons."""
    return b"".join(np.ascontiguousarray(a).tobytes() for a in (r.obs, r.action))
