"""Writers from the dataset layout into public offline-data formats (``doppler export``).

Every export keeps the formats' own keys, so their own readers load it, and carries what
those keys cannot hold in a documented place plus a JSON manifest (:data:`MANIFEST_ATTR`)
that names, for each of the dataset's arrays, where it went; ``collect --import`` reads the
manifest back, so ``export`` -> ``collect --import`` gives the same arrays (bit for bit).

- ``d4rl``: one HDF5 file with D4RL's keys ``observations`` (T, obs_dim) float32, ``actions``
  (T, act_dim) float32, ``rewards`` (T,) float32, ``terminals`` (T,) bool, ``timeouts`` (T,)
  bool, ``infos/qpos`` and ``infos/qvel`` (T, ·) float64. ``timeouts`` is true on the last
  step of each episode and ``terminals`` all false (collection stops episodes at a step limit
  and never at a goal, as D4RL's maze2d generator does). ``rewards`` is ``data/reward`` when
  the dataset has one, else zeros (the collectors pursue no reward; the manifest says so).
  ``infos/qpos`` / ``infos/qvel`` are the simulator's positions and velocities taken from
  ``data/sim_state``: maze2d's are its two halves (also its obs, exactly as in D4RL), PushT's
  are the agent and block positions and angle / their velocities (``env_spec.sim_state``
  names), the quadruped's the MuJoCo qpos / qvel ranges of ``env_spec.state_layout``. Every
  other array (``data/sim_state`` itself, ``data/labels``, ...) is stored as it is under the
  ``doppler/`` group (``doppler/data/labels``), which D4RL readers ignore.
- ``dp-zarr``: Diffusion Policy's ReplayBuffer layout, a zarr (format 2) group of
  ``data/<key>`` arrays and ``meta/episode_ends``: every array of the dataset under its own
  name, plus ``data/state``, the low-dim state DP's PushT code reads (PushT: agent x, y, block
  x, y and the unwrapped angle from ``data/sim_state``; other envs: ``data/obs``). It is
  written as a dataset (so it also opens with ``open_dataset``); ``.zarr`` or ``.zarr.zip``.
- ``minari``: a local Minari dataset written with the ``minari`` package (an optional extra).
  Minari stores T + 1 observations per episode: the last is a copy of the episode's last
  observation (the dataset holds no observation after the final action). ``rewards`` as for
  D4RL, ``terminations`` false and ``truncations`` true on each episode's last step; the
  other ``data/*`` arrays go to step infos ``infos/data/<key>`` (T + 1 rows, the last one
  repeated the same way), per-episode ``meta/*`` arrays to ``infos/meta/<key>`` (the
  episode's value on every row). Spaces: ``Box`` of the obs / action shapes, float32, the
  action bounds from ``env_spec`` (unbounded where it has none).

Writes are atomic and refuse an existing output unless ``force``.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import warnings
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np

from doppler_cli.errors import InputError

from .atomic import atomic_output, refuse_existing
from .hashing import is_text_array
from .jsonutil import to_jsonable

FORMATS = ("d4rl", "minari", "dp-zarr")
MANIFEST_ATTR = "doppler_export"
MANIFEST_SCHEMA = "doppler.export/1"
EXTRA_GROUP = "doppler"
EPISODE_ENDS_FROM = {"d4rl": "timeouts", "minari": "episode lengths",
                     "dp-zarr": "meta/episode_ends"}
MINARI_EXTRA = "pip install 'doppler-ltl[minari]'"
# Root attrs the importer sets itself (from the env and the import), not carried as content.
_OWN_ATTRS = ("schema_version", "content_hash", "provenance", "env_id", "env_spec", "collector")
_VELOCITY = re.compile(r"(^|_)v[xyz]?$|vel")  # agent_vx, qvel_x, angular_velocity
_MINARI_ID = re.compile(r"^([\w:.\-]+/)?[\w:.\-]+-v\d+$")


def _manifest(fmt: str, attrs: dict[str, Any], where: dict[str, str],
              notes: dict[str, Any] | None = None) -> dict[str, Any]:
    """What the importer needs to restore the dataset: array locations and content attrs."""
    return {
        "schema": MANIFEST_SCHEMA,
        "format": fmt,
        "env_id": attrs.get("env_id"),
        "arrays": dict(sorted(where.items())),
        "collector": attrs.get("collector"),
        "attrs": {k: v for k, v in sorted(attrs.items()) if k not in _OWN_ATTRS},
        "provenance": attrs.get("provenance"),
        **(notes or {}),
    }


def _env_id(attrs: dict[str, Any], source: str) -> str:
    env_id = attrs.get("env_id")
    if not isinstance(env_id, str) or not env_id:
        raise InputError("env_id: missing (an export needs the env the data belongs to)",
                         path=source)
    return env_id


def qpos_qvel_columns(env_id: str, env_spec: dict[str, Any], state_dim: int,
                      *, source: str = "") -> tuple[list[int], list[int]]:
    """Columns of ``data/sim_state`` that are the simulator's positions and velocities."""
    layout = env_spec.get("state_layout")
    if isinstance(layout, dict) and "qpos" in layout and "qvel" in layout:
        return list(range(*layout["qpos"])), list(range(*layout["qvel"]))
    names = env_spec.get("sim_state")
    if isinstance(names, list) and len(names) == state_dim:
        vel = [i for i, n in enumerate(names) if _VELOCITY.search(str(n))]
        return [i for i in range(state_dim) if i not in vel], vel
    if env_id.split("-", 1)[0] == "maze2d" and state_dim == 4:
        return [0, 1], [2, 3]  # Maze2dEnv: [qpos (2), qvel (2)]
    raise InputError(f"cannot tell the qpos / qvel columns of {env_id}'s sim_state (env_spec "
                     "has no state_layout or sim_state names): D4RL needs infos/qpos, infos/qvel",
                     path=source)


