"""`doppler diff A B`: compare two artifacts by content (like diff(1): 0 equal, 1 different)."""

from __future__ import annotations

import click

from doppler_cli.artifacts.diff import diff_artifacts


@click.command("diff")
@click.argument("a", type=click.Path(dir_okay=True, allow_dash=False))
@click.argument("b", type=click.Path(dir_okay=True, allow_dash=False))
@click.option("--quiet", "-q", is_flag=True, help="Print nothing; only the exit code tells.")
def diff_command(a: str, b: str, quiet: bool) -> None:
    """Compare artifacts A and B of the same kind: datasets (zarr, zarr.zip, HDF5, in any
    mix), closures, task files, checkpoints, plan streams and rollout results.

    Content is compared by hashes, attrs, array shapes and a numeric summary of what
    differs; provenance (time, argv, paths) is listed with '~' but does not count.
    Exit code 0 when the content is equal, 1 when it differs, 2 on trouble.
    """
    result = diff_artifacts(a, b)
    if not quiet:
        for line in result.lines:
            click.echo(line)
        click.echo(f"{result.kind}: {'equal' if result.equal else 'different'}")
    raise click.exceptions.Exit(0 if result.equal else 1)
