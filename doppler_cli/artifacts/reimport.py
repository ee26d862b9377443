"""Reading back data written in other projects' formats by `doppler export`, and Minari datasets
(``collect --import``; the native D4RL and Diffusion Policy files are :mod:`.importers`').

- :func:`export_manifest` / :func:`import_export`: what ``doppler export`` wrote (a D4RL HDF5
  file, a Diffusion Policy zarr), read back losslessly through its ``doppler_export`` manifest;
- :func:`minari_data_dir` / :func:`import_minari`: a local Minari dataset (a folder, or a
  dataset id under ``MINARI_DATASETS_PATH``), through the minari package.
"""

from __future__ import annotations

import json
import os
import re
import zipfile
from pathlib import Path
from typing import Any

import numpy as np

from doppler_cli.errors import InputError

from .importers import _check_rows, _ends_from_flags, _not_a, _open_zarr_group

# -- what `doppler export` wrote ----------------------------------------------------------------
_MINARI_ID = re.compile(r"^([\w:.\-]+/)?[\w:.\-]+-v\d+$")


def _decode_text(arr: np.ndarray, encoding: Any) -> np.ndarray:
    if encoding == "utf-8" and arr.dtype.kind == "S":
        return np.char.decode(arr, "utf-8")
    return arr


def _manifest_of(text: Any, kind: str, p: Path) -> dict[str, Any] | None:
    from .exporters import MANIFEST_SCHEMA

    if text is None:
        return None
    if isinstance(text, bytes):
        text = text.decode("utf-8", errors="replace")
    try:
        manifest = json.loads(text) if isinstance(text, str) else text
    except json.JSONDecodeError as exc:
        raise _not_a(kind, p, f"its doppler_export manifest is not JSON ({exc})") from exc
    if (not isinstance(manifest, dict) or manifest.get("schema") != MANIFEST_SCHEMA
            or not isinstance(manifest.get("arrays"), dict)):
        raise _not_a(kind, p, f"its doppler_export manifest is not {MANIFEST_SCHEMA}")
    return manifest


def export_manifest(source: str | os.PathLike[str]) -> dict[str, Any] | None:
    """The ``doppler export`` manifest of an HDF5 file or zarr, or None (a foreign file)."""
    from .exporters import MANIFEST_ATTR

    p = Path(source)
    if p.is_file() and not zipfile.is_zipfile(p):
        import h5py

        if not h5py.is_hdf5(p):
            return None
        try:
            with h5py.File(p, "r") as f:
                text = f.attrs.get(MANIFEST_ATTR)
        except OSError:
            return None
        return _manifest_of(text, "doppler-exported D4RL", p)
    if p.is_dir() or p.is_file():
        try:
            group, close = _open_zarr_group(p, "zarr")
        except InputError:
            return None
        try:
            text = dict(group.attrs.asdict()).get(MANIFEST_ATTR)
        finally:
            close()
        return _manifest_of(text, "doppler-exported zarr", p)
    return None


def _export_attrs(manifest: dict[str, Any]) -> dict[str, Any]:
    """The exported dataset's content attrs, its collector included: the data is what that
    collector made (the import itself is in the new file's provenance)."""
    attrs = dict(manifest.get("attrs") or {})
    attrs["collector"] = manifest.get("collector")
    return attrs


def _check_env(p: Path, manifest: dict[str, Any] | None, env_id: str | None) -> None:
    exported_from = (manifest or {}).get("env_id")
    if env_id is not None and exported_from is not None and exported_from != env_id:
        raise InputError(f"was exported from {exported_from}, not {env_id} (check --env)",
                         path=str(p))


