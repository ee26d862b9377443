"""A critic with a known reward (``known_reward``): Q(s, φ, o) = r_Ψ + (1 − end) H(s, φ, o),
with r_Ψ = Σ_t γ^t r_t the paper's option reward along φ's progression over the labels of the
option's rows 1..k (r_t = +1 when φ becomes true, −1 when it becomes false) and ``end`` 1 where
that progression ends the episode. Checked against values worked out by hand from the paper's
definition, not against the code's own progression."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from test_critic_label_features import PROPS, REGIONS

from doppler_cli.ltl import parse
from doppler_cli.models.critic import (
    CriticConfig,
    TwinCritic,
    critic_payload,
    known_progressions,
    load_critic,
    save_critic,
    score,
)
from doppler_cli.models.normalizer import LimitsNormalizer

GAMMA = 0.9


def _critic(h: float = 0.0, true_terminal: bool = True) -> TwinCritic:
    """A critic whose network H is the constant ``h`` (last layers zero, bias h)."""
    torch.manual_seed(0)
    cfg = CriticConfig(obs_dim=4, act_dim=2, horizon=5, propositions=PROPS, hidden=(16, 16),
                       gnn_layers=2, option_labels=REGIONS,
                       known_reward={"gamma": GAMMA, "true_terminal": true_terminal})
    mins = np.array([-1, -1, -4, -4, -2, -2], np.float32)
    maxs = np.array([1, 1, 4, 4, 2, 2], np.float32)
    critic = TwinCritic(cfg, LimitsNormalizer(mins, maxs))
    with torch.no_grad():
        for q in (critic.q1, critic.q2):
            q.trunk[-1].weight.zero_()
            q.trunk[-1].bias.fill_(h)
    return critic


def _option(xy) -> torch.Tensor:
    """An option (H = 5, k = 4) in data units through the positions ``xy`` (start first)."""
    return torch.tensor([[0.0, 0.0, x, y, 0.0, 0.0] for x, y in xy])


FREE = (-3.0, -3.0)
IN_P0, IN_P1 = (0.25, 0.0), (2.0, 0.25)
# rows 1..4: free, free, p1, p1 -- reaches p1 at row 3 (t = 2)
REACH_P1 = _option([FREE, FREE, FREE, IN_P1, IN_P1])
# rows 1..4: p0 at row 1 (t = 0), then p1
P0_FIRST = _option([FREE, IN_P0, FREE, IN_P1, FREE])
STAYS_FREE = _option([FREE] * 5)


def _q(critic, formula, *options):
    opts = torch.stack(list(options))[None]
    return score(critic, opts[:, 0, 0, 2:], formula, opts)[0]


def test_q_is_the_papers_option_reward_where_h_is_zero():
    q = _q(_critic(), "~p0 U p1", REACH_P1, P0_FIRST, STAYS_FREE)
    # φ = ¬p0 U p1: satisfied at t = 2 (γ²), violated at t = 0 (−1), open (0)
    torch.testing.assert_close(q, torch.tensor([GAMMA ** 2, -1.0, 0.0]))


def test_the_network_adds_only_where_the_episode_goes_on():
    q = _q(_critic(h=5.0), "~p0 U p1", REACH_P1, P0_FIRST, STAYS_FREE)
    # satisfied and violated end the episode (no task reward): H is not added; open: 0 + H
    torch.testing.assert_close(q, torch.tensor([GAMMA ** 2, -1.0, 5.0]))
    # where a task reward goes on after the formula (true_terminal False) true is not the end
    q = _q(_critic(h=5.0, true_terminal=False), "~p0 U p1", REACH_P1, P0_FIRST, STAYS_FREE)
    torch.testing.assert_close(q, torch.tensor([GAMMA ** 2 + 5.0, -1.0, 5.0]))


def test_every_value_the_planner_can_ask_for_includes_it():
    critic = _critic(h=0.5)
    opts = torch.stack([REACH_P1, STAYS_FREE])[None]
    states = opts[:, 0, 0, 2:]
    for which, want in (("q1", [GAMMA ** 2, 0.5]), ("min", [GAMMA ** 2, 0.5]),
                        ("mean", [GAMMA ** 2, 0.5])):
        torch.testing.assert_close(score(critic, states, "F p1", opts, which=which)[0],
                                   torch.tensor(want))


def test_known_progressions_follow_progression_for_a_nested_until():
    cfg = _critic().config
    phi = parse("~p1 U (p0 & (~p1 U p1))", PROPS)  # p0, then p1, never p1 before p0
    truth = np.zeros((1, 3, 4, 2), dtype=bool)
    truth[0, 0, 1, 0] = truth[0, 0, 3, 1] = True  # p0 at t = 1, p1 at t = 3: satisfied, γ³
    truth[0, 1, 0, 1] = True  # p1 first: violated at t = 0
    truth[0, 2, 2, 0] = True  # p0 only: progressed, still open
    reward, free, _ = known_progressions(cfg, [phi], truth)
    np.testing.assert_allclose(reward[0], [GAMMA ** 3, -1.0, 0.0], rtol=1e-6)
    np.testing.assert_array_equal(free[0], [0.0, 0.0, 1.0])


def test_the_setting_is_recorded_and_needs_the_labeller(tmp_path):
    critic = _critic(h=0.25)
    payload = critic_payload(critic, env_id="maze2d-medium", env_spec={}, training={},
                             provenance=None)
    save_critic(tmp_path / "critic.pt", payload)
    raw = torch.load(tmp_path / "critic.pt", weights_only=True)
    assert raw["config"]["known_reward"] == {"gamma": GAMMA, "true_terminal": True}
    loaded = load_critic(tmp_path / "critic.pt").critic
    want = _q(critic, "~p0 U p1", REACH_P1, STAYS_FREE)
    torch.testing.assert_close(_q(loaded, "~p0 U p1", REACH_P1, STAYS_FREE), want)
    with pytest.raises(ValueError, match="known_reward needs option_labels"):
        CriticConfig(obs_dim=4, act_dim=2, horizon=5, propositions=PROPS,
                     known_reward={"gamma": GAMMA, "true_terminal": True})
