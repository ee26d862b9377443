"""`doppler train-critic DATASET --diffusion RUN/diffusion.pt --closure CLOSURE -o RUN/critic.pt`:
train the option critic Q(s, φ, o) (Algorithm 1)."""

from __future__ import annotations

import sys

import click

from doppler_cli.commands._options import state
from doppler_cli.commands._training import (
    check_threads,
    checkpoint_options,
    device_options,
    parse_dims,
    parse_sizes,
    preset_option,
    schedule_options,
)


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
@preset_option("Size preset: tiny (tests, seconds), small (2-core CPU, ~15 min, bank "
               "targets), paper (reference scale, fresh targets, GPU).")
@click.option("--targets", type=click.Choice(["bank", "fresh"]), default=None,
              help="Target proposals: 'fresh' samples M options at every s_k of every batch "
                   "(the reference); 'bank' samples M options per state of a refreshed bank "
                   "(preset: tiny/small bank, paper fresh).")
@schedule_options(
    steps="Optimizer steps in total (preset: tiny 200, small 6000, paper 100000).",
    batch_size="Transitions per step over all processes (preset: 32 / 256 / 512).",
    lr="Adam learning rate (preset: 1e-3 / 3e-4 / 3e-4).")
@click.option("--n-targets", "n_targets", type=int, default=None,
              help="M, target options proposed at each s_k (preset: 4 / 16 / 16).")
@click.option("--gamma", type=float, default=None, help="Discount per step (default 0.997).")
@click.option("--tau", type=float, default=None,
              help="Polyak rate of the target networks (default 0.005).")
@click.option("--target-every", type=int, default=None,
              help="Update the target networks every N steps (default 2).")
@click.option("--noise-std", type=float, default=None,
              help="Target smoothing noise std in normalized units (default 0.02).")
@click.option("--noise-clip", type=float, default=None,
              help="Clip of the target smoothing noise (default 0.05).")
@click.option("--hidden", type=str, default=None,
              help="MLP hidden sizes, comma-separated (preset: 64,64 / 256,256 / 256,256).")
@click.option("--gnn-hidden", type=int, default=None,
              help="R-GCN width (default 32).")
@click.option("--gnn-layers", type=int, default=None,
              help="Applications of the shared R-GCN layer (default 8).")
@click.option("--option-actions/--no-option-actions", default=None,
              help="Also feed the option's actions to the critic (default: states only).")
@click.option("--option-dims", type=str, default=None,
              help="Comma-separated obs dims of the option's rows the critic sees, e.g. 0,1 "
                   "(PushT: the agent's path, not the imagined block); default: all, as the "
                   "stages train. The state input keeps every dim.")
@click.option("--shared-encoder/--separate-encoders", default=None,
              help="One R-GCN formula encoder for both value heads (default) or one each.")
@click.option("--bank-states", type=int, default=None,
              help="Window end states in the bank, over all processes (preset: 128 / 2048 / "
                   "65536).")
@click.option("--bank-chunks", type=int, default=None,
              help="The bank is filled and refreshed in this many chunks (preset: 4 / 16 / 64).")
@click.option("--bank-refresh", type=int, default=None,
              help="Replace one bank chunk with new states and samples every N steps; 0 never "
                   "(preset: 50 / 200 / 500).")
@click.option("--sample-batch", type=int, default=None,
              help="States per diffusion sampling call (memory vs speed; preset 64 / 256 / "
                   "1024).")
@click.option("--holdout", type=float, default=None,
              help="Fraction of episodes held out of training to measure sign agreement of Q "
                   "with Monte-Carlo outcomes (default 0.02).")
@click.option("--eval-pairs", type=int, default=None,
              help="Held-out (window, formula) pairs with a decided outcome to evaluate on; 0 "
                   "turns the evaluation off (preset: 256 / 2048 / 2048).")
@click.option("--task-reward-weight", type=float, default=None,
              help="w of the option reward r_LTL + w (R(s_k) - R(s_0)) on envs whose task is "
                   "the formula AND a manipulation goal (pusht: R = clip(coverage/0.95, 0, 1); "
                   "the formula true then stays open until R = 1). Default: the env's (pusht "
                   "0.5, others 0; >0 is refused on envs without a task reward).")
@click.option("--true-share", type=float, default=None,
              help="Where a task reward is on (pusht): the share of each batch's formulas set "
                   "to true, whose Q(s, true, o) alone steers the manipulation once the formula "
                   "is satisfied (default: drawn uniformly with the closure's other formulas).")
