"""`doppler tasks`: the task sets shipped with the package, by name."""

from __future__ import annotations

import click

from doppler_cli.commands._tasks import load_tasks, shipped_task_sets


@click.command("tasks")
@click.option("--paths", is_flag=True, help="Add each set's file path as a third column.")
def tasks_command(paths: bool) -> None:
    """List the shipped task sets: one line per set, its name and number of tasks
    (tab-separated). Every task-file argument (`closure TASK_FILES`, `plan --ltl-file`)
    accepts such a name in place of a path; a path that exists wins over a name.
    """
    for name, path in shipped_task_sets().items():
        row = [name, str(len(load_tasks(str(path))))]
        if paths:
            row.append(str(path))
        click.echo("\t".join(row))
