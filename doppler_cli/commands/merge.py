"""`doppler merge PARTS... -o RESULTS.zarr`: one results dataset from the shard parts of a
`doppler rollout --shard I/N` job array.

Thin: ``evaluation.merge.merge_rollout_parts`` (stream order, atomic write); a log line on
stderr, one JSON summary line on stdout.
"""

from __future__ import annotations

import click

from doppler_cli.commands._options import force_option


@click.command("merge")
@click.argument("parts", nargs=-1, required=True, type=click.Path(dir_okay=True))
@click.option("-o", "--output", required=True, type=click.Path(dir_okay=True),
              help="Merged results dataset to write (.zarr, .zarr.zip, .h5); never one of "
                   "the parts.")
@force_option
def merge_command(parts: tuple[str, ...], output: str, force: bool) -> None:
    """Merge the shard parts of one `doppler rollout --shard I/N` run into one results
    dataset: PARTS are the parts directory (the rollout's -o, holding part-IIII-of-NNNN.zarr)
    or the part datasets themselves, in any order, together all N shards of one rollout.

    The chunks are put back in stream order (chunk c from shard c mod N), so OUTPUT holds
    the arrays and attrs the unsharded `doppler rollout` would have written (`doppler diff`
    reports them equal); provenance names the parts. Parts of different rollouts or shard
    counts, a missing or repeated shard, and an OUTPUT that is an input are refused (exit 2).
    Prints one JSON line: path, parts, episodes, content_hash.
    """
    from doppler_cli.artifacts.jsonl import dumps_record
    from doppler_cli.console import log
    from doppler_cli.evaluation.merge import merge_rollout_parts

    summary = merge_rollout_parts(parts, output, force=force)
    log(f"merge: {summary['parts']} part(s), {summary['episodes']} episodes -> "
        f"{summary['path']} ({summary['content_hash'][:19]})")
    click.echo(dumps_record(summary))