@click.option("--task-reward-phase", type=click.Choice(["always", "satisfied"]), default=None,
              help="Under which formulas the push's progress is rewarded: always (r_LTL + w "
                   "ΔR for every formula) or satisfied (w ΔR under true only: visit the "
                   "regions, then push; the push's value still reaches every formula through "
                   "the bootstrap on true). Default: always.")
@checkpoint_options(
    checkpoint_every="Save the training state every N steps (preset: 100 / 1000 / 5000).",
    log_every="Write a metrics record every N steps (default 10 / 100 / 100).")
@click.option("--preview", is_flag=True,
              help="Also write <stem>.preview.png: max Q over the scene for a formula and its "
                   "progressions.")
@click.option("--preview-formula", type=str, default=None,
              help="The formula of the preview (default: the deepest training task).")
@device_options(threads="CPU threads per process (default: torch's; 1 each under torchrun on "
                        "CPU). The critic's ops are small: 1 is often the fastest.")
def train_critic_command(
    dataset: str, diffusion_path: str, closure_path: str, output: str, preset: str,
    targets: str | None, steps: int | None, batch_size: int | None, lr: float | None,
    n_targets: int | None, gamma: float | None, tau: float | None, target_every: int | None,
    noise_std: float | None, noise_clip: float | None, hidden: str | None,
    gnn_hidden: int | None, gnn_layers: int | None, option_actions: bool | None,
    option_dims: str | None, shared_encoder: bool | None,
    bank_states: int | None, bank_chunks: int | None, bank_refresh: int | None,
    sample_batch: int | None, holdout: float | None, eval_pairs: int | None,
    task_reward_weight: float | None, true_share: float | None,
    task_reward_phase: str | None, checkpoint_every: int | None,
    log_every: int | None,
    resume: bool, preview: bool,
    preview_formula: str | None, device: str, threads: int | None, force: bool,
    seed: int | None,
) -> None:
    """Train the option critic Q(s, φ, o) of DOPPLER (Algorithm 1) offline on DATASET.

    Transitions are k-step windows of the (labelled) DATASET paired with formulas of the
    CLOSURE; rewards, dones and the progressed formulas come from the closure's table (an
    option is charged with the labels of the states it reaches, rows 1..k). Targets: the best
    of M options proposed at s_k by the DIFFUSION model under the target Q1, with clipped
    noise, clipped double-Q. Writes OUTPUT atomically and prints one JSON summary line; beside
    it <stem>.train.pt (for --resume; SIGTERM/SIGINT save it and exit 128+signal),
    <stem>.metrics.jsonl and with --preview <stem>.preview.png. Under `torchrun
    --nproc_per_node N` the processes train one critic with DDP; rank 0 writes.
    """
    from doppler_cli.artifacts import check_not_input
    from doppler_cli.learn.run import print_summary
    from doppler_cli.learn.train_critic import (
        load_closure,
        load_critic_data,
        resolve_config,
        train,
    )
    from doppler_cli.models.checkpoint import load_diffusion

    config = resolve_config(preset, {
        "targets": targets, "steps": steps, "batch_size": batch_size, "lr": lr,
        "n_targets": n_targets, "gamma": gamma, "tau": tau, "target_every": target_every,
        "noise_std": noise_std, "noise_clip": noise_clip,
        "hidden": parse_sizes(hidden, "--hidden", "256,256"),
        "gnn_hidden": gnn_hidden, "gnn_layers": gnn_layers, "option_actions": option_actions,
        "option_dims": parse_dims(option_dims, "--option-dims", "0,1"),
        "shared_encoder": shared_encoder,
        "bank_states": bank_states, "bank_chunks": bank_chunks, "bank_refresh": bank_refresh,
        "sample_batch": sample_batch, "holdout": holdout, "eval_pairs": eval_pairs,
        "task_reward_weight": task_reward_weight, "true_share": true_share,
        "task_reward_phase": task_reward_phase,
        "checkpoint_every": checkpoint_every,
        "log_every": log_every,
    })
    check_threads(threads)
    check_not_input(output, [dataset, diffusion_path, closure_path])
    closure, closure_hash = load_closure(closure_path)
    data = load_critic_data(dataset)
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
    )
    if summary is not None:
        print_summary(summary)
