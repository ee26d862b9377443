"""Diffusion checkpoints (DESIGN §3.3): one ``.pt`` loadable with ``torch.load(weights_only=True)``.

Format ``doppler.diffusion/1``, a dict of plain values and tensors::

    format        "doppler.diffusion/1"
    config        DiffusionConfig.to_dict(): obs_dim, act_dim, horizon, n_diffusion_steps, dim,
                  dim_mults, kernel_size, clip_denoised, inpaint, position_dims
    state_dict    the temporal U-Net's EMA weights (the weights sampling uses)
    normalizer    {"mins": (D,), "maxs": (D,)} float32, over [action, obs]
    env_id, env_spec   the env the data came from (dataset attrs)
    training      steps, final loss, batch size, lr, seed, dataset path and content hash
    provenance    DESIGN §3.7 provenance (not hashed)
    content_hash  sha256 over everything but provenance, as ``doppler diff`` computes it

The training state for ``--resume`` is a separate file (see ``learn.train_diffusion``) written
with the same helpers, so it is also safe to load with ``weights_only=True``.

The critic (``doppler.critic/1``) and regressor (``doppler.regressor/1``) checkpoints share this
layout and its generic helpers: :func:`checkpoint_payload` (the dict and its content hash),
:func:`save_checkpoint`, :func:`rebuild_checkpoint` (format tag check, model rebuilt, one-line
errors) and :func:`load_checkpoint` (``weights_only=True`` load, env check, metadata).
"""

from __future__ import annotations

import os
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TypeVar

import torch

from doppler_cli.artifacts import atomic_output
from doppler_cli.artifacts.diff import _flatten, checkpoint_content_hash
from doppler_cli.artifacts.torchfile import load_weights_only
from doppler_cli.errors import InputError

from .diffusion import DiffusionConfig, OptionDiffusion
from .normalizer import LimitsNormalizer

FORMAT = "doppler.diffusion/1"
_UNHASHED = ("provenance", "content_hash")
M = TypeVar("M", bound=torch.nn.Module)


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
    """``torch.load(weights_only=True)`` on CPU; InputError (one line) when unreadable, not a
    ``torch.save`` archive, or holding code (see :mod:`doppler_cli.artifacts.torchfile`)."""
    p = Path(path)
    # Refuses raw pickles and archives that hold code with a plain one-line message.
    obj = load_weights_only(p, what=what)
    if not isinstance(obj, dict):
        raise InputError(f"not a doppler {what} (top level is {type(obj).__name__})", path=str(p))
    return obj


# -- any model's checkpoint ---------------------------------------------------------------------
def checkpoint_payload(
    fmt: str,
    *,
    config: Mapping[str, Any],
    state_dict: Mapping[str, torch.Tensor],
    normalizer: Mapping[str, Any],
    env_id: str,
    env_spec: Mapping[str, Any],
    training: Mapping[str, Any],
    provenance: Mapping[str, Any] | None,
    extra: Mapping[str, Any] | None = None,
) -> dict[str, Any]:
    """The checkpoint dict of format ``fmt`` with its content hash: ``format, config,
    state_dict, normalizer, env_id, env_spec, *extra, training, content_hash[, provenance]``
    (the key order the checkpoints have always had; provenance is not hashed)."""
    payload: dict[str, Any] = {
        "format": fmt,
        "config": dict(config),
        "state_dict": {k: v.detach().cpu().clone() for k, v in state_dict.items()},
        "normalizer": normalizer,
        "env_id": env_id,
        "env_spec": dict(env_spec),
        **dict(extra or {}),
        "training": dict(training),
    }
    digest = content_hash(payload)
    payload["content_hash"] = digest
    if provenance is not None:
        payload["provenance"] = {**provenance, "content_hash": digest}
    return payload


def save_checkpoint(path: str | os.PathLike[str], payload: Mapping[str, Any],
                    *, force: bool = False) -> None:
    """Write a :func:`checkpoint_payload` atomically (refuses an existing file unless
    ``force``)."""
    save_torch_atomic(path, payload, force=force)


def build_model(payload: Mapping[str, Any], config_type: Any,
                model_type: Callable[[Any, LimitsNormalizer], M],
                weights_of: Callable[[M], torch.nn.Module] | None = None) -> M:
    """``model_type(config_type.from_dict(config), normalizer)`` with the payload's weights
    loaded into it (or into ``weights_of(model)``, e.g. the diffusion model's net): the
    ``build`` of :func:`rebuild_checkpoint` for the usual layout."""
    config = config_type.from_dict(dict(payload["config"]))
    normalizer = LimitsNormalizer.from_state(dict(payload["normalizer"]))
    model = model_type(config, normalizer)
    (weights_of(model) if weights_of is not None else model).load_state_dict(
        dict(payload["state_dict"]))
    return model


