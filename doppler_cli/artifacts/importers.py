"""Converters from public offline-data formats into the dataset layout (``collect --import``).

- :func:`import_d4rl_maze2d`: a D4RL maze2d HDF5 file (``maze2d-medium-v1.hdf5``, ...), keys
  ``observations`` (N, 4), ``actions`` (N, 2), ``timeouts`` (N,), ``infos/qpos`` (N, 2),
  ``infos/qvel`` (N, 2), and optionally ``terminals``, ``rewards``, ``infos/goal``.
- :func:`import_dp_pusht`: a Diffusion Policy PushT replay zarr (``pusht_cchi_v7_replay.zarr``,
  a directory or a ``.zip``), arrays ``data/state`` (N, 5), ``data/action`` (N, 2) and
  ``meta/episode_ends``, optionally ``data/img``, ``data/keypoint``, ``data/n_contacts``.


What ``doppler export`` wrote and Minari datasets are read by :mod:`.reimport`
(:func:`~.reimport.import_export`, :func:`~.reimport.import_minari`).
:func:`import_source` picks the converter for a path (or Minari id) and an env domain.

All return ``(arrays, attrs)`` ready for :func:`write_dataset`: the four required arrays plus
the extras the source has, and attrs describing the source (``collector``; for what ``doppler
export`` wrote, the exported dataset's own content attrs, its collector and labels' included).
They read with h5py / zarr (Minari: the minari package) only and import no env: the caller
fills ``env_id`` and ``env_spec`` (and may check the data against the env with
:func:`check_maze2d_layout`); the source path and its hash
belong in provenance (``inputs``), not in attrs, so two copies of a file import identically.
A file of another layout is an InputError naming the first missing or malformed key, e.g.
``d4rl.hdf5: not a D4RL maze2d file: missing 'infos/qpos'``.

Conversion choices (the source's data is kept as it is, never "repaired"):
- D4RL: ``obs`` = ``observations``, ``sim_state`` = [``infos/qpos``, ``infos/qvel``]. Episodes
  end after each step flagged in ``timeouts`` or ``terminals`` (D4RL's maze2d generator marks a
  goal switch with ``timeouts``; ``terminals`` are all false), and at the end of the file. Note
  a D4RL quirk this preserves: the generator does not advance ``observations`` on the step that
  switches goals, so the first ``obs`` of an episode repeats the previous one while
  ``sim_state`` holds the simulator's true state there. Extras: ``data/reward`` (N,) float32,
  ``data/goal`` (N, 2) float32.
- PushT: ``obs`` = ``data/state`` with the angle taken mod 2 pi (what PushTEnv observes),
  ``sim_state`` = PushTEnv's 10-D layout [agent x, y, vx, vy, block x, y, angle, vx, vy,
  angular velocity] with the angle as stored and zero velocities (DP's replay buffer keeps no
  velocities; DP's pushes are quasi-static, so this is the state the env would be reset to).
  ``data/img``, ``data/keypoint`` and ``data/n_contacts`` are copied unchanged.
"""

from __future__ import annotations

import math
import os
import zipfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from doppler_cli.errors import InputError

D4RL_FORMAT = "d4rl-maze2d-hdf5"
DP_PUSHT_FORMAT = "diffusion-policy-pusht-zarr"
# PushTEnv.SIM_STATE_NAMES (not imported: this module reads files only).
PUSHT_SIM_STATE = ("agent_x", "agent_y", "agent_vx", "agent_vy", "block_x", "block_y",
                   "block_angle", "block_vx", "block_vy", "block_angular_velocity")
_WS_SLACK = 64.0  # px beyond PushT's 512 x 512 workspace still accepted
_DP_OPTIONAL = ("data/img", "data/keypoint", "data/n_contacts")


def _not_a(kind: str, path: Path, detail: str) -> InputError:
    return InputError(f"not a {kind} file: {detail}", path=str(path))


def _check_rows(kind: str, path: Path, arrays: dict[str, np.ndarray], n: int) -> None:
    for name, arr in arrays.items():
        if arr.ndim == 0 or arr.shape[0] != n:
            rows = arr.shape[0] if arr.ndim else "no"
            raise _not_a(kind, path, f"'{name}' has {rows} rows, expected {n}")


def _check_shape(kind: str, path: Path, name: str, arr: np.ndarray, cols: int | None) -> None:
    """``arr`` must be 1-D (``cols`` None) or 2-D with ``cols`` columns."""
    if cols is None:
        ok = arr.ndim == 1 or (arr.ndim == 2 and arr.shape[1] == 1)
        want = "(N,)"
    else:
        ok = arr.ndim == 2 and arr.shape[1] == cols
        want = f"(N, {cols})"
    if not ok:
        raise _not_a(kind, path, f"'{name}' has shape {tuple(arr.shape)}, expected {want}")
    if arr.dtype.kind not in "biuf":
        raise _not_a(kind, path, f"'{name}' has non-numeric dtype {arr.dtype}")


