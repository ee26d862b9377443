"""`doppler closure`: the progression closure of task files and its transition table."""

from __future__ import annotations

import json

import click

from doppler_cli.artifacts.atomic import atomic_write_json, check_not_input
from doppler_cli.artifacts.hashing import json_content_hash
from doppler_cli.artifacts.provenance import finalize, make_provenance
from doppler_cli.commands._options import force_option
from doppler_cli.commands._tasks import (
    load_tasks,
    natural_key,
    parse_props,
    resolve_task_file,
)
from doppler_cli.errors import InputError
from doppler_cli.ltl import ASSIGNMENT_MODES, Closure, build_closure, propositions_of


def closure_of_files(
    task_files: list[str], propositions: list[str] | None, assignments: str
) -> Closure:
    """Read the task files (in order, formulas deduplicated) and build their closure.

    Propositions default to those the formulas mention, in natural order; a pipeline passes
    the env's (``--env``) so labels and table columns agree."""
    tasks = [t for path in task_files for t in load_tasks(path, propositions)]
    if propositions is None:
        seen = {p for t in tasks for p in propositions_of(t.formula)}
        propositions = sorted(seen, key=natural_key)
        if not propositions:
            raise InputError("the tasks mention no propositions; give --props or --env")
    try:
        return build_closure([t.formula for t in tasks], propositions, assignments)
    except ValueError as e:
        raise InputError(str(e)) from e


@click.command("closure")
@click.argument("task_files", nargs=-1, required=True, type=click.Path(allow_dash=True))
@click.option("--output", "-o", required=True,
              help="Closure JSON to write ('-' for stdout).")
@click.option("--assignments", type=click.Choice(ASSIGNMENT_MODES), default="exclusive",
              show_default=True,
              help="Truth assignments the labeler allows: 'exclusive' = none or exactly one "
                   "proposition true (disjoint regions); 'all' = every subset.")
@click.option("--props", "props_text", default=None,
              help="Propositions (comma-separated or p0..p5); default: those of --env, else "
                   "those the tasks mention.")
@click.option("--env", "env_id", default=None,
              help="Take the propositions from this env's labeler (e.g. maze2d-medium).")
@force_option
def closure_command(
    task_files: tuple[str, ...], output: str, assignments: str, props_text: str | None,
    env_id: str | None, force: bool,
) -> None:
    """Build the progression closure cl(D) of TASK_FILES: every formula reachable by LTL
    progression under the allowed truth assignments, with the transition table
    next[formula][assignment] and the paper's step reward (+1 on reaching true, -1 on
    reaching false). Pass the training tasks only, so test tasks stay unseen. A task file is a
    path, '-' for stdin, or the name of a shipped task set (see `doppler tasks`).

    Writes JSON (schema doppler.closure/1, see README) and prints a summary line on stdout.
    """
    if props_text and env_id:
        raise InputError("give at most one of --props and --env")
    task_files = tuple(resolve_task_file(p) for p in task_files)  # names -> shipped files
    props = parse_props(props_text) if props_text else None
    if env_id:
        from doppler_cli.envs.registry import make

        props = make(env_id).region_spec.propositions
    if output != "-":
        check_not_input(output, list(task_files))
    closure = closure_of_files(list(task_files), props, assignments)
    body = closure.to_json_dict()
    content_hash = json_content_hash(body)
    prov = make_provenance(
        argv=None, seed=None,
        config={"assignments": assignments, "propositions": list(closure.propositions),
                "env": env_id},
        inputs=[p for p in task_files if p != "-"],
    )
    body["provenance"] = finalize(prov, content_hash)
    body["content_hash"] = content_hash
    atomic_write_json(output, body, force=force)
    if output != "-":
        click.echo(json.dumps({"output": output, **closure.summary(),
                               "content_hash": content_hash}))
