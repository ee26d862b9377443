"""`doppler ltl-sample`: LTL2Action-style task sets, sampled with a seed or enumerated."""

from __future__ import annotations

import json
import random
import re
from pathlib import Path

import click

from doppler_cli import __version__
from doppler_cli.artifacts.atomic import atomic_write_text, refuse_existing
from doppler_cli.commands._options import force_option, seed_option, state
from doppler_cli.commands._tasks import load_tasks, parse_props
from doppler_cli.errors import InputError
from doppler_cli.ltl import TEMPLATES, enumerate_all, format_tasks, formula_depth, sample, split


def _range(text: str | None, option: str) -> tuple[int, int] | None:
    if text is None:
        return None
    m = re.fullmatch(r"\s*(\d+)\s*(?:-\s*(\d+)\s*)?", text)
    if not m:
        raise InputError(f"{option}: expected N or MIN-MAX, got '{text}'")
    lo = int(m.group(1))
    hi = int(m.group(2)) if m.group(2) else lo
    if lo < 1 or hi < lo:
        raise InputError(f"{option}: invalid range '{text}'")
    return lo, hi


def _quota(text: str | None) -> dict[int, int] | None:
    if text is None:
        return None
    out: dict[int, int] = {}
    for part in text.split(","):
        m = re.fullmatch(r"\s*(\d+)\s*:\s*(\d+)\s*", part)
        if not m:
            raise InputError(f"--quota: expected DEPTH:COUNT[,DEPTH:COUNT...], got '{text}'")
        out[int(m.group(1))] = int(m.group(2))
    return out


def split_paths(output: str) -> tuple[Path, Path]:
    """``tasks.txt`` -> ``tasks-train.txt``, ``tasks-test.txt``."""
    p = Path(output)
    suffix = p.suffix or ".txt"
    return p.with_name(f"{p.stem}-train{suffix}"), p.with_name(f"{p.stem}-test{suffix}")


def sample_task_set(
    *,
    template: str,
    props: list[str],
    n: int | None,
    enumerate_template: bool,
    levels: tuple[int, int] | None,
    conjunctions: tuple[int, int] | None,
    quota: dict[int, int] | None,
    split_fraction: float | None,
    test_depth: int | None,
    seed: int,
    exclude: list | None = None,
) -> tuple[list, list | None, list | None]:
    """The formulas, and with ``split_fraction`` the train and test lists.

    One ``random.Random(seed)`` draws the formulas and then the split, so the paper's Maze2d
    set is ``doppler ltl-sample --template until --n 200 --quota 1:30,2:170 --split 0.8
    --test-depth 2 --seed 0`` (equal to ``ltl.maze2d_task_set(0)``). ``exclude``: formulas
    kept out of the set as written and after one progression step (``ltl.samplers``)."""
    rng = random.Random(seed)
    try:
        if enumerate_template:
            formulas = enumerate_all(template, props, levels, conjunctions, exclude=exclude)
        else:
            formulas = sample(template, props, n or 0, rng, levels, conjunctions, quota,
                              exclude=exclude)
        if split_fraction is None:
            return formulas, None, None
        test_filter = None if test_depth is None else (lambda f: formula_depth(f) == test_depth)
        parts = split(formulas, split_fraction, rng, test_filter=test_filter)
    except ValueError as e:
        raise InputError(str(e)) from e
    return formulas, parts.train, parts.test


@click.command("ltl-sample")
@click.option("--template", "-t", type=click.Choice(TEMPLATES), default="until",
              show_default=True, help="Task template (LTL2Action's samplers).")
@click.option("--props", "props_text", default="p0..p5", show_default=True,
              help="Propositions: comma-separated names or a range like p0..p5.")
@click.option("--n", "n", type=int, default=None,
              help="Number of distinct formulas to sample (omit with --all).")
@click.option("--all", "enumerate_template", is_flag=True,
              help="Enumerate every formula of the template instead of sampling.")
@click.option("--levels", default=None,
              help="Levels per conjunct, N or MIN-MAX (until/eventually: nesting depth; "
                   "avoid: avoided propositions). Default 1-2.")
