"""Diffusion checkpoints (DESIGN §3): one ``.pt`` loadable with ``torch.load(weights_only=True)``.

Format ``doppler.diffusion/1``, a dict of plain values and tensors::

    format        "doppler.diffusion/1"
    config        DiffusionConfig.to_dict(): obs_dim, act_dim, horizon, n_diffusion_steps, dim,
                  dim_mults, kernel_size, clip_denoised, inpaint, position_dims
    state_dict    the temporal U-Net's EMA weights (the weights sampling uses)
    normalizer    {"mins": (D,), "maxs": (D,)} float32, over [action, obs]
    env_id, env_spec   the env the data came from (dataset attrs)
    training      steps, final loss, batch size, lr, seed, dataset path and content hash
    provenance    DESIGN §3 provenance (not hashed)
    content_hash  sha256 over everything but provenance, as ``doppler diff`` computes it

The training state for ``--resume`` is a separate file (see ``learn.train_diffusion``) written
with the same helpers, so it is also safe to load with ``weights_only=True``.
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch

from doppler_cli.artifacts import atomic_output
from doppler_cli.artifacts.diff import _flatten, checkpoint_content_hash
from doppler_cli.errors import InputError

from .diffusion import DiffusionConfig, OptionDiffusion
from .normalizer import LimitsNormalizer

FORMAT = "doppler.diffusion/1"
_UNHASHED = ("provenance", "content_hash")


def content_hash(payload: Mapping[str, Any]) -> str:
    """The checkpoint's content hash (provenance excluded), identical to ``doppler diff``'s."""
    leaves: dict[str, Any] = {}
    # Reuse diff's flattening so the stored hash is the one `doppler diff` reports.
    _flatten({k: v for k, v in payload.items() if k not in _UNHASHED}, "", leaves)
    return checkpoint_content_hash(leaves)


def save_torch_atomic(path: str | os.PathLike[str], payload: Mapping[str, Any],
                      *, force: bool = False) -> None:
    """torch.save to a temporary sibling, then rename into place (refuses unless ``force``)."""
    with atomic_output(path, force=force) as tmp:
        torch.save(dict(payload), tmp)


def load_torch(path: str | os.PathLike[str], *, what: str = "checkpoint") -> dict[str, Any]:
    """``torch.load(weights_only=True)`` on CPU; InputError (one line) when unreadable."""
    p = Path(path)
    if not p.exists():
        raise InputError("no such file or directory", path=str(p))
    try:
        obj = torch.load(p, map_location="cpu", weights_only=True)
    except Exception as exc:  # noqa: BLE001 - any unpickling failure is bad input
        detail = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise InputError(f"not a readable {what} ({detail[:200]})", path=str(p)) from None
    if not isinstance(obj, dict):
        raise InputError(f"not a doppler {what} (top level is {type(obj).__name__})", path=str(p))
    return obj


def diffusion_payload(
    model: OptionDiffusion,
    *,
    env_id: str,
    env_spec: Mapping[str, Any],
    training: Mapping[str, Any],
    provenance: Mapping[str, Any] | None,
    state_dict: Mapping[str, torch.Tensor] | None = None,
) -> dict[str, Any]:
    """The checkpoint dict (with its content hash) for ``model``.

    ``state_dict`` overrides the net's weights (the trainer passes the EMA net's).
    """
    weights = state_dict if state_dict is not None else model.net.state_dict()
    payload: dict[str, Any] = {
        "format": FORMAT,
        "config": model.config.to_dict(),
        "state_dict": {k: v.detach().cpu().clone() for k, v in weights.items()},
        "normalizer": model.normalizer.to_state(),
        "env_id": env_id,
        "env_spec": dict(env_spec),
        "training": dict(training),
    }
    digest = content_hash(payload)
    payload["content_hash"] = digest
    if provenance is not None:
        payload["provenance"] = {**provenance, "content_hash": digest}
    return payload


def save_diffusion(path: str | os.PathLike[str], payload: Mapping[str, Any],
                   *, force: bool = False) -> None:
    """Write a payload from :func:`diffusion_payload` atomically."""
    save_torch_atomic(path, payload, force=force)


@dataclass
class LoadedDiffusion:
    """A loaded checkpoint: the model (eval mode, on ``device``) and its metadata."""

    model: OptionDiffusion
    env_id: str
    env_spec: dict[str, Any]
    training: dict[str, Any]
    content_hash: str | None
    path: Path


def model_from_payload(payload: Mapping[str, Any], *, where: str = "<checkpoint>"
                       ) -> OptionDiffusion:
    """Rebuild the model of a checkpoint dict (CPU, eval mode)."""
    if payload.get("format") != FORMAT:
        raise InputError(
            f"not a diffusion checkpoint (format {payload.get('format')!r}, expected {FORMAT!r})",
            path=where,
        )
    try:
        config = DiffusionConfig.from_dict(dict(payload["config"]))
        normalizer = LimitsNormalizer.from_state(dict(payload["normalizer"]))
        model = OptionDiffusion(config, normalizer)
        model.net.load_state_dict(dict(payload["state_dict"]))
    except (KeyError, ValueError, TypeError, RuntimeError) as exc:
        detail = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise InputError(f"damaged diffusion checkpoint ({detail[:200]})", path=where) from None
    return model.eval()


def load_diffusion(
    path: str | os.PathLike[str],
    *,
    device: str | torch.device = "cpu",
    env_id: str | None = None,
    obs_dim: int | None = None,
    act_dim: int | None = None,
) -> LoadedDiffusion:
    """Load a diffusion checkpoint; with ``env_id``/``obs_dim``/``act_dim`` given, refuse
    (InputError, exit 2) a checkpoint trained for another env or other sizes."""
    p = Path(path)
    payload = load_torch(p, what="diffusion checkpoint")
    model = model_from_payload(payload, where=str(p))
    ck_env = str(payload.get("env_id"))
    if env_id is not None and ck_env != env_id:
        raise InputError(f"checkpoint is for env '{ck_env}', not '{env_id}'", path=str(p))
    cfg = model.config
    if obs_dim is not None and cfg.obs_dim != obs_dim:
        raise InputError(f"checkpoint has obs_dim {cfg.obs_dim}, expected {obs_dim}", path=str(p))
    if act_dim is not None and cfg.act_dim != act_dim:
        raise InputError(f"checkpoint has act_dim {cfg.act_dim}, expected {act_dim}", path=str(p))
    return LoadedDiffusion(
        model=model.to(device),
        env_id=ck_env,
        env_spec=dict(payload.get("env_spec") or {}),
        training=dict(payload.get("training") or {}),
        content_hash=payload.get("content_hash"),
        path=p,
    )
