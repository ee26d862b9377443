"""`doppler report RESULTS... -o REPORT_DIR`: the paper's tables and figures from rollouts.

Thin: ``evaluation.metrics.load_results`` -> ``evaluation.report.write_report``; the tables go
to stderr (rich), one JSON summary line to stdout.
"""

from __future__ import annotations

import click

from doppler_cli.commands._options import force_option


@click.command("report")
@click.argument("results", nargs=-1, type=click.Path(dir_okay=True))
@click.option("--episodes", "episodes_files", multiple=True, type=click.Path(dir_okay=False),
              help="Make the report from an episodes.csv(.gz) alone (no RESULTS): the "
                   "committed per-episode data regenerates summary.json and report.md; "
                   "trajectory figures and videos are skipped. Repeat it to report the "
                   "episodes of several files as one table (e.g. two committed results "
                   "folders, whose rows then get paired differences to each other); an "
                   "episode found in two files is an error.")
@click.option("-o", "--output", required=True, type=click.Path(file_okay=False),
              help="Report directory to write: report.md, report.html, summary.json and the "
                   "figures.")
@click.option("--paper", is_flag=True,
              help="Add the paper's figures (Tables I-IV) in a column and as diamonds on the "
                   "satisfaction bars.")
@click.option("--reference", default=None, metavar="LABEL",
              help="Take the paired differences (same task, start and seed) against the row "
                   "labelled LABEL, e.g. 'doppler-iid (critic_inputs=labels)', instead of the "
                   "paper's method (default: the row that runs doppler as published). Give it "
                   "again with --episodes to regenerate such a report.")
@click.option("--figures/--no-figures", default=True, show_default=True,
              help="Draw the trajectory figures (the paper's Fig. 2) and satisfaction bars.")
@click.option("--videos/--no-videos", default=True, show_default=True,
              help="Show the rollout videos found next to the inputs (RESULTS.videos/, from "
                   "`rollout --video N`) in report.html.")
@force_option
def report_command(results: tuple[str, ...], episodes_files: tuple[str, ...], output: str,
                   paper: bool, reference: str | None, figures: bool, videos: bool,
                   force: bool) -> None:
    """Report RESULTS (rollout results datasets or shard part directories; any mix of
    methods, envs, seeds and conditions) in the paper's Table I layout: env x method rows,
    planning and rollout satisfaction on the train and test tasks as mean ± std over seeds,
    failure rate and steps of successful episodes (Table IV), and satisfaction at the env's
    D4RL episode limit. With PushT results also Table II (method x LTL set: satisfaction and
    score, the mean of each episode's max clip(coverage/0.95, 0, 1)); with quadruped-lab /
    -office results Table III (env x method: nominal "LTL" and --perturb "Perturbation"
    satisfaction). Shards and seeds of one configuration are pooled, so a report over
    shards equals the report over the merged results.

    Writes OUTPUT/report.md, OUTPUT/summary.json, PNG figures (trajectories over the scene,
    satisfaction bars) and OUTPUT/report.html, one page to open in a browser: the tables, the
    figures and the inputs' rollout videos playing inline. Prints the tables on stderr and one
    JSON line on stdout.
    """
    from doppler_cli.artifacts import make_provenance
    from doppler_cli.artifacts.atomic import check_not_input, refuse_existing
    from doppler_cli.artifacts.jsonl import dumps_record
    from doppler_cli.console import err_console
    from doppler_cli.errors import InputError
    from doppler_cli.evaluation.metrics import load_results
    from doppler_cli.evaluation.report import rich_tables, write_report

    if bool(results) == bool(episodes_files):
        raise InputError("give RESULTS or --episodes FILE (one of them)")
    inputs = list(results) if results else list(episodes_files)
    check_not_input(output, inputs)
    refuse_existing(output, force)
    rows = None
    counts: list[tuple[str, int]] | None = None
    if episodes_files:
        from doppler_cli.evaluation.episodes import join_episodes

        rows, counts = join_episodes(episodes_files)
    sets = load_results(results)
    provenance = make_provenance(argv=None, seed=None, config={"paper": paper,
                                                               "figures": figures,
                                                               "videos": videos},
                                 inputs=inputs)
    provenance.pop("created", None)  # the report is a function of its inputs only
    if reference is not None:  # absent by default, so default reports are as they were
        provenance["config"]["reference"] = reference
    report, out = write_report(output, sets, paper=paper, figures=figures, force=force,
                               provenance=provenance, videos=videos, episodes=rows,
                               episodes_inputs=counts, reference=reference)
    from rich.console import Console

    # Wide tables: a log file or a pipe gets them unwrapped, a terminal at its own width.
    base = err_console()
    console = base if base.is_terminal else Console(stderr=True, highlight=False, width=200)
    for table in rich_tables(report):
        console.print(table)
    rows = []
    for g in report.groups:
        row = {"env": g.env_id, "method": g.label, "condition": g.condition}
        for split in report.splits:
            s = g.summary(split)
            row[split] = {"planning": s["plan_sat"]["mean"], "rollout": s["roll_sat"]["mean"],
                          "seeds": s["roll_sat"]["seeds"]}
            if s["roll_score"]["mean"] is not None:  # PushT (Table II)
                row[split]["score"] = s["roll_score"]["mean"]
        rows.append(row)
    click.echo(dumps_record({"output": str(out), "report": str(out / "report.md"),
                             "html": str(out / "report.html"),
                             "summary": str(out / "summary.json"), "groups": rows}))