def _import_exported_d4rl(p: Path, manifest: dict[str, Any]
                          ) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    import h5py

    kind = "doppler-exported D4RL"
    arrays: dict[str, np.ndarray] = {}
    with h5py.File(p, "r") as f:
        def get(key: str) -> np.ndarray:
            node = f.get(key)
            if not isinstance(node, h5py.Dataset):
                raise _not_a(kind, p, f"missing '{key}'")
            return _decode_text(np.asarray(node[()]), node.attrs.get("encoding"))

        for name, where in manifest["arrays"].items():
            if where == "timeouts":
                done = get("timeouts").reshape(-1).astype(bool)
                if "terminals" in f:
                    done = done | get("terminals").reshape(-1).astype(bool)
                arrays[name] = _ends_from_flags(done, len(done))
            else:
                arrays[name] = get(where)
    return arrays, _export_attrs(manifest)


def _import_exported_zarr(p: Path, manifest: dict[str, Any]
                          ) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    import zarr

    kind = "doppler-exported zarr"
    group, close = _open_zarr_group(p, kind)
    arrays: dict[str, np.ndarray] = {}
    try:
        for name in manifest["arrays"]:
            try:
                node = group[name]
            except KeyError:
                node = None
            if not isinstance(node, zarr.Array):
                raise _not_a(kind, p, f"missing '{name}'")
            arrays[name] = _decode_text(np.asarray(node[...]),
                                        dict(node.attrs).get("encoding"))
    finally:
        close()
    return arrays, _export_attrs(manifest)


def _check_exported(p: Path, kind: str, arrays: dict[str, np.ndarray]) -> None:
    for name in ("data/obs", "data/action", "data/sim_state", "meta/episode_ends"):
        if name not in arrays:
            raise _not_a(kind, p, f"its manifest has no '{name}'")
    n = arrays["data/obs"].shape[0] if arrays["data/obs"].ndim else 0
    if n == 0:
        raise _not_a(kind, p, "no steps")
    _check_rows(kind, p, {k: v for k, v in arrays.items() if k.startswith("data/")}, n)
    ends = arrays["meta/episode_ends"]
    if len(ends) == 0 or ends[0] <= 0 or np.any(np.diff(ends) <= 0) or ends[-1] != n:
        raise _not_a(kind, p, f"episode ends must be positive, increasing and end at {n}")


def import_export(source: str | os.PathLike[str], env_id: str | None = None
                  ) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    """Read back what ``doppler export`` wrote (an HDF5 file or a zarr; Minari: see
    :func:`import_minari`); InputError if it was exported from another env than ``env_id``."""
    p = Path(source)
    manifest = export_manifest(p)
    if manifest is None:
        raise _not_a("doppler-exported", p, "no doppler_export manifest")
    _check_env(p, manifest, env_id)
    if p.is_file() and not zipfile.is_zipfile(p):
        kind = "doppler-exported D4RL"
        arrays, attrs = _import_exported_d4rl(p, manifest)
    else:
        kind = "doppler-exported zarr"
        arrays, attrs = _import_exported_zarr(p, manifest)
    _check_exported(p, kind, arrays)
    return arrays, attrs


# -- Minari -------------------------------------------------------------------------------------
def minari_data_dir(source: str | os.PathLike[str]) -> Path | None:
    """The ``data`` folder of a local Minari dataset named by ``source`` (its folder, its
    ``data`` folder, or a dataset id under ``MINARI_DATASETS_PATH``), or None if it is none."""
    p = Path(source)
    if p.is_dir():
        for candidate in (p / "data", p):
            if (candidate / "metadata.json").is_file():
                return candidate
        return None
    if not p.exists() and _MINARI_ID.fullmatch(str(source)):
        env_root = os.environ.get("MINARI_DATASETS_PATH")
        root = Path(env_root) if env_root else Path.home() / ".minari" / "datasets"
        data = root / str(source) / "data"
        if (data / "metadata.json").is_file():
            return data
        raise InputError(f"no such file, and no local Minari dataset {source!s} in {root} "
                         "(set MINARI_DATASETS_PATH; datasets are never downloaded)")
    return None


