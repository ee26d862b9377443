"""The critic's option labels (``option_labels``): per proposition the fraction of the option's
k rows where it holds, how early it first holds and whether it holds at row k, by the region
spec stored in the critic; the same in score() as in training, and absent by default."""

from __future__ import annotations

import numpy as np
import torch

from doppler_cli.envs.regions import RegionSpec
from doppler_cli.ltl import build_closure
from doppler_cli.models.critic import (
    CriticConfig,
    TwinCritic,
    critic_payload,
    label_features,
    label_rows,
    load_critic,
    save_critic,
    score,
)
from doppler_cli.models.normalizer import LimitsNormalizer
from doppler_cli.models.rgcn import FormulaGraphs

PROPS = ("p0", "p1")
# p0 a box around the origin, p1 a circle at (2, 0); obs = (x, y, vx, vy), actions 2-D
REGIONS = {"propositions": ["p0", "p1"], "position_dims": [0, 1], "regions": [
    {"name": "p0", "kind": "box", "center": [0.0, 0.0], "half": [0.5, 0.5]},
    {"name": "p1", "kind": "circle", "center": [2.0, 0.0], "radius": 0.5}]}


def _critic(labels: bool = True, seed: int = 0) -> TwinCritic:
    torch.manual_seed(seed)
    cfg = CriticConfig(obs_dim=4, act_dim=2, horizon=5, propositions=PROPS, hidden=(16, 16),
                       gnn_layers=2, option_labels=REGIONS if labels else None)
    mins = np.array([-1, -1, -4, -4, -2, -2], np.float32)
    maxs = np.array([1, 1, 4, 4, 2, 2], np.float32)
    return TwinCritic(cfg, LimitsNormalizer(mins, maxs))


def _option() -> torch.Tensor:
    """One option (H = 5, k = 4) in data units: start, then in p0, free, in p1, in p1."""
    xy = [(-3.0, -3.0), (0.25, 0.0), (1.0, 0.0), (2.0, 0.25), (2.25, 0.0)]
    return torch.tensor([[0.5, -0.5, x, y, 0.0, 0.0] for x, y in xy])


# fraction (p0, p1), first (p0: row 1 of 4 -> 4/4; p1: row 3 -> 2/4), last (p0 no, p1 yes)
HAND = [1 / 4, 2 / 4, 1.0, 2 / 4, 0.0, 1.0]


def test_label_features_equal_the_hand_computation():
    critic = _critic()
    assert critic.config.label_dim == 6 and critic.config.option_dim == 4 * 4 + 6
    feats = critic.option_features(critic.normalizer.normalize(_option())[None])
    torch.testing.assert_close(feats[0, -6:], torch.tensor(HAND))
    # the trajectory part is the plain option features, unchanged
    plain = _critic(labels=False).option_features(critic.normalizer.normalize(_option())[None])
    torch.testing.assert_close(feats[0, :-6], plain[0])


def test_label_rows_are_the_region_specs_labels():
    spec = RegionSpec.from_dict(REGIONS)
    g = torch.Generator().manual_seed(0)
    obs = torch.rand(500, 4, generator=g, dtype=torch.float64) * 4 - 1
    obs[:10, :2] = torch.tensor([[0.5, 0.5], [-0.5, 0.5], [2.5, 0.0], [2.0, -0.5], [0.51, 0.0],
                                 [2.0, 0.51], [1.5, 0.0], [0.0, -0.5], [0.5, 0.2], [2.3, 0.4]])
    want = spec.label(obs.numpy()).astype(bool)
    assert np.array_equal(label_rows(spec, obs).numpy(), want) and want.any(axis=0).all()


def test_label_features_definition_on_random_truth():
    g = torch.Generator().manual_seed(1)
    truth = torch.rand(7, 3, 5, 2, generator=g) < 0.3  # (..., k = 5, P = 2)
    f = label_features(truth)
    for idx in np.ndindex(7, 3):
        t = truth[idx].numpy()
        for p in range(2):
            rows = np.flatnonzero(t[:, p])
            assert f[idx][p] == np.float32(t[:, p].mean())
            assert f[idx][2 + p] == np.float32((5 - rows[0]) / 5 if len(rows) else 0.0)
            assert f[idx][4 + p] == float(t[-1, p])


def test_score_computes_the_labels_of_the_candidates(tmp_path):
    critic = _critic(seed=2)
    # (1, M = 2, H, D): the second option is the first moved up by 1.5, missing both regions
    opts = torch.stack([_option(), _option() + torch.tensor([0, 0, 0, 1.5, 0, 0])])[None]
    states = opts[:, 0, 0, 2:]
    q = score(critic, states, "~p0 U p1", opts)
    # the definition: Q1 over the normalized state, the option's features, φ's embedding
    graph = FormulaGraphs([build_closure(["~p0 U p1"], list(PROPS)).formulas[0]],
                          list(PROPS)).all()
    feats = critic.option_features(critic.normalizer.normalize(opts))
    torch.testing.assert_close(feats[0, 0, -6:], torch.tensor(HAND))
    torch.testing.assert_close(feats[0, 1, -6:], torch.zeros(6))
    e1 = critic.embed1(graph)
    want = critic.q1.value(critic.normalize_obs(states)[:, None], feats, e1[[0]][:, None])
    torch.testing.assert_close(q, want)
    # a checkpoint records the labeller: torch.load(weights_only=True), the same scores
    payload = critic_payload(critic, env_id="maze2d-medium", env_spec={}, training={},
                             provenance=None)
    save_critic(tmp_path / "critic.pt", payload)
    raw = torch.load(tmp_path / "critic.pt", weights_only=True)
    assert raw["config"]["option_labels"]["regions"][1]["kind"] == "circle"
    loaded = load_critic(tmp_path / "critic.pt")
    assert loaded.config.label_dim == 6
    torch.testing.assert_close(score(loaded.critic, states, "~p0 U p1", opts), q)


def test_without_option_labels_the_config_and_checkpoint_are_as_before():
    cfg = _critic(labels=False).config
    assert cfg.label_dim == 0 and cfg.option_dim == 4 * 4
    assert "option_labels" not in cfg.to_dict()
    assert CriticConfig.from_dict(cfg.to_dict()) == cfg
