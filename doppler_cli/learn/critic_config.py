"""train-critic's settings: the config dataclass (each setting declared once, with its flag
and help: ``learn.settings``) and the presets, next to it.

Torch-free, so the command's options are built without importing the trainer.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from doppler_cli.errors import InputError

from .schedules import check_lr_schedule, lr_schedule_setting
from .settings import check_holdout, check_lr, resolve, setting

if TYPE_CHECKING:
    from doppler_cli.models.critic import CriticConfig

__all__ = ["PRESETS", "TARGET_MODES", "TASK_PHASES", "CriticTrainConfig", "resolve_config"]

TARGET_MODES = ("bank", "fresh")
# Under which formulas the task's progress is rewarded (learn.transitions).
TASK_PHASES = ("always", "satisfied")


@dataclass(frozen=True)
class CriticTrainConfig:
    """A preset with its overrides applied."""

    batch_size: int = setting("Transitions per step over all processes.", minimum=1)
    lr: float = setting("Adam learning rate.", kind="float")
    steps: int = setting("Optimizer steps in total.", minimum=1)
    n_targets: int = setting("M, target options proposed at each s_k.", minimum=1)
    targets: str = setting("Target proposals: 'fresh' samples M options at every s_k of every "
                           "batch (the reference); 'bank' samples M options per state of a "
                           "refreshed bank.", kind="choice", choices=TARGET_MODES)
    bank_states: int = setting("Window end states in the bank, over all processes.",
                               minimum=1)
    bank_chunks: int = setting("The bank is filled and refreshed in this many chunks.",
                               minimum=1)
    bank_refresh: int = setting("Replace one bank chunk with new states and samples every N "
                                "steps; 0 never.", minimum=0)
    checkpoint_every: int = setting("Save the training state every N steps.", minimum=1)
    log_every: int = setting("Write a metrics record every N steps.", minimum=1)
    lr_schedule: str = lr_schedule_setting()
    gamma: float = setting("Discount per step.", kind="float", default=0.997)
    tau: float = setting("Polyak rate of the target networks.", kind="float", default=0.005)
    target_every: int = setting("Update the target networks every N steps.", default=2,
                                minimum=1)
    noise_std: float = setting("Target smoothing noise std in normalized units.",
                               kind="float", default=0.02)
    noise_clip: float = setting("Clip of the target smoothing noise.", kind="float",
                                default=0.05)
    hidden: tuple[int, ...] = setting("MLP hidden sizes, comma-separated.", kind="sizes",
                                      default=(256, 256), example="256,256")
    gnn_hidden: int = setting("R-GCN width.", default=32, minimum=1)
    gnn_layers: int = setting("Applications of the shared R-GCN layer.", default=8, minimum=1)
    option_actions: bool = setting("Also feed the option's actions to the critic (default: "
                                   "states only).", kind="switch", default=False)
    shared_encoder: bool = setting("One R-GCN formula encoder for both value heads or one "
                                   "each.", kind="switch", off="--separate-encoders",
                                   default=True)
    # The obs dims of the option rows the critic sees (None: all; PushT's agent path: (0, 1)).
    option_dims: tuple[int, ...] | None = setting(
        "Comma-separated obs dims of the option's rows the critic sees, e.g. 0,1 (PushT: the "
        "agent's path, not the imagined block); default: all, as the stages train. The state "
        "input keeps every dim.", kind="dims", default=None, example="0,1")
    holdout: float = setting("Fraction of episodes held out of training to measure sign "
                             "agreement of Q with Monte-Carlo outcomes.", kind="float",
                             default=0.02)
    eval_pairs: int = setting("Held-out (window, formula) pairs with a decided outcome to "
                              "evaluate on; 0 turns the evaluation off.", default=2048,
                              minimum=0)
    sample_batch: int = setting("States per diffusion sampling call (memory vs speed).",
                                default=256, minimum=1)
    # w of the combined reward r_LTL + w (R(s_k) - R(s_0)) for envs with a task reward
    # (learn.transitions; PushT). None = the env's default (0 without a task reward), filled
    # in by train() so checkpoints record the value used.
    task_reward_weight: float | None = setting(
        "w of the option reward r_LTL + w (R(s_k) - R(s_0)) on envs whose task is the formula "
        "AND a manipulation goal (pusht: R = clip(coverage/0.95, 0, 1); the formula true then "
        "stays open until R = 1). Default: the env's (pusht 0.5, others 0; >0 is refused on "
        "envs without a task reward).", kind="float", default=None)
    # Share of each batch's formulas set to φ = true where the task reward is on (None: drawn
    # uniformly with the others, 1 of |pool|). The push after φ is satisfied runs on
    # Q(s, true, o) alone, and every satisfied formula bootstraps on it.
    true_share: float | None = setting(
        "Where a task reward is on (pusht): the share of each batch's formulas set to true, "
        "whose Q(s, true, o) alone steers the manipulation once the formula is satisfied "
        "(default: drawn uniformly with the closure's other formulas).", kind="float",
        default=None)
    # Under which formulas the push's progress is rewarded: "always" (r_LTL + w ΔR for every
    # φ) or "satisfied" (w ΔR under φ = true only: visit the regions, then push).
    task_reward_phase: str = setting(
        "Under which formulas the push's progress is rewarded: always (r_LTL + w ΔR for every "
        "formula) or satisfied (w ΔR under true only: visit the regions, then push; the push's "
        "value still reaches every formula through the bootstrap on true).", kind="choice",
        choices=TASK_PHASES, default="always")

    # Algorithm 1's target clipped to the returns the reward allows (learn.critic_targets
    # target_bound): [-1, 1], or [-(1 + w), 1 + w] with a task reward of weight w.
    clip_target: bool = setting(
        "Clip the Bellman target r + γ^k (1 - done) min(Q1', Q2') to the range of returns the "
        "reward allows: [-1, 1] for the LTL reward (±1 once, when the formula resolves); "
        "[-(1 + w), 1 + w] where a task reward of weight w (--task-reward-weight) is added. "
        "Default: unclipped, as Algorithm 1.", kind="flag", default=False)
    # The labels of the option's imagined rows as critic input (models.critic label_features),
    # by the dataset's labeller (its env spec's regions, checked against data/labels).
    option_labels: bool = setting(
        "Append the labels of the option's rows 1..k to the critic's option input: per "
        "proposition the fraction of the k steps where it holds, how early it first holds "
        "and whether it holds at the last step, by the dataset's labelling function (its env "
        "spec's regions, which must reproduce data/labels). Recorded in the critic, so the "
        "planner computes the same features for its candidates. Default: off (the option's "
        "rows only).", kind="flag", default=False)
    # Q = r_Ψ + (1 − end) H: the option's LTL reward computed from φ and its labels, not
    # learned (models.critic, "Known reward"); needs option_labels.
    known_reward: bool = setting(
        "Compute the option's LTL reward instead of learning it: Q(s, φ, o) = r(φ, labels of "
        "o) + (1 - end) H(s, φ, o), with r the paper's discounted option reward along φ's "
        "progression over the option's labels, end 1 where that progression ends the episode "
        "(false; true without a task reward) and H the network. The loss and the targets are "
        "Algorithm 1's. Needs --option-labels (the labeller) and every obs dim of the option "
        "(no --option-dims). Recorded in the critic, so the planner scores its candidates the "
        "same way. Default: off (Q is the network's output).", kind="flag", default=False)
    # H also reads φ_k's embedding, φ progressed along the option (models.critic, "The formula
    # the option leaves"); needs known_reward, whose progression gives φ_k.
    next_formula: bool = setting(
        "With --known-reward, give H the formula the option leaves as well: the embedding of "
        "φ_k, φ progressed along the labels of the option's rows 1..k, through its own "
        "first-layer weights (what follows an option is the value of s_k under φ_k). The loss "
        "and the targets are Algorithm 1's. Recorded in the critic, so the planner progresses "
        "each candidate's formula the same way. Default: off (H reads φ only).", kind="flag",
        default=False)

    def to_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        d["hidden"] = list(self.hidden)
        if self.option_dims is None:
            del d["option_dims"]  # training states from before the field resume as they were
        else:
            d["option_dims"] = list(self.option_dims)
        if self.lr_schedule == "constant":
            del d["lr_schedule"]  # absent by default: configs of earlier runs stay
        if not self.clip_target:
            del d["clip_target"]  # absent by default: configs of earlier runs stay
        if not self.option_labels:
            del d["option_labels"]  # absent by default: configs of earlier runs stay
        if not self.known_reward:
            del d["known_reward"]  # absent by default: configs of earlier runs stay
        if not self.next_formula:
            del d["next_formula"]  # absent by default: configs of earlier runs stay
        return d

    def critic_config(self, obs_dim: int, act_dim: int, horizon: int,
                      propositions: Sequence[str],
                      regions: Mapping[str, Any] | None = None, *,
                      true_terminal: bool = True) -> CriticConfig:
        """The critic's config; ``regions`` (a region spec dict) is the labeller of
        ``option_labels``, required with it and ignored without; ``true_terminal``: whether
        ``true`` ends an episode (False where a task reward goes on after it), for
        ``known_reward``."""
        from doppler_cli.models.critic import CriticConfig

        if self.option_labels and regions is None:
            raise ValueError("option_labels needs the labeller's regions")
        known = ({"gamma": self.gamma, "true_terminal": bool(true_terminal)}
                 if self.known_reward else None)
        return CriticConfig(obs_dim=obs_dim, act_dim=act_dim, horizon=horizon,
                            propositions=tuple(propositions), hidden=self.hidden,
                            gnn_hidden=self.gnn_hidden, gnn_layers=self.gnn_layers,
                            option_actions=self.option_actions,
                            shared_encoder=self.shared_encoder, option_dims=self.option_dims,
                            option_labels=dict(regions) if self.option_labels and regions
                            is not None else None, known_reward=known,
                            next_formula=self.next_formula)


PRESETS: dict[str, dict[str, Any]] = {
    # Seconds, for tests: a small MLP, 4 proposals, a 128-state bank.
    "tiny": dict(batch_size=32, lr=1e-3, steps=200, n_targets=4, targets="bank",
                 bank_states=128, bank_chunks=4, bank_refresh=50, checkpoint_every=100,
                 log_every=10, hidden=(64, 64), eval_pairs=256, sample_batch=64),
    # The 2-core CPU default: the reference net and M = 16, a bank of 2048 window end states
    # swept by a 128-state chunk every 200 steps, so the run samples a small fraction of the
    # diffusion options that fresh targets (256 x 16 per step) would need.
    "small": dict(batch_size=256, lr=3e-4, steps=6000, n_targets=16, targets="bank",
                  bank_states=2048, bank_chunks=16, bank_refresh=200, checkpoint_every=1000,
                  log_every=100),
    # The reference scale (fresh proposals for every transition, as DOPPLER's code does);
    # for a GPU or a cluster.
    "paper": dict(batch_size=512, lr=3e-4, steps=100_000, n_targets=16, targets="fresh",
                  bank_states=65_536, bank_chunks=64, bank_refresh=500, checkpoint_every=5000,
                  log_every=100, sample_batch=1024),
}


def resolve_config(preset: str, overrides: Mapping[str, Any] | None = None
                   ) -> CriticTrainConfig:
    """The preset's values with the non-None ``overrides`` applied; InputError when invalid."""
    cfg: CriticTrainConfig = resolve(CriticTrainConfig, PRESETS, preset, overrides,
                                     "critic training")
    if cfg.option_dims is not None and (not cfg.option_dims or min(cfg.option_dims) < 0
                                        or len(set(cfg.option_dims)) != len(cfg.option_dims)):
        raise InputError(f"--option-dims must be distinct obs dims >= 0, got "
                         f"'{','.join(map(str, cfg.option_dims))}'")
    if cfg.targets not in TARGET_MODES:
        raise InputError(f"--targets must be one of {', '.join(TARGET_MODES)}, got "
                         f"'{cfg.targets}'")
    check_lr(cfg.lr)
    check_lr_schedule(cfg.lr_schedule)
    if not 0.0 < cfg.gamma <= 1.0:
        raise InputError(f"--gamma must be in (0, 1], got {cfg.gamma}")
    if not 0.0 < cfg.tau <= 1.0:
        raise InputError(f"--tau must be in (0, 1], got {cfg.tau}")
    if cfg.noise_std < 0 or cfg.noise_clip < 0:
        raise InputError("--noise-std and --noise-clip must be >= 0")
    check_holdout(cfg.holdout)
    if any(h < 1 for h in cfg.hidden):
        raise InputError(f"--hidden sizes must be positive, got {list(cfg.hidden)}")
    if cfg.task_reward_weight is not None and not (
            math.isfinite(cfg.task_reward_weight) and cfg.task_reward_weight >= 0):
        raise InputError(f"--task-reward-weight must be a number >= 0, got "
                         f"{cfg.task_reward_weight}")
    if cfg.true_share is not None and not 0.0 <= cfg.true_share <= 1.0:
        raise InputError(f"--true-share must be in [0, 1], got {cfg.true_share}")
    if cfg.task_reward_phase not in TASK_PHASES:
        raise InputError(f"--task-reward-phase must be one of {', '.join(TASK_PHASES)}, got "
                         f"'{cfg.task_reward_phase}'")
    if cfg.bank_states % cfg.bank_chunks:
        raise InputError(f"--bank-states {cfg.bank_states} must be a multiple of "
                         f"--bank-chunks {cfg.bank_chunks}")
    if cfg.known_reward and (not cfg.option_labels or cfg.option_dims is not None):
        raise InputError("--known-reward needs --option-labels (the labeller of the "
                         "option's rows) and every obs dim of the option (no --option-dims)")
    if cfg.next_formula and not cfg.known_reward:
        raise InputError("--next-formula needs --known-reward (its progression of the "
                         "option's labels gives the formula the option leaves)")
    return cfg
