"""`doppler train-regressor DATASET --plan RUN/plan.pt --closure CLOSURE -o RUN/regressor.pt`:
train LTLDoG-R's satisfaction regressor on noisy long-horizon trajectories."""

from __future__ import annotations

import sys
from typing import Any

import click

from doppler_cli.commands._options import state
from doppler_cli.commands._training import (
    check_threads,
    device_options,
    preset_option,
    resume_option,
    settings_options,
    snapshot_option,
)
from doppler_cli.learn.regressor_config import PRESETS, RegressorTrainConfig


@click.command("train-regressor")
@click.argument("dataset", type=click.Path(dir_okay=True, allow_dash=False))
@click.option("--plan", "plan_path", required=True, type=click.Path(dir_okay=False),
              help="The long-horizon plan diffusion checkpoint (train-diffusion --horizon H, "
                   "e.g. RUN/plan.pt): its horizon is the window length, its DDPM schedule "
                   "noises the training trajectories and its normalizer sets the units.")
@click.option("--closure", "closure_path", required=True, type=click.Path(dir_okay=False),
              help="The training closure JSON (`doppler closure TRAIN_TASKS --env ENV`): its "
                   "non-terminal formulas are the training formulas; its propositions must be "
                   "the dataset's label columns.")
@click.option("-o", "--output", required=True, type=click.Path(dir_okay=False),
              help="Regressor checkpoint to write (e.g. RUN/regressor.pt); the training state "
                   "and metrics go beside it.")
@preset_option("Size preset: tiny (tests, seconds), small (2-core CPU), paper (LTLDoG's "
               "scale, GPU).")
@settings_options(RegressorTrainConfig, PRESETS)
@resume_option
@snapshot_option
@device_options(threads="CPU threads (default: torch's).")
def train_regressor_command(
    dataset: str, plan_path: str, closure_path: str, output: str, preset: str, resume: bool,
    snapshot_every: int | None, device: str, threads: int | None, force: bool,
    seed: int | None, **settings: Any,
) -> None:
    """Train LTLDoG-R's satisfaction regressor R(x_t, t, φ) on DATASET for the PLAN model.

    Pairs are windows of the plan model's horizon from the (labelled) DATASET and formulas of
    the CLOSURE; the label is the exact finite-trace verdict of φ on the window's labels
    (rows 1..H-1, judged with LTLf semantics when still open). The window is noised with the
    plan model's own DDPM schedule at a random step; the loss is BCE, on batches balanced
    between satisfied and violated pairs. --target value regresses instead (MSE) the window's
    continuous satisfaction value tanh(rho), rho the smooth robustness of its positions over
    the regions the dataset was labelled with (LTLDoG-R as its reference trains it; recorded
    in the checkpoint, and ltldog-r guides by it accordingly). Writes OUTPUT atomically (with
    the plan model's content hash, so `plan --method ltldog-r` refuses another plan model) and
    prints one JSON summary line; beside it <stem>.train.pt (for --resume; SIGTERM/SIGINT save
    it and exit 128+signal) and <stem>.metrics.jsonl; with --snapshot-every,
    <stem>.step-<step>.pt.
    """
    from doppler_cli.artifacts import check_not_input
    from doppler_cli.learn.data import load_closure, load_labelled_data
    from doppler_cli.learn.loop import check_snapshot_every
    from doppler_cli.learn.regressor_config import resolve_config
    from doppler_cli.learn.run import print_summary
    from doppler_cli.learn.settings import parse_overrides
    from doppler_cli.learn.train_regressor import dataset_regions, train
    from doppler_cli.models.checkpoint import load_diffusion

    config = resolve_config(preset, parse_overrides(RegressorTrainConfig, settings))
    check_threads(threads)
    check_snapshot_every(snapshot_every)
    check_not_input(output, [dataset, plan_path, closure_path])
    closure, closure_hash = load_closure(closure_path)
    data = load_labelled_data(dataset)
    loaded = load_diffusion(plan_path, env_id=data.base.env_id, obs_dim=data.base.obs_dim,
                            act_dim=data.base.act_dim)
    inputs = {"dataset_hash": data.base.content_hash, "closure_hash": closure_hash,
              "plan_hash": loaded.content_hash}
    regions = dataset_regions(dataset) if config.target == "value" else None
    summary = train(
        data, closure, loaded.model, config, output, plan_hash=loaded.content_hash,
        inputs=inputs, input_paths=[*data.base.paths, closure_path, plan_path],
        seed=state().resolve_seed(seed), device=device, resume=resume, force=force,
        argv=["doppler", *sys.argv[1:]], closure_path=closure_path, threads=threads,
        regions=regions, snapshot_every=snapshot_every,
    )
    print_summary(summary)