def _ends_from_flags(flags: np.ndarray, n: int) -> np.ndarray:
    """Cumulative episode ends from per-step 'last step of an episode' flags."""
    ends = np.flatnonzero(flags) + 1
    if len(ends) == 0 or ends[-1] != n:
        ends = np.append(ends, n)
    return ends.astype(np.int64)


# -- D4RL maze2d --------------------------------------------------------------------------------
def import_d4rl_maze2d(path: str | os.PathLike[str]) -> tuple[dict[str, np.ndarray],
                                                               dict[str, Any]]:
    """Read a D4RL maze2d HDF5 file into the dataset layout (see the module docstring)."""
    import h5py

    p = Path(path)
    kind = "D4RL maze2d"
    if p.is_dir():
        raise _not_a(kind, p, "a directory (expected an HDF5 file)")
    if not p.is_file():
        raise InputError("no such file", path=str(p))
    try:
        f = h5py.File(p, "r")
    except OSError as exc:
        raise _not_a(kind, p, f"not readable as HDF5 ({exc})") from exc
    with f:
        def get(name: str, required: bool = True) -> np.ndarray | None:
            node = f.get(name)
            if node is None or not isinstance(node, h5py.Dataset):
                if required:
                    raise _not_a(kind, p, f"missing '{name}'")
                return None
            return np.asarray(node[()])

        obs = get("observations")
        act = get("actions")
        qpos = get("infos/qpos")
        qvel = get("infos/qvel")
        timeouts = get("timeouts")
        terminals = get("terminals", required=False)
        rewards = get("rewards", required=False)
        goal = get("infos/goal", required=False)
    assert obs is not None and act is not None and qpos is not None and qvel is not None
    assert timeouts is not None
    for name, arr, cols in (("observations", obs, 4), ("actions", act, 2),
                            ("infos/qpos", qpos, 2), ("infos/qvel", qvel, 2),
                            ("timeouts", timeouts, None), ("terminals", terminals, None),
                            ("rewards", rewards, None), ("infos/goal", goal, 2)):
        if arr is not None:
            _check_shape(kind, p, name, arr, cols)
    n = obs.shape[0]
    if n == 0:
        raise _not_a(kind, p, "'observations' is empty")
    present = {k: v for k, v in (("observations", obs), ("actions", act), ("infos/qpos", qpos),
                                 ("infos/qvel", qvel), ("timeouts", timeouts),
                                 ("terminals", terminals), ("rewards", rewards),
                                 ("infos/goal", goal)) if v is not None}
    _check_rows(kind, p, present, n)

    done = timeouts.reshape(-1).astype(bool)
    if terminals is not None:
        done = done | terminals.reshape(-1).astype(bool)
    arrays: dict[str, np.ndarray] = {
        "data/obs": obs.astype(np.float32),
        "data/action": act.astype(np.float32),
        "data/sim_state": np.concatenate([qpos, qvel], axis=1).astype(np.float64),
        "meta/episode_ends": _ends_from_flags(done, n),
    }
    if rewards is not None:
        arrays["data/reward"] = rewards.reshape(-1).astype(np.float32)
    if goal is not None:
        arrays["data/goal"] = goal.astype(np.float32)
    attrs = {
        "collector": {
            "name": "import",
            "source_format": D4RL_FORMAT,
            "episodes_split_at": "timeouts | terminals" if terminals is not None else "timeouts",
            "obs": "observations",
            "sim_state": ["infos/qpos", "infos/qvel"],
            "extras": sorted(k for k in arrays if k in ("data/reward", "data/goal")),
        },
    }
    return arrays, attrs


def check_maze2d_layout(obs: np.ndarray, env: Any, *, source: str, tolerance: float = 0.01
                        ) -> None:
    """Refuse data that cannot come from ``env``'s maze (a file for another layout).

    ``env`` is a Maze2dEnv (duck-typed: ``env_id``, ``wall_distance(xy)``, which is 0 inside a
    wall). A D4RL point never sinks into a wall by more than the contact margin, so centres
    inside a wall on more than ``tolerance`` of the steps mean the wrong maze.
    """
    xy = np.asarray(obs, dtype=np.float64)[:, :2]
    deep = env.wall_distance(xy) <= 0.0
    frac = float(np.mean(deep)) if len(xy) else 0.0
    if frac > tolerance:
        raise InputError(
            f"{frac:.1%} of the positions lie inside {env.env_id}'s walls: "
            "is this a file for another maze? (check --env)",
            path=source,
        )


# -- Diffusion Policy PushT ---------------------------------------------------------------------
def _open_zarr_group(p: Path, kind: str) -> tuple[Any, Callable[[], None]]:
    import zarr
    import zarr.storage

    try:
        if p.is_file():
            if not zipfile.is_zipfile(p):
                raise _not_a(kind, p, "a file that is not a zip archive (expected a .zarr "
                                      "directory or a zipped one)")
            store: Any = zarr.storage.ZipStore(p, mode="r")
        elif p.is_dir():
            store = zarr.storage.LocalStore(p, read_only=True)
        else:
            raise InputError("no such file or directory", path=str(p))
        group = zarr.open_group(store, mode="r")
    except InputError:
        raise
    except Exception as exc:  # zarr raises many kinds for a non-zarr directory
        raise _not_a(kind, p, f"not readable as zarr ({type(exc).__name__}: {exc})") from exc

    def close() -> None:
        closer = getattr(store, "close", None)
        if callable(closer):
            closer()

    return group, close


