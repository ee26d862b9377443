"""`doppler train-diffusion DATASET -o RUN/diffusion.pt`: train the option diffusion model."""

from __future__ import annotations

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
from doppler_cli.errors import InputError


@click.command("train-diffusion")
@click.argument("dataset", type=click.Path(dir_okay=True, allow_dash=False))
@click.option("-o", "--output", required=True, type=click.Path(dir_okay=False),
              help="Checkpoint to write (e.g. RUN/diffusion.pt); state, metrics and preview "
                   "go beside it.")
@preset_option("Size preset: tiny (tests, seconds), small (2-core CPU, ~15 min), paper "
               "(reference scale, GPU).")
@click.option("--horizon", type=int, default=None,
              help="Window length k+1 in steps (preset: tiny 8, small/paper 32).")
@schedule_options(
    steps="Optimizer steps in total (preset: tiny 200, small 10000, paper 125000).",
    batch_size="Windows per step over all processes (preset: 32 / 256 / 512).",
    lr="Adam learning rate (preset: 1e-3 / 2e-3 / 2e-4).")
@click.option("--dim", type=int, default=None,
              help="U-Net base width, a multiple of 8 (preset: 8 / 16 / 32).")
@click.option("--mults", type=str, default=None,
              help="U-Net width multipliers per level, comma-separated (preset: 1,2 / 1,2,4 / "
                   "1,4,8).")
@click.option("--n-diffusion-steps", type=int, default=None,
              help="Diffusion steps T (preset: 8 / 16 / 16).")
@click.option("--kernel-size", type=int, default=None, help="Temporal conv kernel (default 5).")
@click.option("--ema-decay", type=float, default=None,
              help="EMA decay per step (preset: 0.99 / 0.999 / 0.9995).")
@click.option("--inpaint", type=click.Choice(["obs", "position"]), default=None,
              help="What of the start state is inpainted: the full obs (default) or only "
                   "its position.")
@click.option("--cross-episodes", is_flag=True,
              help="Let windows span the cuts between episodes that continue each other "
                   "(a chaining collector, e.g. Maze2d's, or a D4RL maze2d import; checked "
                   "physically, never across shard parts): for long-horizon plan models "
                   "(--horizon 256+) whose windows outgrow the episodes.")
@checkpoint_options(
    checkpoint_every="Save the training state every N steps (preset: 100 / 1000 / 5000).",
    log_every="Write a metrics record every N steps (preset: 10 / 100 / 100).")
@click.option("--preview", type=int, default=0, show_default=True,
              help="Also write a PNG of N sampled options from random dataset starts (beside "
                   "N dataset windows) over the scene.")
@device_options(threads="CPU threads per process (default: torch's; 1 each under torchrun on "
                        "CPU).")
def train_diffusion_command(
    dataset: str, output: str, preset: str, horizon: int | None, steps: int | None,
    batch_size: int | None, lr: float | None, dim: int | None, mults: str | None,
    n_diffusion_steps: int | None, kernel_size: int | None, ema_decay: float | None,
    inpaint: str | None, cross_episodes: bool, checkpoint_every: int | None,
    log_every: int | None, resume: bool,
    preview: int, device: str, threads: int | None, force: bool, seed: int | None,
) -> None:
    """Train the option diffusion model (temporal U-Net, cosine DDPM with x0 prediction,
    start-state inpainting, EMA) on k-step windows of DATASET.

    DATASET is a dataset (.zarr, .zarr.zip, .h5) or a directory of part-IIII-of-NNNN shard
    datasets. Writes OUTPUT atomically and prints one JSON summary line on stdout; beside
    OUTPUT it keeps <stem>.train.pt (the state --resume continues from; SIGTERM/SIGINT save
    it and exit 128+signal), <stem>.metrics.jsonl and, with --preview, <stem>.preview.png.
    Under `torchrun --nproc_per_node N` the processes train one model with DDP; rank 0 writes.
    """
    from doppler_cli.learn.run import print_summary
    from doppler_cli.learn.train_diffusion import load_training_data, resolve_config, train

    if preview < 0:
        raise InputError(f"--preview must be >= 0, got {preview}")
    check_threads(threads)
    config = resolve_config(preset, {
        "horizon": horizon, "steps": steps, "batch_size": batch_size, "lr": lr, "dim": dim,
        "dim_mults": parse_sizes(mults, "--mults", "1,2,4"), "n_diffusion_steps": n_diffusion_steps,
        "kernel_size": kernel_size, "ema_decay": ema_decay, "inpaint": inpaint,
        "cross_episodes": True if cross_episodes else None,
        "checkpoint_every": checkpoint_every, "log_every": log_every,
    })
    from doppler_cli.artifacts import check_not_input

    check_not_input(output, [dataset])
    data = load_training_data(dataset)
    summary = train(data, config, output, seed=state().resolve_seed(seed), device=device,
                    resume=resume, force=force, preview=preview, threads=threads)
    if summary is not None:
        print_summary(summary)