def _rewards(arrays: dict[str, np.ndarray], n: int) -> tuple[np.ndarray, bool]:
    """(rewards (T,) float32, whether they are ``data/reward`` itself, losslessly)."""
    reward = arrays.get("data/reward")
    if reward is not None and reward.shape == (n,) and reward.dtype == np.float32:
        return reward, True
    return np.zeros(n, np.float32), False


def _last_steps(ends: np.ndarray, n: int) -> np.ndarray:
    flags = np.zeros(n, bool)
    flags[np.asarray(ends, np.int64) - 1] = True
    return flags


def _encoded(arr: np.ndarray) -> tuple[np.ndarray, dict[str, str]]:
    """Text as UTF-8 fixed-width bytes with an ``encoding`` attr (as the dataset stores it)."""
    if not is_text_array(arr):
        return np.ascontiguousarray(arr), {}
    text = np.asarray(arr, dtype=str)
    encoded = np.array([s.encode("utf-8") for s in text.flat], dtype=bytes)
    width = max(1, encoded.dtype.itemsize)
    return encoded.astype(f"S{width}").reshape(text.shape), {"encoding": "utf-8"}


# -- D4RL ---------------------------------------------------------------------------------------
def export_d4rl(arrays: dict[str, np.ndarray], attrs: dict[str, Any], out: str | os.PathLike[str],
                *, force: bool = False, source: str = "") -> dict[str, Any]:
    """Write the dataset as a D4RL-style HDF5 file (module docstring); returns the manifest."""
    import h5py

    env_id = _env_id(attrs, source)
    obs, act, sim = arrays["data/obs"], arrays["data/action"], arrays["data/sim_state"]
    ends = arrays["meta/episode_ends"]
    n = obs.shape[0]
    pos, vel = qpos_qvel_columns(env_id, attrs.get("env_spec") or {}, sim.shape[1],
                                 source=source)
    rewards, is_reward = _rewards(arrays, n)
    native: dict[str, np.ndarray] = {
        "observations": obs, "actions": act, "rewards": rewards,
        "terminals": np.zeros(n, bool), "timeouts": _last_steps(ends, n),
        "infos/qpos": sim[:, pos], "infos/qvel": sim[:, vel],
    }
    where = {"data/obs": "observations", "data/action": "actions",
             "meta/episode_ends": EPISODE_ENDS_FROM["d4rl"]}
    if is_reward:
        where["data/reward"] = "rewards"
    extra = {name: f"{EXTRA_GROUP}/{name}" for name in arrays if name not in where}
    where.update(extra)
    manifest = _manifest("d4rl", attrs, where, {
        "rewards": "data/reward" if is_reward else "zeros (the dataset has no data/reward)",
        "infos/qpos": f"data/sim_state columns {pos}",
        "infos/qvel": f"data/sim_state columns {vel}",
    })
    with atomic_output(out, force=force) as tmp:
        # track_times=False: the same dataset gives the same bytes.
        with h5py.File(tmp, "w", track_order=True) as f:
            f.attrs[MANIFEST_ATTR] = json.dumps(to_jsonable(manifest), sort_keys=True)
            for key, arr in native.items():
                _h5_write(f, key, np.ascontiguousarray(arr), {})
            for name, key in sorted(extra.items()):
                data, array_attrs = _encoded(arrays[name])
                _h5_write(f, key, data, array_attrs)
    return manifest


def _h5_write(f: Any, key: str, arr: np.ndarray, array_attrs: dict[str, str]) -> None:
    kwargs: dict[str, Any] = {"track_times": False}
    if arr.size > 0 and arr.ndim > 0:
        kwargs.update(chunks=True, compression="gzip", compression_opts=4, shuffle=True)
    ds = f.create_dataset(key, data=arr, **kwargs)
    for k, v in array_attrs.items():
        ds.attrs[k] = v


