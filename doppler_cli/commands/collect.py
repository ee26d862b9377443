"""`doppler collect`: non-expert data from an env's scripted collector, or an imported file.

Thin: flags -> ``envs.collect.collect`` (or ``artifacts.importers``) -> ``write_dataset``, plus
videos of the first episodes and one JSON summary line on stdout.
"""

from __future__ import annotations

import re
import shutil
import time
from pathlib import Path
from typing import Any

import click
import numpy as np

from doppler_cli.artifacts import make_provenance, part_name, write_dataset
from doppler_cli.artifacts.atomic import atomic_output, check_not_input, refuse_existing
from doppler_cli.artifacts.dataset import backend_of, is_dataset_path
from doppler_cli.artifacts.jsonl import dumps_record
from doppler_cli.commands._options import parse_shard, seed_option, shard_from_environment, state
from doppler_cli.console import log, progress
from doppler_cli.errors import InputError

# Per domain (the env id's first word): the default --steps budget (DESIGN §5.1: maze2d is the
# D4RL-sized 1M-step stream; PushT and the quadruped are slower simulators) and the frame
# rate of episode videos (real time where the control rate allows; maze2d's 100 Hz is halved).
DOMAIN_DEFAULTS: dict[str, dict[str, Any]] = {
    "maze2d": {"steps": 1_000_000, "video_fps": 50},
    "pusht": {"steps": 200_000, "video_fps": 10},
    "quadruped": {"steps": 200_000, "video_fps": 20},
}
PART_FORMATS = {"zarr": ".zarr", "zarr.zip": ".zarr.zip", "h5": ".h5"}
VIDEO_SIZE = 480  # pixels of the schematic's longer side in videos


def domain_of(env_id: str) -> str:
    """``maze2d-medium`` -> ``maze2d``."""
    return env_id.split("-", 1)[0]


def videos_dir(output: Path, shard: tuple[int, int] | None) -> Path:
    """Where the episode videos of an output go: ``<out>.videos/`` (a shard's in a subfolder,
    outside the parts directory, so part readers never see it)."""
    if shard is None:
        return output.with_name(output.name + ".videos")
    return output.with_name(output.name + ".videos") / Path(part_name(*shard, "")).name


def write_episode_videos(env_id: str, episodes: list[dict[str, np.ndarray]], directory: Path,
                         *, force: bool, fps: float) -> list[str]:
    """``episode-000.mp4`` ... in ``directory`` (atomic as a whole): the schematic with the
    trajectory so far beside the camera frame, re-rendered from the stored sim states."""
    from doppler_cli.envs.collect import episode_frames
    from doppler_cli.envs.registry import make
    from doppler_cli.envs.schematic import draw_schematic
    from doppler_cli.envs.video import write_video

    env = make(env_id)
    names: list[str] = []
    try:
        with atomic_output(directory, force=force, is_dir=True) as tmp:
            for k, ep in enumerate(episodes):
                obs = ep["obs"]

                def draw(e: Any, _states: np.ndarray, t: int, obs: np.ndarray = obs) -> np.ndarray:
                    return draw_schematic(e.schematic(), trajectories=[obs[: t + 1]],
                                          size=VIDEO_SIZE)

                frames = episode_frames(env, ep["sim_state"], draw=draw)
                name = f"episode-{k:03d}.mp4"
                write_video(tmp / name, frames, fps=fps)
                names.append(str(directory / name))
    finally:
        env.close()
    return names


def _check_part_siblings(directory: Path, shard: tuple[int, int], target: Path,
                         force: bool) -> list[Path]:
    """Refuse a part that would make the directory ambiguous for readers: parts of another
    shard count (never removed: they may be another run's), or this shard's part already there
    in another format (returned for removal under ``force``, refused otherwise)."""
    if not directory.is_dir():
        return []
    index, count = shard
    pattern = re.compile(r"^part-(\d+)-of-(\d+)\.")
    same: list[Path] = []
    for entry in sorted(directory.iterdir()):
        m = pattern.match(entry.name)
        if not m or entry == target:
            continue
        if int(m.group(2)) != count:
            raise InputError(f"holds parts of another shard count ({entry.name}); use another "
                             "directory or remove them", path=str(directory))
        if int(m.group(1)) == index:
            same.append(entry)
    if same and not force:
        raise InputError(f"shard {index}/{count} is already there as {same[0].name} "
                         "(use --force to replace it)", path=str(directory))
    return same


def _check_shard_budget(shard: tuple[int, int], steps: int | None, episodes: int | None
                        ) -> None:
    """Refuse a shard whose share of the budget is nothing (more shards than steps)."""
    from doppler_cli.envs.collect import shard_budget

    total, unit = (steps, "steps") if steps is not None else (episodes, "episodes")
    assert total is not None
    if shard_budget(total, shard) == 0:
        raise InputError(f"--shard {shard[0]}/{shard[1]}: a budget of {total} {unit} leaves "
                         f"this shard nothing to collect (use at most {total} shards)")


