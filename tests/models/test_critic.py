"""The twin critic: inputs, broadcasting over M options, score(), Polyak, checkpoints."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from doppler_cli.errors import InputError
from doppler_cli.ltl import parse
from doppler_cli.models.critic import (
    CriticConfig,
    TwinCritic,
    critic_payload,
    load_critic,
    make_target,
    polyak_update,
    save_critic,
    score,
)
from doppler_cli.models.normalizer import LimitsNormalizer

PROPS = ("p0", "p1", "p2")


def _critic(option_actions: bool = False, seed: int = 0) -> TwinCritic:
    torch.manual_seed(seed)
    cfg = CriticConfig(obs_dim=4, act_dim=2, horizon=6, propositions=PROPS, hidden=(32, 32),
                       option_actions=option_actions)
    mins = np.array([-1, -1, 0, 0, -5, -5], np.float32)
    maxs = np.array([1, 1, 4, 6, 5, 5], np.float32)
    return TwinCritic(cfg, LimitsNormalizer(mins, maxs))


def _options(n: int, m: int | None = None, seed: int = 0) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    shape = (n, 6, 6) if m is None else (n, m, 6, 6)
    o = torch.rand(shape, generator=g)
    return o * torch.tensor([2, 2, 4, 6, 10, 10]) + torch.tensor([-1, -1, 0, 0, -5, -5])


def test_config_sizes_and_roundtrip():
    c = _critic().config
    assert c.k == 5 and c.state_dim == 4 and c.option_dim == 5 * 4
    assert _critic(option_actions=True).config.option_dim == 5 * 6
    assert CriticConfig.from_dict(c.to_dict()) == c
    with pytest.raises(ValueError):
        CriticConfig.from_dict({**c.to_dict(), "bogus": 1})


def test_option_features_take_obs_of_steps_1_to_k():
    critic = _critic()
    traj = torch.arange(6 * 6, dtype=torch.float32).view(1, 6, 6)
    feats = critic.option_features(traj)
    torch.testing.assert_close(feats, traj[:, 1:, 2:].reshape(1, -1))
    with_act = _critic(option_actions=True).option_features(traj)
    torch.testing.assert_close(with_act[:, 20:], traj[:, :-1, :2].reshape(1, -1))


def test_option_dims_keep_only_those_obs_dims_of_the_rows():
    torch.manual_seed(0)
    cfg = CriticConfig(obs_dim=4, act_dim=2, horizon=6, propositions=PROPS, hidden=(32, 32),
                       option_dims=(0, 1))
    critic = TwinCritic(cfg, LimitsNormalizer(np.full(6, -1, np.float32),
                                              np.full(6, 1, np.float32)))
    assert cfg.option_dim == 5 * 2 and cfg.state_dim == 4
    traj = torch.arange(6 * 6, dtype=torch.float32).view(1, 6, 6)
    torch.testing.assert_close(critic.option_features(traj), traj[:, 1:, 2:4].reshape(1, -1))
    # what the critic does not see cannot change its value: the rows' other obs dims
    opts = _options(2, 3)
    moved = opts.clone()
    moved[..., 1:, 4:] += 0.5
    states = opts[:, 0, 0, 2:]
    torch.testing.assert_close(score(critic, states, "~p0 U p1", opts),
                               score(critic, states, "~p0 U p1", moved))
    assert CriticConfig.from_dict(cfg.to_dict()) == cfg
    assert "option_dims" not in _critic().config.to_dict()  # older checkpoints unchanged
    for bad in ((), (0, 0), (4,), (-1,)):
        with pytest.raises(ValueError):
            CriticConfig(obs_dim=4, act_dim=2, horizon=6, propositions=PROPS, option_dims=bad)


def test_score_over_m_options_equals_one_by_one_and_modes():
    critic = _critic()
    states = _options(3)[:, 0, 2:]
    opts = _options(3, 5, seed=1)
    formulas = ["~p0 U p1", "~p1 U p0", "~p0 U p1"]
    q = score(critic, states, formulas, opts)
    assert q.shape == (3, 5)
    for j in range(5):
        torch.testing.assert_close(score(critic, states, formulas, opts[:, j]), q[:, j],
                                   rtol=1e-5, atol=1e-6)
    q_min = score(critic, states, formulas, opts, which="min")
    q_mean = score(critic, states, formulas, opts, which="mean")
    assert (q_min <= q + 1e-6).all() and (q_min <= q_mean + 1e-6).all()
    # one formula for every row, as text or a Formula, and normalized inputs
    torch.testing.assert_close(score(critic, states, "~p0 U p1", opts)[0], q[0])
    torch.testing.assert_close(score(critic, states, parse("~p1 U p0"), opts)[1], q[1])
    norm_s = critic.normalize_obs(states)
    norm_o = critic.normalizer.normalize(opts)
    torch.testing.assert_close(score(critic, norm_s, formulas, norm_o, normalized=True), q)
    # the formula matters: the same state and options under another formula
    other = score(critic, states, ["~p1 U p0"] * 3, opts)
    assert (other[0] - q[0]).abs().max() > 1e-6
    with pytest.raises(ValueError):
        score(critic, states, formulas[:2], opts)
    with pytest.raises(ValueError):
        score(critic, states, formulas, opts, which="max")


def test_polyak_update_moves_targets_by_tau():
    online = _critic(seed=0)
    target = make_target(online)
    assert not any(p.requires_grad for p in target.parameters())
    before = [p.clone() for p in target.parameters()]
    with torch.no_grad():
        for p in online.parameters():
            p.add_(1.0)
    polyak_update(target, online, 0.25)
    for b, t, o in zip(before, target.parameters(), online.parameters(), strict=True):
        torch.testing.assert_close(t, 0.75 * b + 0.25 * o)


def test_checkpoint_roundtrip_scores_the_same(tmp_path):
    critic = _critic(seed=3)
    payload = critic_payload(critic, env_id="maze2d-medium", env_spec={"id": "maze2d-medium"},
                             training={"steps": 1}, provenance={"argv": ["x"]})
    save_critic(tmp_path / "critic.pt", payload)
    loaded = load_critic(tmp_path / "critic.pt", env_id="maze2d-medium")
    assert loaded.config == critic.config and loaded.content_hash == payload["content_hash"]
    states, opts = _options(4)[:, 0, 2:], _options(4, 3)
    torch.testing.assert_close(score(loaded.critic, states, "~p2 U p0", opts),
                               score(critic, states, "~p2 U p0", opts))
    torch.load(tmp_path / "critic.pt", weights_only=True)  # plain tensors and values only
    with pytest.raises(InputError, match="for env 'maze2d-medium'"):
        load_critic(tmp_path / "critic.pt", env_id="pusht")
    with pytest.raises(InputError, match="no such file"):
        load_critic(tmp_path / "missing.pt")
    torch.save({"format": "doppler.diffusion/1"}, tmp_path / "other.pt")
    with pytest.raises(InputError, match="not a critic checkpoint"):
        load_critic(tmp_path / "other.pt")
