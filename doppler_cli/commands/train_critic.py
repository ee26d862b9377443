"""`doppler train-critic DATASET --diffusion RUN/diffusion.pt --closure CLOSURE -o RUN/critic.pt`:
train the option critic Q(s, φ, o) (Algorithm 1)."""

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
from doppler_cli.learn.critic_config import PRESETS, CriticTrainConfig


@click.command("train-critic")
@click.argument("dataset", type=click.Path(dir_okay=True, allow_dash=False))
@click.option("--diffusion", "diffusion_path", required=True, type=click.Path(dir_okay=False),
              help="The option diffusion checkpoint (train-diffusion's output) that proposes "
                   "target options; its horizon sets k and its normalizer the critic's units.")
@click.option("--closure", "closure_path", required=True, type=click.Path(dir_okay=False),
              help="The training closure JSON (`doppler closure TRAIN_TASKS --env ENV`); its "
                   "propositions must be the dataset's label columns.")
@click.option("-o", "--output", required=True, type=click.Path(dir_okay=False),
              help="Critic checkpoint to write (e.g. RUN/critic.pt); state, metrics and "
                   "preview go beside it.")
@preset_option("Size preset: tiny (tests, seconds), small (sized for a 2-core CPU, bank "
               "targets), paper (reference scale, fresh targets, GPU).")
@settings_options(CriticTrainConfig, PRESETS)
@resume_option
@snapshot_option
@click.option("--preview", is_flag=True,
              help="Also write <stem>.preview.png: max Q over the scene for a formula and its "
                   "progressions.")
@click.option("--preview-formula", type=str, default=None,
              help="The formula of the preview (default: the deepest training task).")
@device_options(threads="CPU threads per process (default: torch's; 1 each under torchrun on "
                        "CPU). The critic's ops are small: 1 is often the fastest.")
def train_critic_command(
    dataset: str, diffusion_path: str, closure_path: str, output: str, preset: str,
    resume: bool, snapshot_every: int | None, preview: bool, preview_formula: str | None,
    device: str, threads: int | None, force: bool, seed: int | None, **settings: Any,
) -> None:
    """Train the option critic Q(s, φ, o) of DOPPLER (Algorithm 1) offline on DATASET.

    Transitions are k-step windows of the (labelled) DATASET paired with formulas of the
    CLOSURE; rewards, dones and the progressed formulas come from the closure's table (an
    option is charged with the labels of the states it reaches, rows 1..k). Targets: the best
    of M options proposed at s_k by the DIFFUSION model under the target Q1, with clipped
    noise, clipped double-Q. Writes OUTPUT atomically and prints one JSON summary line; beside
    it <stem>.train.pt (for --resume; SIGTERM/SIGINT save it and exit 128+signal),
    <stem>.metrics.jsonl, with --preview <stem>.preview.png and with --snapshot-every
    <stem>.step-<step>.pt. Under `torchrun
    --nproc_per_node N` the processes train one critic with DDP; rank 0 writes.
    """
    from doppler_cli.artifacts import check_not_input
    from doppler_cli.learn.critic_config import resolve_config
    from doppler_cli.learn.data import load_closure, load_labelled_data
    from doppler_cli.learn.loop import check_snapshot_every
    from doppler_cli.learn.run import print_summary
    from doppler_cli.learn.settings import parse_overrides
    from doppler_cli.learn.train_critic import train
    from doppler_cli.models.checkpoint import load_diffusion

    config = resolve_config(preset, parse_overrides(CriticTrainConfig, settings))
    check_threads(threads)
    check_snapshot_every(snapshot_every)
    check_not_input(output, [dataset, diffusion_path, closure_path])
    closure, closure_hash = load_closure(closure_path)
    data = load_labelled_data(dataset)
    loaded = load_diffusion(diffusion_path, env_id=data.base.env_id, obs_dim=data.base.obs_dim,
                            act_dim=data.base.act_dim)
    inputs = {"dataset_hash": data.base.content_hash, "closure_hash": closure_hash,
              "diffusion_hash": loaded.content_hash}
    summary = train(
        data, closure, config, output, diffusion=loaded.model, inputs=inputs,
        input_paths=[*data.base.paths, closure_path, diffusion_path],
        seed=state().resolve_seed(seed), device=device, resume=resume, force=force,
        preview=preview, preview_formula=preview_formula,
        argv=["doppler", *sys.argv[1:]], closure_path=closure_path, threads=threads,
        snapshot_every=snapshot_every,
    )
    if summary is not None:
        print_summary(summary)
