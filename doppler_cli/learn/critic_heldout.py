"""Held-out evaluation of the critic: does sign(Q1) agree with what the dataset decides?

Pairs of a held-out window and a formula whose Monte-Carlo LTL outcome (the window and the
rest of its episode, ``learn.transitions``) is decided are drawn once by the seed
(:func:`build_heldout`); :func:`heldout_agreement` is the share where the sign of Q1 is that
outcome, overall and split by where the outcome is decided.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
from torch import Tensor

from doppler_cli.ltl import Closure
from doppler_cli.models.critic import TwinCritic, with_known
from doppler_cli.models.rgcn import FormulaGraphs

from .transitions import known_terms, monte_carlo_outcomes, progress_windows

__all__ = ["HeldOut", "build_heldout", "heldout_agreement"]

TAG_EVAL = 2  # the key of the held-out draw (seed, TAG_EVAL)


@dataclass
class HeldOut:
    """(window, formula) pairs from held-out episodes whose outcome the dataset decides:
    ``outcome`` ±1 (sign of the Monte-Carlo return of the window and the rest of its
    episode), ``in_window`` (decided by the option itself)."""

    states: Tensor
    options: Tensor
    formulas: np.ndarray
    outcome: np.ndarray
    in_window: np.ndarray
    # A ``known_reward`` critic's computed part (r_Ψ, free) of each pair (None without one).
    known: tuple[Tensor, Tensor] | None = None
    # The closure row each pair's option leaves φ at (what a ``next_formula`` H reads).
    after: np.ndarray | None = None

    def __len__(self) -> int:
        return len(self.outcome)


def build_heldout(closure: Closure, assign: np.ndarray, episode_ends: np.ndarray,
                  starts: np.ndarray, pool: np.ndarray, k: int, gamma: float, n_pairs: int,
                  seed: int, windows_fn: Callable[[np.ndarray], Tensor], critic: TwinCritic
                  ) -> HeldOut | None:
    """Draw candidate pairs, keep up to ``n_pairs`` decided ones (balanced draw order)."""
    if n_pairs == 0 or len(starts) == 0:
        return None
    rng = np.random.default_rng(np.random.SeedSequence([seed, TAG_EVAL]))
    n_cand = max(8 * n_pairs, 4096)
    w = rng.integers(0, len(starts), size=n_cand)
    f = pool[rng.integers(0, len(pool), size=n_cand)]
    mc = monte_carlo_outcomes(closure, assign, episode_ends, starts[w], f, gamma)
    keep = np.nonzero(mc.done & (mc.reward != 0))[0][:n_pairs]
    if len(keep) == 0:
        return None
    w, f = w[keep], f[keep]
    rows = np.lib.stride_tricks.sliding_window_view(assign, k)[starts[w] + 1]
    own = progress_windows(closure, f, rows, gamma)
    win = windows_fn(w)
    known = None
    if critic.config.known_reward is not None:
        r_np, free_np = known_terms(closure, own.reward, own.next_formula,
                                    critic.config.known_reward["true_terminal"])
        known = (torch.as_tensor(r_np, device=win.device),
                 torch.as_tensor(free_np, device=win.device))
    return HeldOut(states=win[:, 0, critic.config.act_dim:], options=critic.option_features(win),
                   formulas=f, outcome=np.sign(mc.reward[keep]).astype(np.int8),
                   in_window=own.done, known=known, after=own.next_formula)


@torch.no_grad()
def heldout_agreement(critic: TwinCritic, graphs: FormulaGraphs, held: HeldOut
                      ) -> dict[str, Any]:
    """Share of held-out pairs where sign(Q1) equals the Monte-Carlo outcome: overall, for
    pairs decided inside the option window, and for pairs decided later (positive/negative)."""
    dev = held.states.device
    pos = torch.as_tensor(held.formulas, dtype=torch.long, device=dev)
    all_emb = critic.embed1(graphs.all())
    after = None
    if critic.config.next_formula:
        assert held.after is not None
        after = all_emb[torch.as_tensor(held.after, dtype=torch.long, device=dev)]
    q1 = critic.q1.value(held.states, held.options, all_emb[pos], after)
    if held.known is not None:
        q1 = with_known(q1, *held.known)
    q1 = q1.cpu().numpy()
    agree = np.sign(q1) == held.outcome
    later = ~held.in_window
    out = {"heldout_agree": float(agree.mean()), "heldout_pairs": len(held)}
    for name, mask in (("in_window", held.in_window), ("later_pos", later & (held.outcome > 0)),
                       ("later_neg", later & (held.outcome < 0))):
        out[f"heldout_agree_{name}"] = float(agree[mask].mean()) if mask.any() else None
        out[f"heldout_n_{name}"] = int(mask.sum())
    return out