def _env_or_fail(env_id: str) -> None:
    from doppler_cli.envs.registry import known_ids

    if env_id not in known_ids():
        raise InputError(f"unknown env '{env_id}' (known: {', '.join(known_ids())})")


def _import(env_id: str, source: str) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    """Convert ``source`` (a file, folder or local Minari dataset id) with the converter it
    needs and check it fits the env."""
    from doppler_cli.artifacts.importers import check_maze2d_layout, import_source
    from doppler_cli.envs.registry import make

    arrays, attrs = import_source(source, env_id)
    env = make(env_id)
    try:
        for name, dim in (("data/obs", env.obs_dim), ("data/action", env.act_dim)):
            if arrays[name].ndim != 2 or arrays[name].shape[1] != dim:
                raise InputError(f"{name} has shape {arrays[name].shape}, but {env_id} has "
                                 f"{dim} dims (check --env)", path=source)
        if domain_of(env_id) == "maze2d":
            check_maze2d_layout(arrays["data/obs"], env, source=source)
        spec = env.spec()
    finally:
        env.close()
    return arrays, {"env_id": env_id, "env_spec": spec, **attrs}


def _import_input(source: str) -> str:
    """The path provenance hashes for an import: a Minari id's local dataset folder."""
    from doppler_cli.artifacts.reimport import minari_data_dir

    if Path(source).exists():
        return source
    data = minari_data_dir(source)
    if data is None:
        raise InputError("no such file or directory", path=source)
    return str(data)


@click.command("collect")
@click.option("--env", "env_id", required=True,
              help="Env id (maze2d-medium, maze2d-large, pusht, quadruped-lab, "
                   "quadruped-office). With --import, the env the file's data belongs to.")
@click.option("-o", "--output", required=True, type=click.Path(dir_okay=True),
              help="Output dataset (.zarr, .zarr.zip, .h5, .hdf5: the suffix picks the format); "
                   "with a shard, a directory that receives the part.")
@click.option("--steps", type=click.IntRange(min=1), default=None,
              help="Total step budget over all shards (default per env: 1,000,000 for maze2d-*, "
                   "200,000 for pusht and quadruped-*). The last episode is cut to fit.")
@click.option("--episodes", type=click.IntRange(min=1), default=None,
              help="Total episode budget over all shards, instead of --steps.")
@seed_option
@click.option("--shard", "shard_text", default=None, metavar="I/N",
              help="Collect shard I of N (independent random stream, 1/N of the budget) into "
                   "OUTPUT/part-IIII-of-NNNN.<fmt>. Default from SLURM_ARRAY_TASK_ID/"
                   "SLURM_ARRAY_TASK_COUNT when set.")
@click.option("--part-format", type=click.Choice(list(PART_FORMATS)), default="zarr",
              show_default=True, help="Format of shard parts (a shard's OUTPUT is a directory).")
@click.option("--max-episode-steps", type=click.IntRange(min=1), default=None,
              help="Cut episodes at this many steps (default: the env's limit).")
@click.option("--video", "n_video", type=click.IntRange(min=0), default=0, show_default=True,
              help="Write the first N episodes as mp4 to OUTPUT.videos/episode-000.mp4 ... "
                   "(schematic with the trajectory so far, beside the camera frame).")
@click.option("--import", "import_path", default=None, metavar="SOURCE",
              help="Convert SOURCE instead of collecting: a D4RL maze2d HDF5 file (--env "
                   "maze2d-*), a Diffusion Policy PushT replay zarr (--env pusht), what "
                   "`doppler export` wrote (any env), or a local Minari dataset (its folder, "
                   "or its id under MINARI_DATASETS_PATH; never downloaded).")
