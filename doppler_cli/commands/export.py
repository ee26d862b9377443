"""`doppler export DATASET -o OUT --format d4rl|minari|dp-zarr`: a dataset in a format other
code reads (Diffuser's and LTLDoG's D4RL HDF5 loaders, Minari, Diffusion Policy's zarr).

Thin: flags -> ``artifacts.exporters``; a log line on stderr, one JSON summary line on stdout.
``doppler collect --import OUT`` reads every format back into the same arrays.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import click

from doppler_cli.artifacts.exporters import FORMATS
from doppler_cli.commands._options import force_option


@click.command("export")
@click.argument("dataset", type=click.Path(dir_okay=True))
@click.option("-o", "--output", required=True, type=click.Path(dir_okay=True),
              help="d4rl: an .hdf5 / .h5 file; dp-zarr: a .zarr or .zarr.zip; minari: a "
                   "Minari datasets directory (what MINARI_DATASETS_PATH names), which "
                   "receives OUTPUT/<dataset id>.")
@click.option("--format", "fmt", required=True, type=click.Choice(FORMATS),
              help="d4rl: D4RL's HDF5 keys; minari: a local Minari dataset (needs the minari "
                   "extra); dp-zarr: Diffusion Policy's ReplayBuffer zarr.")
@click.option("--dataset-id", default=None, metavar="ID",
              help="Minari dataset id (default doppler/<env>-<DATASET name>-v0).")
@force_option
def export_command(dataset: str, output: str, fmt: str, dataset_id: str | None,
                   force: bool) -> None:
    """Export DATASET (a collected or imported dataset) to OUTPUT in another format.

    The format's own keys carry the data (observations, actions, rewards, terminals,
    timeouts, infos/qpos, infos/qvel for D4RL; data/* and meta/episode_ends for Diffusion
    Policy; episodes for Minari); labels, sim states and other arrays go where each format
    keeps extras, named in a doppler_export manifest, so `doppler collect --import OUTPUT`
    gives back the same arrays. Prints one JSON line: path, format, env, steps, episodes
    (and dataset_id for Minari).
    """
    from doppler_cli.artifacts import make_provenance, open_dataset, validate
    from doppler_cli.artifacts.atomic import check_not_input, refuse_existing
    from doppler_cli.artifacts.dataset import backend_of
    from doppler_cli.artifacts.exporters import (
        check_minari_id,
        default_minari_id,
        export_d4rl,
        export_dp_zarr,
        export_minari,
        import_minari_package,
    )
    from doppler_cli.artifacts.jsonl import dumps_record
    from doppler_cli.console import log
    from doppler_cli.errors import InputError

    out = Path(output)
    if dataset_id is not None and fmt != "minari":
        raise click.UsageError("--dataset-id is for --format minari only")
    with open_dataset(dataset) as ds:
        validate(ds)
        arrays = ds.load_all()
        attrs = ds.attrs
    env_id = attrs.get("env_id")
    if not isinstance(env_id, str):
        raise InputError("env_id: missing (an export needs the env the data belongs to)",
                         path=dataset)
    if fmt == "minari":
        import_minari_package()  # the missing extra is reported before any work
        dataset_id = check_minari_id(dataset_id or default_minari_id(env_id, dataset))
        target = out / dataset_id
    else:
        kind = backend_of(out)
        if (fmt == "d4rl") != (kind == "hdf5"):
            want = ".hdf5 / .h5" if fmt == "d4rl" else ".zarr / .zarr.zip"
            raise InputError(f"--format {fmt} writes a {want} file", path=str(out))
        target = out
    check_not_input(target, [dataset])
    refuse_existing(target, force)
    attrs["provenance"] = make_provenance(
        argv=None, seed=None, inputs=[dataset],
        config={"format": fmt, "dataset_id": dataset_id})
    if fmt == "d4rl":
        export_d4rl(arrays, attrs, target, force=force, source=dataset)
    elif fmt == "dp-zarr":
        export_dp_zarr(arrays, attrs, target, force=force, source=dataset)
    else:
        assert dataset_id is not None
        export_minari(arrays, attrs, out, dataset_id, force=force, source=dataset)
    ends = arrays["meta/episode_ends"]
    summary: dict[str, Any] = {"path": str(target), "format": fmt, "env": env_id,
                               "steps": int(ends[-1]), "episodes": int(len(ends))}
    if dataset_id is not None:
        summary["dataset_id"] = dataset_id
    log(f"export: {summary['steps']} steps in {summary['episodes']} episodes -> {target} "
        f"({fmt})")
    click.echo(dumps_record(summary))
