"""``train-critic --next-formula``: H also reads the embedding of φ_k, the formula φ progressed
(the paper's LTL progression) along the labels of the option's rows 1..k, in the targets, the
training windows and the planner's score; recorded in the critic, refused without
``--known-reward``."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from test_critic_option_labels import CORRIDOR_REGIONS, _labelled_corridor
from test_train_critic import H, _lines

from doppler_cli.errors import InputError
from doppler_cli.learn.critic_targets import bellman_targets
from doppler_cli.learn.train_critic import proposal_known_terms, resolve_config, train
from doppler_cli.learn.windows import transitions
from doppler_cli.ltl import build_closure, parse, progress_trace
from doppler_cli.models.critic import CriticConfig, TwinCritic, load_critic, score
from doppler_cli.models.normalizer import LimitsNormalizer
from doppler_cli.models.rgcn import FormulaGraphs

PROPS = ("p0", "p1")
# "visit p0, then p1": an option that enters p0 leaves a different formula than one that
# enters nothing, with the same (zero) reward.
PHI = "~p1 U (p0 & (~p1 U p1))"


def _critic() -> TwinCritic:
    torch.manual_seed(0)
    cfg = CriticConfig(obs_dim=2, act_dim=1, horizon=3, propositions=PROPS, hidden=(8,),
                       gnn_layers=1, option_labels=CORRIDOR_REGIONS,
                       known_reward={"gamma": 0.5, "true_terminal": True}, next_formula=True)
    return TwinCritic(cfg, LimitsNormalizer(np.array([-1, -1, -1], np.float32),
                                            np.array([1, 1, 1], np.float32)))


def _rows_labels(xs: tuple[float, float]) -> list[set[str]]:
    """The labels of rows x (CORRIDOR_REGIONS: p0 at x <= -0.8, p1 at x >= 0.8)."""
    return [{"p0"} if x <= -0.8 else {"p1"} if x >= 0.8 else set() for x in xs]


def _expected(phi: str, xs: tuple[float, float]):
    return progress_trace(parse(phi, PROPS), _rows_labels(xs))[-1]


def test_the_config_needs_the_known_reward():
    with pytest.raises(ValueError, match="next_formula needs known_reward"):
        CriticConfig(obs_dim=2, act_dim=1, horizon=3, propositions=PROPS,
                     option_labels=CORRIDOR_REGIONS, next_formula=True)
    with pytest.raises(InputError, match="--next-formula needs --known-reward"):
        resolve_config("tiny", {"option_labels": True, "next_formula": True})


def test_a_default_critic_refuses_a_next_embedding_and_a_next_formula_one_needs_it():
    critic = _critic()
    s, o, e = torch.zeros(1, 2), torch.zeros(1, critic.config.option_dim), torch.zeros(1, 32)
    with pytest.raises(ValueError, match="next_emb"):
        critic.q1.value(s, o, e)
    assert critic.q1.value(s, o, e, e).shape == (1,)


def test_score_feeds_h_the_embedding_of_phi_progressed_along_each_candidate():
    critic = _critic()
    seen = {}

    def stub(state, option, emb, nxt=None):
        seen["nxt"] = nxt
        return torch.zeros(option.shape[:-1])

    critic.q1.value = stub  # type: ignore[method-assign]
    # three candidates of k = 2 rows (x): p0 then free, free twice, free then p0
    paths = ((-0.9, 0.0), (0.0, 0.0), (0.0, -0.9))
    opts = torch.zeros(1, 3, 3, 3)
    for m, xs in enumerate(paths):
        opts[0, m, 1:, 1] = torch.tensor(xs)
    score(critic, torch.zeros(1, 2), PHI, opts)
    want = [_expected(PHI, xs) for xs in paths]
    assert want[0] != want[1]  # entering p0 progresses φ; staying free leaves it
    emb = critic.embed1(FormulaGraphs(want, PROPS).all())
    torch.testing.assert_close(seen["nxt"], emb[None])


def test_targets_feed_h_the_formula_each_proposal_leaves():
    critic = _critic()
    closure = build_closure([PHI], list(PROPS))
    graph = FormulaGraphs(closure.formulas, closure.propositions).all()
    calls = []

    def stub(state, option, emb, nxt=None):
        calls.append(nxt)
        return torch.zeros(option.shape[:-1])

    critic.q1.value = stub  # type: ignore[method-assign]
    critic.q2.value = stub  # type: ignore[method-assign]
    paths = ((-0.9, 0.0), (0.0, 0.0))
    feats = torch.zeros(1, 2, critic.config.option_dim)
    for m, (a, b) in enumerate(paths):
        feats[0, m, 0], feats[0, m, 2] = a, b  # rows (x, v): x of rows 1 and 2
    phi = closure.index(PHI)
    bellman_targets(critic, torch.zeros(1, 2), graph, torch.tensor([phi]), feats,
                    torch.tensor([0.0]), torch.tensor([False]), gamma=0.5, k=2,
                    noise_std=0.0, noise_clip=0.0,
                    known=proposal_known_terms(critic, closure, 0.5, True))
    e = critic.embed(graph)[0]
    rows = [closure.index(_expected(PHI, xs)) for xs in paths]
    torch.testing.assert_close(calls[0], e[torch.tensor(rows)][None])  # all M proposals
    # the bootstrap of the chosen proposal (both score 0: argmax picks the first)
    torch.testing.assert_close(calls[1], e[torch.tensor(rows[:1])])


def test_training_records_the_setting_and_the_planner_uses_it(tmp_path):
    data = _labelled_corridor()
    closure = build_closure(["~p0 U p1", "~p1 U (p0 & (~p1 U p1))"], list(PROPS))
    normalizer = LimitsNormalizer.fit(transitions(data.obs, data.action))

    def propose(start_obs, m, generator):
        return normalizer.normalize(_lines(start_obs))

    config = resolve_config("tiny", {"steps": 6, "batch_size": 16, "n_targets": 3,
                                     "bank_states": 32, "bank_chunks": 4, "bank_refresh": 3,
                                     "log_every": 3, "eval_pairs": 16, "option_labels": True,
                                     "known_reward": True, "next_formula": True})
    train(data, closure, config, tmp_path / "next.pt", proposer=propose,
          normalizer=normalizer, horizon=H, seed=0, show_progress=False, threads=1)
    raw = torch.load(tmp_path / "next.pt", weights_only=True)
    assert raw["config"]["next_formula"] is True
    assert "q1.next_in.weight" in raw["state_dict"]
    critic = load_critic(tmp_path / "next.pt").critic
    q = score(critic, torch.tensor([[0.0, 0.0]]), PHI, _lines(torch.tensor([[0.0, 0.0]])))
    assert q.shape == (1, 3) and torch.isfinite(q).all()
