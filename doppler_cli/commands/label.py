"""`doppler label`: add the truth assignment of every step (``data/labels``) to a dataset.

Thin: resolve the region spec (the dataset's env, ``--env`` or ``--regions``) and call
``envs.labeling.label_dataset``, which writes atomically in place.
"""

from __future__ import annotations

from pathlib import Path

import click

from doppler_cli.artifacts import make_provenance
from doppler_cli.artifacts.jsonl import dumps_record
from doppler_cli.console import log
from doppler_cli.envs.labeling import dataset_env_id, dataset_parts, label_dataset
from doppler_cli.envs.regions import RegionSpec
from doppler_cli.errors import InputError


def resolve_region_spec(dataset: str, env_id: str | None, regions_path: str | None
                        ) -> tuple[RegionSpec, str]:
    """(the region spec, where it came from): a JSON file, the --env, or the dataset's env."""
    if regions_path is not None:
        return RegionSpec.load(regions_path), regions_path
    if env_id is None:
        env_id = dataset_env_id(dataset)
        if env_id is None:
            raise InputError("has no env_id attr: give --env ID or --regions FILE",
                             path=dataset)
    from doppler_cli.envs.registry import make

    env = make(env_id)  # an unknown id is an InputError listing the known ones
    try:
        return env.region_spec, env_id
    finally:
        env.close()


@click.command("label")
@click.argument("dataset", type=click.Path(dir_okay=True))
@click.option("--env", "env_id", default=None,
              help="Use this env's regions (default: the dataset's env_id attr).")
@click.option("--regions", "regions_path", type=click.Path(dir_okay=False), default=None,
              help="A region spec JSON file (propositions and their disjoint boxes or circles) "
                   "to label with instead of an env's regions.")
@click.option("--force", is_flag=True,
              help="Recompute and replace labels that are already there.")
def label_command(dataset: str, env_id: str | None, regions_path: str | None,
                  force: bool) -> None:
    """Label DATASET in place: add data/labels (T, P) uint8 and the attrs propositions and
    regions, from the env's labeler applied to every stored observation.

    DATASET may be a shard directory (collect --shard): every part is labeled. This is the one
    stage that modifies its input; the write is atomic, and a dataset whose content hash does
    not match its arrays is refused before anything is written. Running it again with the
    same regions changes nothing ("unchanged": true) unless --force. Prints one JSON line:
    path, propositions, the fraction of steps each one holds, unchanged.
    """
    if env_id is not None and regions_path is not None:
        raise click.UsageError("give at most one of --env and --regions")
    dataset_parts(dataset)  # a missing or non-dataset path fails before any env is built
    spec, source = resolve_region_spec(dataset, env_id, regions_path)
    inputs = [regions_path] if regions_path is not None else []
    provenance = make_provenance(argv=None, seed=None, inputs=inputs,
                                 config={"regions_from": source, "force": force,
                                         "regions": spec.to_dict()})
    summary = label_dataset(dataset, spec, force=force, provenance=provenance)
    summary["regions_from"] = source
    what = "unchanged" if summary["unchanged"] else f"labeled {summary['steps']} steps"
    log(f"label: {Path(dataset)}: {what} (regions of {source})")
    click.echo(dumps_record(summary))
