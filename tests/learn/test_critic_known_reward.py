"""``train-critic --known-reward``: Algorithm 1's loss on Q = r_Ψ + (1 − end) H, with the
windows' r_Ψ from the closure's table and the target proposals' from the labels of their rows;
recorded in the critic, refused without the labeller."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from test_critic_option_labels import CORRIDOR_REGIONS, _labelled_corridor
from test_train_critic import H, _lines, maze_inputs  # noqa: F401 (a fixture)
from trainer_cli import assert_one_line_error

from doppler_cli.errors import InputError
from doppler_cli.learn.critic_targets import bellman_targets
from doppler_cli.learn.train_critic import proposal_known_terms, resolve_config, train
from doppler_cli.learn.windows import transitions
from doppler_cli.ltl import build_closure
from doppler_cli.models.critic import (
    CriticConfig,
    TwinCritic,
    known_progressions,
    load_critic,
    score,
)
from doppler_cli.models.normalizer import LimitsNormalizer
from doppler_cli.models.rgcn import FormulaGraphs

TINY = {"steps": 6, "batch_size": 16, "n_targets": 3, "bank_states": 32, "bank_chunks": 4,
        "bank_refresh": 3, "log_every": 3, "eval_pairs": 16, "option_labels": True}


def test_targets_add_the_proposals_reward_where_the_episode_goes_on():
    """y = r + γ^k min(Q1', Q2') with each proposal's Q' = r' + free' H' and the proposal
    chosen by that Q1' (a critic whose H' is the constant c)."""
    torch.manual_seed(0)
    cfg = CriticConfig(obs_dim=2, act_dim=1, horizon=3, propositions=("p0", "p1"),
                       hidden=(8,), gnn_layers=1, option_labels=CORRIDOR_REGIONS,
                       known_reward={"gamma": 0.5, "true_terminal": True})
    target = TwinCritic(cfg, LimitsNormalizer(np.array([-1, -1, -1], np.float32),
                                              np.array([1, 1, 1], np.float32)))
    c = 0.25
    with torch.no_grad():
        for q in (target.q1, target.q2):
            q.trunk[-1].weight.zero_()
            q.trunk[-1].bias.fill_(c)
    closure = build_closure(["~p0 U p1"], ["p0", "p1"])
    graph = FormulaGraphs(closure.formulas, closure.propositions).all()
    phi = closure.index("~p0 U p1")
    feats = torch.zeros(1, 3, target.config.option_dim)
    # rows (x, v) of k = 2 steps: free then p1 (γ^1 = 0.5), p0 at once (−1), free twice (c)
    for m, xs in enumerate(((0.0, 0.9), (-0.9, 0.0), (0.0, 0.0))):
        feats[0, m, 0], feats[0, m, 2] = xs
    seen = {}
    terms = proposal_known_terms(target, closure, 0.5, True)

    def known(proposals, next_pos):
        seen["r"], seen["free"], after = terms(proposals, next_pos)
        return seen["r"], seen["free"], after

    y, best = bellman_targets(target, torch.zeros(1, 2), graph, torch.tensor([phi]), feats,
                              torch.tensor([0.1]), torch.tensor([False]), gamma=0.5, k=2,
                              noise_std=0.0, noise_clip=0.0, known=known)
    torch.testing.assert_close(seen["r"], torch.tensor([[0.5, -1.0, 0.0]]))
    torch.testing.assert_close(seen["free"], torch.tensor([[0.0, 0.0, 1.0]]))
    assert int(best) == 0  # 0.5 beats 0.25 (the open one) and −1
    torch.testing.assert_close(y, torch.tensor([0.1 + 0.5 ** 2 * 0.5]))


def test_training_records_the_setting_and_scores_with_it(tmp_path):
    data = _labelled_corridor()
    closure = build_closure(["~p0 U p1", "~p1 U p0"], ["p0", "p1"])
    normalizer = LimitsNormalizer.fit(transitions(data.obs, data.action))

    def propose(start_obs, m, generator):
        return normalizer.normalize(_lines(start_obs))

    config = resolve_config("tiny", {**TINY, "known_reward": True})
    train(data, closure, config, tmp_path / "known.pt", proposer=propose,
          normalizer=normalizer, horizon=H, seed=0, show_progress=False, threads=1)
    raw = torch.load(tmp_path / "known.pt", weights_only=True)
    assert raw["config"]["known_reward"] == {"gamma": config.gamma, "true_terminal": True}
    assert raw["provenance"]["config"]["train"]["known_reward"] is True
    critic = load_critic(tmp_path / "known.pt").critic
    # the planner's Q of an option that violates φ at once is exactly −1, whatever H says
    start = torch.tensor([[-0.9, 0.0]])
    opts = _lines(start)  # (1, M, H, D) options from the start
    truth = critic.option_truth(critic.option_features(normalizer.normalize(opts)))
    r, free, _ = known_progressions(critic.config, [closure.formulas[closure.index("~p0 U p1")]],
                             truth.numpy())
    q = score(critic, start, "~p0 U p1", opts)
    ended = free[0] == 0
    assert ended.any()
    torch.testing.assert_close(q[0][torch.as_tensor(ended)], torch.as_tensor(r[0][ended]))


def test_refused_without_option_labels():
    with pytest.raises(InputError, match="--known-reward needs --option-labels"):
        resolve_config("tiny", {"known_reward": True})


def test_cli_known_reward_refused_without_option_labels(maze_inputs, run_cli):  # noqa: F811
    d = maze_inputs
    res = run_cli("train-critic", d / "maze.zarr", "--diffusion", d / "diffusion.pt",
                  "--closure", d / "closure.json", "-o", d / "known.pt", "--preset", "tiny",
                  "--steps", 2, "--threads", 1, "--known-reward")
    assert_one_line_error(res, "--known-reward")
    assert not (d / "known.pt").exists()