@click.option("--conjunctions", default=None,
              help="Conjuncts per formula, N or MIN-MAX. Default 1.")
@click.option("--quota", default=None,
              help="Formulas per depth, e.g. 1:30,2:170 (must sum to --n).")
@click.option("--split", "split_fraction", type=click.FloatRange(0, 1), default=None,
              help="Also write OUT-train.txt and OUT-test.txt with this train fraction.")
@click.option("--test-depth", type=int, default=None,
              help="With --split, draw test formulas only among those of this depth.")
@click.option("--exclude", "exclude_files", multiple=True,
              help="Task file (or shipped set name) whose formulas, and their one-step "
                   "progressions, the new set must not hold, nor step into; repeatable. For a "
                   "validation set disjoint from train and test.")
@click.option("--note", "notes", multiple=True,
              help="A comment line for the file's header (why the set is what it is); "
                   "repeatable.")
@click.option("--output", "-o", default="-", show_default=True,
              help="Task file to write ('-' for stdout; --split needs a file).")
@seed_option
@force_option
def ltl_sample_command(
    template: str, props_text: str, n: int | None, enumerate_template: bool, levels: str | None,
    conjunctions: str | None, quota: str | None, split_fraction: float | None,
    test_depth: int | None, exclude_files: tuple[str, ...], notes: tuple[str, ...],
    output: str, seed: int | None, force: bool,
) -> None:
    """Sample (or with --all enumerate) a set of LTL task formulas and write a task file.

    Deterministic for a --seed. The file starts with a comment holding the command that made
    it. With --split, the train and test files are written beside OUT; a summary JSON line
    goes to stdout unless the tasks themselves do.
    """
    if enumerate_template == (n is not None):
        raise InputError("give exactly one of --n and --all")
    if split_fraction is not None and output == "-":
        raise InputError("--split needs --output FILE (the train/test files go beside it)")
    if test_depth is not None and split_fraction is None:
        raise InputError("--test-depth only applies with --split")
    props = parse_props(props_text)
    seed_ = state().resolve_seed(seed)
    excluded = None
    if exclude_files:
        excluded = [t.formula for path in exclude_files for t in load_tasks(path)]
    formulas, train, test = sample_task_set(
        template=template, props=props, n=n, enumerate_template=enumerate_template,
        levels=_range(levels, "--levels"), conjunctions=_range(conjunctions, "--conjunctions"),
        quota=_quota(quota), split_fraction=split_fraction, test_depth=test_depth, seed=seed_,
        exclude=excluded,
    )
    # The header is built from the resolved options, not argv, so the same set always has
    # the same bytes however it was invoked.
    cmd = ["doppler ltl-sample", f"--template {template}", f"--props {','.join(props)}"]
    cmd.append("--all" if enumerate_template else f"--n {n}")
    for flag, value in (("--levels", levels), ("--conjunctions", conjunctions),
                        ("--quota", quota), ("--split", split_fraction),
                        ("--test-depth", test_depth)):
        if value is not None:
            cmd.append(f"{flag} {value}")
    cmd += [f"--exclude {Path(path).name}" for path in exclude_files]
    cmd.append(f"--seed {seed_}")
    if output != "-":
        cmd.append(f"-o {Path(output).name}")
    made_by = " ".join(cmd)
    outputs = [(output, formulas, f"{len(formulas)} {template} formulas")]
    if split_fraction is not None:
        train_path, test_path = split_paths(output)
        outputs += [(str(train_path), train, f"train split: {len(train or [])} formulas"),
                    (str(test_path), test, f"test split: {len(test or [])} formulas")]
        for path, _, _ in outputs:
            refuse_existing(path, force)
    for path, items, what in outputs:
        header = [f"made by: {made_by}", f"{what} (doppler {__version__})", *notes]
        atomic_write_text(path, format_tasks(items or [], header), force=force)
    if output != "-":
        summary = {"template": template, "formulas": len(formulas), "output": output,
                   "seed": seed_}
        if split_fraction is not None:
            summary.update(train=len(train or []), test=len(test or []),
                           train_output=outputs[1][0], test_output=outputs[2][0])
        click.echo(json.dumps(summary))
