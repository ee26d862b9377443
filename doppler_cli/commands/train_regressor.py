"""`doppler train-regressor DATASET --plan RUN/plan.pt --closure CLOSURE -o RUN/regressor.pt`:
train LTLDoG-R's satisfaction regressor on noisy long-horizon trajectories."""

from __future__ import annotations

import sys

import click

from doppler_cli.commands._options import state
from doppler_cli.commands._training import (
    check_threads,
    checkpoint_options,
    device_options,
    parse_sizes,
    preset_option,
    schedule_options,
)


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
@schedule_options(
    steps="Optimizer steps in total (preset: tiny 200, small 3000, paper 125000).",
    batch_size="(window, formula) pairs per step (preset: 32 / 128 / 512).",
    lr="Adam learning rate (preset: 1e-3 / 1e-3 / 2e-4).")
@click.option("--dim", type=int, default=None,
              help="Base width of the temporal encoder, a multiple of 8 (preset: 8 / 8 / 32).")
@click.option("--dim-mults", type=str, default=None,
              help="Width multiplier per down-sampling level, comma-separated (preset: 1,2 / "
                   "1,2,4,8 / 1,2,4,8).")
@click.option("--hidden", type=int, default=None,
              help="Width of the MLP head (preset: 64 / 256 / 512).")
@click.option("--candidates", type=int, default=None,
              help="Candidate pairs drawn per batch pair, from which the balanced batch is "
                   "picked (default 4).")
@click.option("--balance/--no-balance", default=None,
              help="Half satisfied, half violated pairs in every batch (default), or the "
                   "pairs as drawn.")
@click.option("--holdout", type=float, default=None,
              help="Fraction of episodes held out for the accuracy metrics (default 0.05).")
@click.option("--eval-pairs", type=int, default=None,
              help="Balanced held-out pairs to measure accuracy on; 0 turns it off (preset: "
                   "256 / 1024 / 2048).")
@checkpoint_options(
    checkpoint_every="Save the training state every N steps (preset: 100 / 500 / 5000).",
    log_every="Write a metrics record every N steps (preset: 10 / 100 / 100).")
@device_options(threads="CPU threads (default: torch's).")
def train_regressor_command(
    dataset: str, plan_path: str, closure_path: str, output: str, preset: str,
    steps: int | None, batch_size: int | None, lr: float | None, dim: int | None,
    dim_mults: str | None, hidden: int | None, candidates: int | None, balance: bool | None,
    holdout: float | None, eval_pairs: int | None, checkpoint_every: int | None,
    log_every: int | None, resume: bool, device: str, threads: int | None, force: bool,
    seed: int | None,
) -> None:
    """Train LTLDoG-R's satisfaction regressor R(x_t, t, φ) on DATASET for the PLAN model.

    Pairs are windows of the plan model's horizon from the (labelled) DATASET and formulas of
    the CLOSURE; the label is the exact finite-trace verdict of φ on the window's labels
    (rows 1..H-1, judged with LTLf semantics when still open). The window is noised with the
    plan model's own DDPM schedule at a random step; the loss is BCE, on batches balanced
    between satisfied and violated pairs. Writes OUTPUT atomically (with the plan model's
    content hash, so `plan --method ltldog-r` refuses another plan model) and prints one JSON
    summary line; beside it <stem>.train.pt (for --resume; SIGTERM/SIGINT save it and exit
    128+signal) and <stem>.metrics.jsonl.
    """
    from doppler_cli.artifacts import check_not_input
    from doppler_cli.learn.run import print_summary
    from doppler_cli.learn.train_critic import load_closure, load_critic_data
    from doppler_cli.learn.train_regressor import resolve_config, train
    from doppler_cli.models.checkpoint import load_diffusion

    config = resolve_config(preset, {
        "steps": steps, "batch_size": batch_size, "lr": lr, "dim": dim,
        "dim_mults": parse_sizes(dim_mults, "--dim-mults", "1,2,4,8"), "hidden": hidden,
        "candidates": candidates,
        "balance": balance, "holdout": holdout, "eval_pairs": eval_pairs,
        "checkpoint_every": checkpoint_every, "log_every": log_every,
    })
    check_threads(threads)
    check_not_input(output, [dataset, plan_path, closure_path])
    closure, closure_hash = load_closure(closure_path)
    data = load_critic_data(dataset)
    loaded = load_diffusion(plan_path, env_id=data.base.env_id, obs_dim=data.base.obs_dim,
                            act_dim=data.base.act_dim)
    inputs = {"dataset_hash": data.base.content_hash, "closure_hash": closure_hash,
              "plan_hash": loaded.content_hash}
    summary = train(
        data, closure, loaded.model, config, output, plan_hash=loaded.content_hash,
        inputs=inputs, input_paths=[*data.base.paths, closure_path, plan_path],
        seed=state().resolve_seed(seed), device=device, resume=resume, force=force,
        argv=["doppler", *sys.argv[1:]], closure_path=closure_path, threads=threads,
    )
    print_summary(summary)