def rebuild_checkpoint(payload: Mapping[str, Any], *, fmt: str, what: str,
                       build: Callable[[Mapping[str, Any]], M], where: str = "<checkpoint>"
                       ) -> M:
    """The model of a checkpoint dict (CPU, eval mode): InputError unless its format is
    ``fmt``, or when ``build(payload)`` fails on missing or mis-shaped entries."""
    if payload.get("format") != fmt:
        raise InputError(f"not a {what} checkpoint (format {payload.get('format')!r}, "
                         f"expected {fmt!r})", path=where)
    try:
        model = build(payload)
    except (KeyError, ValueError, TypeError, RuntimeError) as exc:
        detail = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise InputError(f"damaged {what} checkpoint ({detail[:200]})", path=where) from None
    return model.eval()


@dataclass(kw_only=True)
class LoadedCheckpoint:
    """What every loaded checkpoint carries beside its model (the ``Loaded*`` classes add
    the model under their own name; keyword-only, as :func:`load_checkpoint`'s metadata is
    passed)."""

    env_id: str
    env_spec: dict[str, Any]
    training: dict[str, Any]
    content_hash: str | None
    path: Path


def load_checkpoint(path: str | os.PathLike[str], *, fmt: str, what: str,
                    build: Callable[[Mapping[str, Any]], M], env_id: str | None = None,
                    env_noun: str = "checkpoint") -> tuple[M, dict[str, Any], dict[str, Any]]:
    """Load (``torch.load(weights_only=True)``) and rebuild a checkpoint of format ``fmt``;
    with ``env_id`` given refuse (InputError, exit 2) one for another env ("<env_noun> is for
    env ..."). Returns ``(model on the CPU, the payload, the Loaded* metadata: env_id,
    env_spec, training, content_hash, path)``."""
    p = Path(path)
    payload = load_torch(p, what=f"{what} checkpoint")
    model = rebuild_checkpoint(payload, fmt=fmt, what=what, build=build, where=str(p))
    ck_env = str(payload.get("env_id"))
    if env_id is not None and ck_env != env_id:
        raise InputError(f"{env_noun} is for env '{ck_env}', not '{env_id}'", path=str(p))
    meta = {"env_id": ck_env, "env_spec": dict(payload.get("env_spec") or {}),
            "training": dict(payload.get("training") or {}),
            "content_hash": payload.get("content_hash"), "path": p}
    return model, payload, meta


# -- the diffusion model ------------------------------------------------------------------------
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
    return checkpoint_payload(
        FORMAT, config=model.config.to_dict(),
        state_dict=state_dict if state_dict is not None else model.net.state_dict(),
        normalizer=model.normalizer.to_state(), env_id=env_id, env_spec=env_spec,
        training=training, provenance=provenance)


# Kept by name: what the trainer and the tests call.
save_diffusion = save_checkpoint


@dataclass(kw_only=True)
class LoadedDiffusion(LoadedCheckpoint):
    """A loaded checkpoint: the model (eval mode, on ``device``) and its metadata."""

    model: OptionDiffusion


def _build_diffusion(payload: Mapping[str, Any]) -> OptionDiffusion:
    # The checkpoint holds the U-Net's weights (the schedule buffers are rebuilt).
    return build_model(payload, DiffusionConfig, OptionDiffusion, lambda m: m.net)


def model_from_payload(payload: Mapping[str, Any], *, where: str = "<checkpoint>"
                       ) -> OptionDiffusion:
    """Rebuild the model of a checkpoint dict (CPU, eval mode)."""
    return rebuild_checkpoint(payload, fmt=FORMAT, what="diffusion", build=_build_diffusion,
                              where=where)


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
    model, _, meta = load_checkpoint(path, fmt=FORMAT, what="diffusion", build=_build_diffusion,
                                     env_id=env_id)
    cfg, where = model.config, str(meta["path"])
    if obs_dim is not None and cfg.obs_dim != obs_dim:
        raise InputError(f"checkpoint has obs_dim {cfg.obs_dim}, expected {obs_dim}", path=where)
    if act_dim is not None and cfg.act_dim != act_dim:
        raise InputError(f"checkpoint has act_dim {cfg.act_dim}, expected {act_dim}", path=where)
    return LoadedDiffusion(model=model.to(device), **meta)
