"""`doppler train-diffusion DATASET -o RUN/diffusion.pt`: train the option diffusion model."""

from __future__ import annotations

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
from doppler_cli.errors import InputError
from doppler_cli.learn.diffusion_config import PRESETS, TrainConfig


@click.command("train-diffusion")
@click.argument("dataset", type=click.Path(dir_okay=True, allow_dash=False))
@click.option("-o", "--output", required=True, type=click.Path(dir_okay=False),
              help="Checkpoint to write (e.g. RUN/diffusion.pt); state, metrics and preview "
                   "go beside it.")
@preset_option("Size preset: tiny (tests, seconds), small (sized for a 2-core CPU), paper "
               "(reference scale, GPU).")
@settings_options(TrainConfig, PRESETS)
@resume_option
@snapshot_option
@click.option("--preview", type=int, default=0, show_default=True,
              help="Also write a PNG of N sampled options from random dataset starts (beside "
                   "N dataset windows) over the scene.")
@device_options(threads="CPU threads per process (default: torch's; 1 each under torchrun on "
                        "CPU).")
def train_diffusion_command(
    dataset: str, output: str, preset: str, resume: bool, snapshot_every: int | None,
    preview: int, device: str, threads: int | None, force: bool, seed: int | None,
    **settings: Any,
) -> None:
    """Train the option diffusion model (temporal U-Net, cosine DDPM with x0 prediction,
    start-state inpainting, EMA) on k-step windows of DATASET.

    DATASET is a dataset (.zarr, .zarr.zip, .h5) or a directory of part-IIII-of-NNNN shard
    datasets. Writes OUTPUT atomically and prints one JSON summary line on stdout; beside
    OUTPUT it keeps <stem>.train.pt (the state --resume continues from; SIGTERM/SIGINT save
    it and exit 128+signal), <stem>.metrics.jsonl, with --preview <stem>.preview.png and with
    --snapshot-every <stem>.step-<step>.pt.
    Under `torchrun --nproc_per_node N` the processes train one model with DDP; rank 0 writes.
    """
    from doppler_cli.artifacts import check_not_input
    from doppler_cli.learn.data import load_training_data
    from doppler_cli.learn.diffusion_config import resolve_config
    from doppler_cli.learn.loop import check_snapshot_every
    from doppler_cli.learn.run import print_summary
    from doppler_cli.learn.settings import parse_overrides
    from doppler_cli.learn.train_diffusion import train

    if preview < 0:
        raise InputError(f"--preview must be >= 0, got {preview}")
    check_threads(threads)
    check_snapshot_every(snapshot_every)
    config = resolve_config(preset, parse_overrides(TrainConfig, settings))
    check_not_input(output, [dataset])
    data = load_training_data(dataset)
    summary = train(data, config, output, seed=state().resolve_seed(seed), device=device,
                    resume=resume, force=force, preview=preview, threads=threads,
                    snapshot_every=snapshot_every)
    if summary is not None:
        print_summary(summary)