# -- Diffusion Policy zarr ----------------------------------------------------------------------
def dp_state(arrays: dict[str, np.ndarray], attrs: dict[str, Any]) -> np.ndarray:
    """DP's ``data/state``: PushT's (agent x, y, block x, y, angle unwrapped), else the obs."""
    if str(attrs.get("env_id", "")).split("-", 1)[0] == "pusht":
        return arrays["data/sim_state"][:, [0, 1, 4, 5, 6]].astype(np.float32)
    return np.asarray(arrays["data/obs"], np.float32)


def export_dp_zarr(arrays: dict[str, np.ndarray], attrs: dict[str, Any],
                   out: str | os.PathLike[str], *, force: bool = False, source: str = ""
                   ) -> dict[str, Any]:
    """Write the dataset as a Diffusion Policy ReplayBuffer zarr (module docstring)."""
    from .dataset import backend_of, write_dataset

    _env_id(attrs, source)
    if backend_of(out) == "hdf5":
        raise InputError("a Diffusion Policy replay buffer is a zarr: use a .zarr or "
                         ".zarr.zip output", path=str(out))
    if "data/state" in arrays:
        raise InputError("data/state: already in the dataset (dp-zarr writes DP's state "
                         "there)", path=source)
    where = {name: name for name in arrays}
    manifest = _manifest("dp-zarr", attrs, where, {"data/state": "DP's low-dim state, not "
                                                                 "a dataset array"})
    content = {k: v for k, v in attrs.items() if k not in ("content_hash",)}
    content[MANIFEST_ATTR] = manifest
    write_dataset(out, {**arrays, "data/state": dp_state(arrays, attrs)}, content, force=force)
    return manifest


# -- Minari -------------------------------------------------------------------------------------
def import_minari_package() -> Any:
    """The ``minari`` module, or a one-line InputError naming the extra that installs it."""
    try:
        import minari
    except ImportError as exc:
        raise InputError(f"the minari package is not installed ({MINARI_EXTRA})") from exc
    return minari


def default_minari_id(env_id: str, dataset_path: str | os.PathLike[str]) -> str:
    """``doppler/<env>-<name>-v0``, ``<name>`` the dataset file's name without its suffix."""
    name = Path(dataset_path).name
    for suffix in (".zarr.zip", ".zarr", ".hdf5", ".h5"):
        if name.lower().endswith(suffix):
            name = name[: -len(suffix)]
            break
    name = re.sub(r"[^\w.\-]+", "_", name).strip("._-") or "data"
    return f"doppler/{env_id}-{name}-v0"


def check_minari_id(dataset_id: str) -> str:
    """``dataset_id`` if Minari accepts it (``(namespace/)name-vN``); InputError otherwise."""
    if not _MINARI_ID.fullmatch(dataset_id):
        raise InputError(f"--dataset-id {dataset_id!r}: expected (namespace/)name-vN "
                         "(e.g. doppler/maze2d-medium-data-v0)")
    return dataset_id


@contextmanager
def _minari_root(root: Path) -> Iterator[None]:
    """Point Minari's local datasets path at ``root`` for the block (Minari reads it there)."""
    old = os.environ.get("MINARI_DATASETS_PATH")
    os.environ["MINARI_DATASETS_PATH"] = str(root)
    try:
        yield
    finally:
        if old is None:
            del os.environ["MINARI_DATASETS_PATH"]
        else:
            os.environ["MINARI_DATASETS_PATH"] = old


def _per_step(arr: np.ndarray, starts: np.ndarray, ends: np.ndarray, k: int,
              per_episode: bool) -> np.ndarray:
    """Episode ``k``'s T + 1 rows: its own rows and the last one repeated (or its value)."""
    if per_episode:
        return np.repeat(arr[k:k + 1], ends[k] - starts[k] + 1, axis=0)
    rows = arr[starts[k]:ends[k]]
    return np.concatenate([rows, rows[-1:]], axis=0)


def _box(shape: tuple[int, ...], low: Any = None, high: Any = None) -> Any:
    import gymnasium

    lo = np.full(shape, -np.inf, np.float32) if low is None else np.asarray(low, np.float32)
    hi = np.full(shape, np.inf, np.float32) if high is None else np.asarray(high, np.float32)
    return gymnasium.spaces.Box(lo, hi, shape=shape, dtype=np.float32)


def minari_spaces(arrays: dict[str, np.ndarray], attrs: dict[str, Any]) -> tuple[Any, Any]:
    """(observation space, action space): float32 Boxes of the dataset's shapes."""
    act_dim = arrays["data/action"].shape[1]
    spec = attrs.get("env_spec") or {}
    low, high = spec.get("action_low"), spec.get("action_high")
    bounded = (isinstance(low, list) and isinstance(high, list)
               and len(low) == len(high) == act_dim)
    obs_space = _box((arrays["data/obs"].shape[1],))
    act_space = _box((act_dim,), low if bounded else None, high if bounded else None)
    return obs_space, act_space