def import_dp_pusht(path: str | os.PathLike[str]) -> tuple[dict[str, np.ndarray],
                                                            dict[str, Any]]:
    """Read a Diffusion Policy PushT replay zarr into the dataset layout (module docstring)."""
    import zarr

    p = Path(path)
    kind = "Diffusion Policy PushT zarr"
    group, close = _open_zarr_group(p, kind)
    try:
        def get(name: str, required: bool = True) -> np.ndarray | None:
            try:
                node = group[name]
            except KeyError:
                node = None
            if not isinstance(node, zarr.Array):
                if required:
                    raise _not_a(kind, p, f"missing '{name}'")
                return None
            return np.asarray(node[...])

        state = get("data/state")
        action = get("data/action")
        ends = get("meta/episode_ends")
        extras = {name: get(name, required=False) for name in _DP_OPTIONAL}
    finally:
        close()
    assert state is not None and action is not None and ends is not None
    _check_shape(kind, p, "data/state", state, 5)
    _check_shape(kind, p, "data/action", action, 2)
    _check_shape(kind, p, "meta/episode_ends", ends, None)
    n = state.shape[0]
    if n == 0:
        raise _not_a(kind, p, "'data/state' is empty")
    present = {"data/state": state, "data/action": action}
    present.update({k: v for k, v in extras.items() if v is not None})
    _check_rows(kind, p, present, n)
    ends = ends.reshape(-1).astype(np.int64)
    if len(ends) == 0 or ends[0] <= 0 or np.any(np.diff(ends) <= 0) or ends[-1] != n:
        raise _not_a(kind, p, f"'meta/episode_ends' must be positive, strictly increasing and "
                              f"end at {n} (the rows of data/state)")

    s = state.astype(np.float64)
    # DP's table is 512 x 512 px; positions far outside it mean another kind of state vector.
    xy = s[:, :4]
    if not np.all(np.isfinite(s)) or xy.min() < -_WS_SLACK or xy.max() > 512.0 + _WS_SLACK:
        raise _not_a(kind, p, "'data/state' holds non-finite values or positions outside the "
                              "512 x 512 workspace")
    obs = s.copy()
    obs[:, 4] = np.mod(obs[:, 4], 2 * math.pi)
    zeros = np.zeros(n)
    sim_state = np.stack([s[:, 0], s[:, 1], zeros, zeros, s[:, 2], s[:, 3], s[:, 4],
                          zeros, zeros, zeros], axis=1)
    arrays: dict[str, np.ndarray] = {
        "data/obs": obs.astype(np.float32),
        "data/action": action.astype(np.float32),
        "data/sim_state": sim_state,
        "meta/episode_ends": ends,
    }
    for name, arr in extras.items():
        if arr is not None:
            arrays[name] = arr
    attrs = {
        "collector": {
            "name": "import",
            "source_format": DP_PUSHT_FORMAT,
            "obs": "data/state (angle mod 2 pi)",
            "sim_state": list(PUSHT_SIM_STATE),
            "sim_state_velocities": "zero (not stored by the source)",
            "extras": sorted(k for k, v in extras.items() if v is not None),
        },
    }
    return arrays, attrs


IMPORTERS: dict[str, Callable[[str | os.PathLike[str]], tuple[dict[str, np.ndarray],
                                                               dict[str, Any]]]] = {
    "maze2d": import_d4rl_maze2d,
    "pusht": import_dp_pusht,
}


def importer_for(domain: str) -> Callable[[str | os.PathLike[str]],
                                          tuple[dict[str, np.ndarray], dict[str, Any]]]:
    """The converter for an env domain (``maze2d``, ``pusht``); InputError for others."""
    if domain not in IMPORTERS:
        raise InputError(f"no importer for {domain} data (importers exist for: "
                         f"{', '.join(sorted(IMPORTERS))})")
    return IMPORTERS[domain]


def import_source(source: str | os.PathLike[str], env_id: str
                  ) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    """Convert ``source`` for env ``env_id`` with the converter it needs: a Minari dataset
    (folder or id), what ``doppler export`` wrote, or else the native importer of the env's
    domain (the id's first word)."""
    from .reimport import export_manifest, import_export, import_minari, minari_data_dir

    domain = env_id.split("-", 1)[0]
    if minari_data_dir(source) is not None:
        return import_minari(source, domain, env_id)
    p = Path(source)
    if not p.exists():
        raise InputError("no such file or directory", path=str(p))
    if export_manifest(p) is not None:
        return import_export(p, env_id)
    return importer_for(domain)(p)
