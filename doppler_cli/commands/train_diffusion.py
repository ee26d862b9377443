"""`doppler train-diffusion DATASET -o RUN/diffusion.pt`: train the option diffusion model."""

from __future__ import annotations

import click

from doppler_cli.commands._options import force_option, seed_option, state
from doppler_cli.errors import InputError


def _parse_mults(value: str | None) -> tuple[int, ...] | None:
    if value is None:
        return None
    try:
        mults = tuple(int(v) for v in value.replace(" ", "").split(",") if v)
    except ValueError:
        raise InputError(f"--mults: expected integers like 1,2,4, got '{value}'") from None
    if not mults or any(m < 1 for m in mults):
        raise InputError(f"--mults: expected positive integers like 1,2,4, got '{value}'")
    return mults


@click.command("train-diffusion")
@click.argument("dataset", type=click.Path(dir_okay=True, allow_dash=False))
@click.option("-o", "--output", required=True, type=click.Path(dir_okay=False),
              help="Checkpoint to write (e.g. RUN/diffusion.pt); state, metrics and preview "
                   "go beside it.")
@click.option("--preset", type=click.Choice(["tiny", "small", "paper"]), default="small",
              show_default=True,
              help="Size preset: tiny (tests, seconds), small (2-core CPU, ~15 min), paper "
                   "(reference scale, GPU).")
@click.option("--horizon", type=int, default=None,
              help="Window length k+1 in steps (preset: tiny 8, small/paper 32).")
@click.option("--steps", type=int, default=None,
              help="Optimizer steps in total (preset: tiny 200, small 10000, paper 125000).")
@click.option("--batch-size", type=int, default=None,
              help="Windows per step over all processes (preset: 32 / 256 / 512).")
@click.option("--lr", type=float, default=None, help="Adam learning rate (preset: 1e-3 / 2e-3 / "
              "2e-4).")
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
@click.option("--checkpoint-every", type=int, default=None,
              help="Save the training state every N steps (preset: 100 / 1000 / 5000).")
@click.option("--log-every", type=int, default=None,
              help="Write a metrics record every N steps (preset: 10 / 100 / 100).")
@click.option("--resume", is_flag=True,
              help="Continue from the training state beside the output (starts fresh when "
                   "there is none); --steps may be raised to train longer.")
@click.option("--preview", type=int, default=0, show_default=True,
              help="Also write a PNG of N sampled options from random dataset starts (beside "
                   "N dataset windows) over the scene.")
@click.option("--device", type=click.Choice(["cpu", "cuda", "auto"]), default="auto",
              show_default=True, help="Where to train (auto: cuda when available).")
@click.option("--threads", type=int, default=None,
              help="CPU threads per process (default: torch's; 1 each under torchrun on CPU).")
@force_option
@seed_option
def train_diffusion_command(
    dataset: str, output: str, preset: str, horizon: int | None, steps: int | None,
    batch_size: int | None, lr: float | None, dim: int | None, mults: str | None,
    n_diffusion_steps: int | None, kernel_size: int | None, ema_decay: float | None,
    inpaint: str | None, checkpoint_every: int | None, log_every: int | None, resume: bool,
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
    from doppler_cli.learn.train_diffusion import (
        load_training_data,
        print_summary,
        resolve_config,
        train,
    )

    if preview < 0:
        raise InputError(f"--preview must be >= 0, got {preview}")
    if threads is not None and threads < 1:
        raise InputError(f"--threads must be >= 1, got {threads}")
    config = resolve_config(preset, {
        "horizon": horizon, "steps": steps, "batch_size": batch_size, "lr": lr, "dim": dim,
        "dim_mults": _parse_mults(mults), "n_diffusion_steps": n_diffusion_steps,
        "kernel_size": kernel_size, "ema_decay": ema_decay, "inpaint": inpaint,
        "checkpoint_every": checkpoint_every, "log_every": log_every,
    })
    from doppler_cli.artifacts import check_not_input

    check_not_input(output, [dataset])
    data = load_training_data(dataset)
    summary = train(data, config, output, seed=state().resolve_seed(seed), device=device,
                    resume=resume, force=force, preview=preview, threads=threads)
    if summary is not None:
        print_summary(summary)
