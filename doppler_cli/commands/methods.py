"""`doppler methods [METHOD...] [--json | --shell]`: the planning methods this
doppler registers, the model roles each one loads, and how each role's model is trained.

The facts live in :mod:`doppler_cli.planning.methods` (``Method.requires``, ``MODEL_ROLES``,
``TRAINING``); this command only serialises them, so the stage scripts (stages/lib/pipeline.sh,
stages/cluster/) ask the installed doppler instead of keeping a copy.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

import click

if TYPE_CHECKING:
    from doppler_cli.planning.methods import Training

SCHEMA = "doppler.methods/1"


def methods_document(names: Sequence[str] = ()) -> dict[str, Any]:
    """The ``--json`` document of ``names`` (every registered method when empty); the schema
    is the command's --help."""
    from doppler_cli.planning.methods import (
        MODEL_ROLES,
        TRAINING,
        get_method,
        method_names,
        role_order,
        training_roles,
    )

    selected = list(dict.fromkeys(names)) or method_names()
    methods = [get_method(n) for n in selected]  # unknown name -> InputError, exit 2
    roles = training_roles(selected) if names else role_order()
    return {
        "schema": SCHEMA,
        "methods": [{"name": m.name, "summary": m.summary, "requires": list(m.requires),
                     "trains": training_roles([m.name]), "open_loop": m.open_loop,
                     "execution": m.execution} for m in methods],
        "roles": [_role(r, MODEL_ROLES[r].filename, TRAINING.get(r)) for r in roles],
    }


def _role(name: str, filename: str, training: Training | None) -> dict[str, Any]:
    return {"name": name, "file": filename,
            "command": training.command if training else None,
            "needs": list(training.needs) if training else [],
            "closure": bool(training and training.closure),
            "ddp": bool(training and training.ddp)}


def _yes(flag: bool) -> str:
    return "yes" if flag else "no"


def shell_lines(doc: dict[str, Any]) -> list[str]:
    """The ``--shell`` lines: ``method NAME TRAINS...`` per method, then ``role NAME FILE
    COMMAND CLOSURE DDP NEEDS...`` per role."""
    return ([" ".join(["method", m["name"], *m["trains"]]) for m in doc["methods"]]
            + [" ".join(["role", r["name"], r["file"], r["command"] or "-", _yes(r["closure"]),
                         _yes(r["ddp"]), *r["needs"]]) for r in doc["roles"]])


def table_lines(doc: dict[str, Any]) -> list[str]:
    """The human listing: one row per method, then one per role."""
    rows = [("method", "requires", "trains", "planning", "summary")]
    for m in doc["methods"]:
        loop = "open loop" if m["open_loop"] else "replans"
        rows.append((m["name"], " ".join(m["requires"]), " ".join(m["trains"]),
                     f"{loop}, {m['execution']}", m["summary"]))
    roles = [("role", "file", "trained by", "reads")]
    for r in doc["roles"]:
        reads = [*r["needs"], *(["closure"] if r["closure"] else [])]
        roles.append((r["name"], r["file"], r["command"] or "- (not trained by the stages)",
                      ", ".join(reads) or "-"))
    return [*_aligned(rows), "", *_aligned(roles)]


def _aligned(rows: list[tuple[str, ...]]) -> list[str]:
    widths = [max(len(row[i]) for row in rows) for i in range(len(rows[0]) - 1)]
    return ["  ".join([*(c.ljust(w) for c, w in zip(row, widths, strict=False)), row[-1]])
            .rstrip() for row in rows]


@click.command("methods")
@click.argument("names", nargs=-1, metavar="[METHOD]...")
@click.option("--json", "as_json", is_flag=True,
              help="One JSON document (schema below) instead of the table.")
@click.option("--shell", "as_lines", is_flag=True,
              help="The same as lines of words for shell scripts (format below).")
def methods_command(names: tuple[str, ...], as_json: bool, as_lines: bool) -> None:
    """List the planning methods (`plan --method`), the model roles each loads from a run
    folder, and how the stage pipelines train each role's model. METHOD... restricts the
    listing to those methods and the roles they need (default: every method and role).

    \b
    --json prints {"schema": "doppler.methods/1", "methods": [...], "roles": [...]}:
      methods[]  in registration order, each:
        name       the --method name
        summary    one line on what it does
        requires   the model roles it loads from the run folder (--models RUN/)
        trains     the roles a pipeline trains for it: requires plus, transitively,
                   the roles their training needs, in training order
        open_loop  true: plans once and runs the plan to its end; false: replans
        execution  "track" (follow the planned states) or "actions" (apply them)
      roles[]    in training order (every role after the roles it needs), each:
        name       the role (e.g. "diffusion")
        file       its file in a run folder (e.g. "diffusion.pt")
        command    the doppler command that trains it: `doppler COMMAND DATASET -o
                   RUN/FILE` (null: the stage pipelines cannot train it)
        needs      the roles whose models that training reads, each passed as
                   --ROLE RUN/FILE (e.g. train-critic --diffusion RUN/diffusion.pt)
        closure    true: the training also reads the training tasks' closure (--closure)
        ddp        true: the command trains with DDP under torchrun; false: one process

    \b
    --shell prints the same as one line per method, then one per role, in the same orders
    (words separated by single spaces, for `read -r`):
      method NAME TRAINS...                          (TRAINS: the method's trains)
      role NAME FILE COMMAND CLOSURE DDP NEEDS...    (COMMAND '-' for null; CLOSURE and
                                                     DDP yes/no; NEEDS: none or more)
    """
    from doppler_cli.errors import InputError

    if as_json and as_lines:
        raise InputError("--json and --shell are exclusive: give one of them")
    doc = methods_document(names)
    if as_json:
        click.echo(json.dumps(doc, indent=2))
    elif as_lines:
        for line in shell_lines(doc):
            click.echo(line)
    else:
        for line in table_lines(doc):
            click.echo(line)