@click.option("--force", is_flag=True, help="Overwrite an existing output (and its videos).")
def collect_command(env_id: str, output: str, steps: int | None, episodes: int | None,
                    seed: int | None, shard_text: str | None, part_format: str,
                    max_episode_steps: int | None, n_video: int, import_path: str | None,
                    force: bool) -> None:
    """Collect non-expert data with ENV's scripted collector into a dataset (DESIGN §3.1).

    Maze2d: D4RL's noisy waypoint controller to random cells; PushT: noisy pushing mixed with
    wandering; quadruped: noisy waypoint navigation. The same --seed gives identical arrays.
    With --import SOURCE, converts an existing D4RL maze2d HDF5 file, Diffusion Policy PushT
    zarr, `doppler export` output or local Minari dataset into the same layout instead (--env
    says which env, and for native D4RL / DP files which converter; the data's layout and,
    for maze2d, its positions are checked against it).

    Prints one JSON line: path, env, steps, episodes, content_hash, seconds, steps_per_s.
    """
    start = time.perf_counter()
    _env_or_fail(env_id)
    domain = domain_of(env_id)
    out = Path(output)
    if import_path is not None:
        given = [flag for flag, v in (("--steps", steps), ("--episodes", episodes),
                                      ("--shard", shard_text),
                                      ("--max-episode-steps", max_episode_steps)) if v is not None]
        if given:
            raise click.UsageError(f"{', '.join(given)} cannot be combined with --import")
        shard = None
    else:
        if steps is not None and episodes is not None:
            raise click.UsageError("give at most one of --steps and --episodes")
        if steps is None and episodes is None:
            steps = DOMAIN_DEFAULTS[domain]["steps"]
        shard = parse_shard(shard_text) if shard_text is not None else shard_from_environment()
        if shard is not None:
            _check_shard_budget(shard, steps, episodes)

    if shard is not None:
        if is_dataset_path(out):
            raise InputError("with a shard, -o names a directory of parts; drop the dataset "
                             "suffix (choose the parts' format with --part-format)",
                             path=str(out))
        if out.exists() and not out.is_dir():
            raise InputError("exists and is not a directory (shard parts go inside it)",
                             path=str(out))
        target = out / part_name(*shard, PART_FORMATS[part_format])
        stale = _check_part_siblings(out, shard, target, force)
    else:
        backend_of(out)  # InputError for an unknown suffix, before any work
        target = out
        stale = []
    if import_path is not None:
        import_path = _import_input(import_path)
        check_not_input(target, [import_path])  # --force must never overwrite the source
    video_dir = videos_dir(out, shard)
    # Refuse up front: a 1M-step run must not end in "exists".
    refuse_existing(target, force)
    if n_video:
        refuse_existing(video_dir, force)

    seed_value = state().resolve_seed(seed)
    t0 = time.perf_counter()
    if import_path is not None:
        arrays, attrs = _import(env_id, import_path)
        ends = arrays["meta/episode_ends"]
        starts = np.concatenate([[0], ends[:-1]])
        kept = [{"obs": arrays["data/obs"][s:e], "sim_state": arrays["data/sim_state"][s:e]}
                for s, e in list(zip(starts, ends, strict=True))[:n_video]]
        config: dict[str, Any] = {"env": env_id, "import": import_path, "video": n_video}
        inputs = [import_path]
    else:
        from doppler_cli.envs.collect import collect, shard_budget

        share = (0, 1) if shard is None else shard
        total = shard_budget(steps if steps is not None else episodes, share)  # type: ignore[arg-type]
        unit = "steps" if steps is not None else "episodes"
        with progress() as bar:
            task = bar.add_task(f"collect {env_id} ({unit})", total=total)
            collected = collect(
                env_id, steps=steps, episodes=episodes, seed=seed_value, shard=share,
                max_episode_steps=max_episode_steps, keep_episodes=n_video,
                on_progress=lambda done, _total: bar.update(task, completed=done),
            )
        arrays, attrs, kept = collected.arrays, collected.attrs, collected.episodes
        config = {"env": env_id, "steps": steps, "episodes": episodes, "seed": seed_value,
                  "shard": list(share), "max_episode_steps": max_episode_steps,
                  "video": n_video, "collector": attrs["collector"]}
        inputs = []
    collect_seconds = time.perf_counter() - t0

    attrs["provenance"] = make_provenance(argv=None, seed=seed_value, config=config,
                                          inputs=inputs)
    digest = write_dataset(target, arrays, attrs, force=force)
    for path in stale:  # this shard's part in another format, replaced under --force
        if path.is_dir():
            shutil.rmtree(path)
        else:
            path.unlink()
    n_steps = int(arrays["meta/episode_ends"][-1])
    n_eps = int(len(arrays["meta/episode_ends"]))
    log(f"collect: {n_steps} steps in {n_eps} episodes -> {target}")
    videos: list[str] = []
    if n_video and kept:
        videos = write_episode_videos(env_id, kept, video_dir, force=force,
                                      fps=DOMAIN_DEFAULTS[domain]["video_fps"])
        log(f"collect: {len(videos)} videos -> {video_dir}")
    seconds = time.perf_counter() - start
    summary: dict[str, Any] = {
        "path": str(target), "env": env_id, "steps": n_steps, "episodes": n_eps,
        "content_hash": digest, "seconds": round(seconds, 3),
        "steps_per_s": round(n_steps / collect_seconds, 1) if collect_seconds > 0 else None,
    }
    if shard is not None:
        summary["shard"] = list(shard)
    if import_path is not None:
        summary["imported"] = import_path
    if videos:
        summary["videos"] = videos
    click.echo(dumps_record(summary))