def _flat_infos(infos: Any, prefix: str = "") -> dict[str, np.ndarray]:
    out: dict[str, np.ndarray] = {}
    if isinstance(infos, dict):
        for k, v in infos.items():
            out.update(_flat_infos(v, f"{prefix}{k}/"))
    elif infos is not None:
        out[prefix.rstrip("/")] = np.asarray(infos)
    return out


def import_minari(source: str | os.PathLike[str], domain: str = "", env_id: str | None = None
                  ) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    """Read a local Minari dataset (module docstring); ``domain`` for foreign datasets, and
    InputError for one ``doppler export`` wrote from another env than ``env_id``."""
    from .exporters import MANIFEST_ATTR, import_minari_package

    kind = "Minari dataset"
    data_dir = minari_data_dir(source)
    p = Path(source)
    if data_dir is None:
        raise _not_a(kind, p, "no data/metadata.json (not a Minari dataset folder)")
    minari = import_minari_package()
    try:
        ds = minari.MinariDataset(data_dir)
        manifest = _manifest_of(ds.storage.metadata.get(MANIFEST_ATTR), kind, p)
        episodes = list(ds.iterate_episodes())
    except InputError:
        raise
    except Exception as exc:  # Minari raises many kinds for a damaged dataset
        raise _not_a(kind, p, f"not readable by minari ({type(exc).__name__}: {exc})") from exc
    _check_env(p, manifest, env_id)
    if not episodes:
        raise _not_a(kind, p, "no episodes")
    parts: dict[str, list[np.ndarray]] = {}
    lengths = []
    for ep in episodes:
        obs, act = ep.observations, ep.actions
        if not isinstance(obs, np.ndarray) or not isinstance(act, np.ndarray):
            raise _not_a(kind, p, "observations and actions must be Box arrays (not dict or "
                                  "tuple spaces)")
        n = len(act)
        if n == 0 or len(obs) != n + 1 or obs.ndim != 2 or act.ndim != 2:
            raise _not_a(kind, p, f"episode {ep.id}: expected (T + 1, obs_dim) observations "
                                  f"and (T, act_dim) actions, got {obs.shape} and {act.shape}")
        lengths.append(n)
        infos = _flat_infos(ep.infos)
        step = {"data/obs": obs[:n], "data/action": act}
        if manifest is not None:
            for name, where in manifest["arrays"].items():
                if where == "rewards":
                    step[name] = np.asarray(ep.rewards)
                elif where.startswith("infos/"):
                    key = where[len("infos/"):]
                    if key not in infos:
                        raise _not_a(kind, p, f"episode {ep.id}: missing '{where}'")
                    step[name] = infos[key][:1] if name.startswith("meta/") else infos[key][:n]
        else:
            step["data/reward"] = np.asarray(ep.rewards, np.float32).reshape(-1)
            if "sim_state" in infos:
                step["data/sim_state"] = np.asarray(infos["sim_state"][:n], np.float64)
            elif domain == "maze2d" and obs.shape[1] == 4:
                step["data/sim_state"] = np.asarray(obs[:n], np.float64)  # [qpos, qvel]
            else:
                raise _not_a(kind, p, "no infos/sim_state (needed to replay and render the "
                                      "data)")
        for name, arr in step.items():
            parts.setdefault(name, []).append(arr)
    arrays = {name: np.concatenate(chunks, axis=0) for name, chunks in parts.items()}
    arrays["meta/episode_ends"] = np.cumsum(lengths).astype(np.int64)
    if manifest is not None:
        attrs = _export_attrs(manifest)
    else:
        arrays["data/obs"] = arrays["data/obs"].astype(np.float32)
        arrays["data/action"] = arrays["data/action"].astype(np.float32)
        attrs = {"collector": {"name": "import", "source_format": "minari",
                               "dataset_id": ds.storage.metadata.get("dataset_id"),
                               "obs": "observations (the last of each episode dropped)",
                               "sim_state": "infos/sim_state" if "sim_state" in infos
                               else "observations", "extras": ["data/reward"]}}
    _check_exported(p, kind, arrays)
    return arrays, attrs