def export_minari(arrays: dict[str, np.ndarray], attrs: dict[str, Any],
                  root: str | os.PathLike[str], dataset_id: str, *, force: bool = False,
                  source: str = "") -> dict[str, Any]:
    """Write the dataset as the local Minari dataset ``root/<dataset_id>`` (module docstring).

    ``root`` is a Minari datasets directory (what ``MINARI_DATASETS_PATH`` names): load it with
    ``MINARI_DATASETS_PATH=root`` and ``minari.load_dataset(dataset_id)``.
    """
    minari = import_minari_package()
    from minari.data_collector.episode_buffer import EpisodeBuffer

    env_id = _env_id(attrs, source)
    check_minari_id(dataset_id)
    root_dir = Path(root)
    target = root_dir / dataset_id
    refuse_existing(target, force)
    ends = np.asarray(arrays["meta/episode_ends"], np.int64)
    starts = np.concatenate([[0], ends[:-1]])
    n, n_eps = int(ends[-1]), len(ends)
    rewards, is_reward = _rewards(arrays, n)
    where = {"data/obs": "observations", "data/action": "actions",
             "meta/episode_ends": EPISODE_ENDS_FROM["minari"]}
    if is_reward:
        where["data/reward"] = "rewards"
    infos: dict[str, tuple[np.ndarray, bool]] = {}
    for name, arr in sorted(arrays.items()):
        if name in where:
            continue
        if is_text_array(arr) or arr.dtype.kind not in "biuf":
            raise InputError(f"{name}: Minari step infos hold numbers only ({arr.dtype})",
                             path=source)
        group, key = name.split("/", 1)
        per_episode = group != "data"
        if per_episode and arr.shape[:1] != (n_eps,):
            raise InputError(f"{name}: Minari has a place for per-step arrays and per-episode "
                             f"ones ({n_eps} rows), not for {arr.shape[:1]}", path=source)
        infos[name] = (arr, per_episode)
        where[name] = f"infos/{group}/{key}"
    obs_space, act_space = minari_spaces(arrays, attrs)
    manifest = _manifest("minari", attrs, where, {
        "rewards": "data/reward" if is_reward else "zeros (the dataset has no data/reward)",
        "last_observation": "a copy of the episode's last observation (T + 1 rows)",
    })
    episodes = []
    for k in range(n_eps):
        s, e = int(starts[k]), int(ends[k])
        last = np.zeros(e - s, bool)
        last[-1] = True
        ep_infos: dict[str, dict[str, np.ndarray]] = {}
        for name, (arr, per_episode) in infos.items():
            group, key = name.split("/", 1)
            ep_infos.setdefault(group, {})[key] = _per_step(arr, starts, ends, k, per_episode)
        episodes.append(EpisodeBuffer(
            id=k,
            observations=_per_step(arrays["data/obs"], starts, ends, k, False),
            actions=np.asarray(arrays["data/action"][s:e]),
            rewards=rewards[s:e], terminations=np.zeros(e - s, bool), truncations=last,
            infos=ep_infos or None,
        ))
    collector = attrs.get("collector") or {}
    with atomic_output(target, force=force, is_dir=True) as tmp:
        with _minari_root(tmp.resolve()), warnings.catch_warnings():
            warnings.simplefilter("ignore")  # Minari's advice on optional metadata fields
            ds = minari.create_dataset_from_buffers(
                dataset_id, episodes, observation_space=obs_space, action_space=act_space,
                algorithm_name=f"doppler collect ({collector.get('name', 'unknown')})",
                author={"doppler"}, code_permalink="doppler_cli/envs/collect.py",
                description=f"doppler dataset of {env_id}, exported by `doppler export`",
                jpeg_encoding=False,
            )
            ds.storage.update_metadata({MANIFEST_ATTR: json.dumps(to_jsonable(manifest),
                                                                  sort_keys=True)})
        # Minari wrote tmp/<dataset_id>/data; keep only that dataset folder's content.
        built = tmp / dataset_id
        namespace_meta = sorted(tmp.rglob("namespace_metadata.json"))
        for child in list(built.iterdir()):
            os.replace(child, tmp / child.name)
        for p in namespace_meta:
            dest = root_dir / p.relative_to(tmp)
            if not dest.exists():
                dest.parent.mkdir(parents=True, exist_ok=True)
                shutil.copyfile(p, dest)
        top = tmp / dataset_id.split("/", 1)[0]
        if "/" in dataset_id:
            shutil.rmtree(top)
        else:
            built.rmdir()
    return manifest
