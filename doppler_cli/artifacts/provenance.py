"""Provenance: who made an artifact, from what, how (rides on every artifact, never hashed)."""

from __future__ import annotations

import functools
import importlib.metadata
import os
import platform
import subprocess
import sys
from collections.abc import Iterable, Mapping
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from doppler_cli.console import invocation

from .jsonutil import to_jsonable

PROVENANCE_SCHEMA = "doppler.provenance/1"
# Libraries whose versions matter for reproducing an artifact. They are reported only when
# already imported: provenance must not pay torch's import time in a stage that never uses it.
_LIBRARIES = ("numpy", "torch", "zarr", "h5py", "mujoco", "pymunk", "torch_geometric", "click")
# Import names whose distribution name differs.
_DISTRIBUTIONS = {"torch_geometric": "torch-geometric"}


@functools.lru_cache(maxsize=1)
def git_info() -> dict[str, Any]:
    """``{"commit": sha or None, "dirty": bool or None}`` of the repository holding the package."""
    here = Path(__file__).resolve().parent
    info: dict[str, Any] = {"commit": None, "dirty": None}
    try:
        out = subprocess.run(
            ["git", "-C", str(here), "rev-parse", "HEAD"],
            capture_output=True, text=True, timeout=5, check=False,
        )
        if out.returncode != 0:
            return info
        info["commit"] = out.stdout.strip() or None
        st = subprocess.run(
            ["git", "-C", str(here), "status", "--porcelain", "--untracked-files=no"],
            capture_output=True, text=True, timeout=5, check=False,
        )
        if st.returncode == 0:
            info["dirty"] = bool(st.stdout.strip())
    except (OSError, subprocess.SubprocessError):
        pass
    return info


def platform_info() -> dict[str, Any]:
    """Python, OS, machine and versions of the relevant libraries already imported."""
    libs: dict[str, str] = {}
    for name in _LIBRARIES:
        if name not in sys.modules:
            continue
        try:
            libs[name] = importlib.metadata.version(_DISTRIBUTIONS.get(name, name))
        except importlib.metadata.PackageNotFoundError:
            continue
    return {
        "python": platform.python_version(),
        "implementation": platform.python_implementation(),
        "os": f"{platform.system()} {platform.release()}",
        "machine": platform.machine(),
        "libraries": libs,
    }


def input_record(path: str | os.PathLike[str]) -> dict[str, Any]:
    """``{"path", "content_hash"}`` of one input; the hash is None for stdin or a missing path."""
    from .hashing import file_hash

    p = str(path)
    if p == "-" or not os.path.lexists(p):
        return {"path": p, "content_hash": None}
    return {"path": p, "content_hash": file_hash(p)}


def utc_now() -> str:
    """The current time in UTC, ISO 8601 with a ``Z`` suffix."""
    return datetime.now(UTC).strftime("%Y-%m-%dT%H:%M:%S.%fZ")


def make_provenance(
    *,
    argv: Iterable[str] | None,
    seed: int | None,
    config: Mapping[str, Any],
    inputs: Iterable[str | os.PathLike[str]] = (),
) -> dict[str, Any]:
    """Build the provenance dict of a new artifact.

    Fields: ``schema``, ``tool`` (name, version), ``git`` (commit, dirty), ``argv``, ``seed``,
    ``config`` (the resolved configuration), ``platform``, ``created`` (UTC ISO) and ``inputs``
    (each with its content hash). The artifact's own hash is added by :func:`finalize`.
    """
    from doppler_cli import __version__

    return {
        "schema": PROVENANCE_SCHEMA,
        "tool": {"name": "doppler", "version": __version__},
        "git": dict(git_info()),
        "argv": list(invocation() if argv is None else argv),
        "seed": seed,
        "config": to_jsonable(config),
        "platform": platform_info(),
        "created": utc_now(),
        "inputs": [input_record(p) for p in inputs],
    }


def finalize(provenance: Mapping[str, Any], content_hash: str) -> dict[str, Any]:
    """A copy of ``provenance`` with the artifact's own ``content_hash`` filled in."""
    out = dict(provenance)
    out["content_hash"] = content_hash
    return out
