"""``train-critic --clip-target``: the Bellman target clipped to the reward's range of returns;
without the flag the target (and the trained critic) is Algorithm 1's, bit for bit."""

from __future__ import annotations

import pytest
import torch
from test_step_exactness import _train
from test_train_critic import _stub_critic

from doppler_cli.learn import critic_targets
from doppler_cli.learn.critic_targets import bellman_targets, target_bound, td_targets
from doppler_cli.learn.train_critic import resolve_config
from doppler_cli.ltl import build_closure
from doppler_cli.models.rgcn import FormulaGraphs


def _reference_td(reward, done, q1_next, q2_next, gamma, k, bound=None):
    """Algorithm 1's target, as written before the option existed."""
    assert bound is None
    boot = torch.where(done, torch.zeros_like(q1_next), torch.minimum(q1_next, q2_next))
    return reward + (gamma ** k) * boot


def test_clipped_target_stays_in_the_reward_range_where_unclipped_leaves_it():
    # overestimated bootstraps (Q' up to 1.15, down to -1.3) and terminal rewards
    r = torch.tensor([0.0, 0.9, -0.5, 1.0, -1.0, 0.2])
    done = torch.tensor([False, False, False, True, True, False])
    q1 = torch.tensor([1.15, 0.5, -1.3, 3.0, -3.0, 0.4])
    q2 = torch.tensor([1.20, 0.6, -1.2, 3.0, -3.0, 0.3])
    g = 0.99 ** 4
    free = td_targets(r, done, q1, q2, gamma=0.99, k=4)
    clipped = td_targets(r, done, q1, q2, gamma=0.99, k=4, bound=1.0)
    assert free.abs().max() > 1.0  # the hand-built batch does leave the range unclipped
    assert clipped.min() >= -1.0 and clipped.max() <= 1.0
    want = torch.tensor([min(g * 1.15, 1.0), min(0.9 + g * 0.5, 1.0), max(-0.5 - g * 1.3, -1.0),
                         1.0, -1.0, 0.2 + g * 0.3])
    torch.testing.assert_close(clipped, want)


def test_bound_is_the_ltl_range_plus_the_task_weight():
    assert target_bound(0.0) == 1.0
    assert target_bound(0.5) == 1.5
    with pytest.raises(ValueError):
        target_bound(-1.0)


def test_bellman_targets_pass_the_bound_on():
    critic = _stub_critic(lambda s, o, e, n=None: o[..., 0], lambda s, o, e, n=None: o[..., 0])
    props = torch.tensor([[[2.0], [0.5]], [[-4.0], [-5.0]]])
    graphs = FormulaGraphs(list(build_closure(["p0"], ["p0"]).formulas), ["p0"])
    args = (critic, torch.zeros(2, 1), graphs.all(), torch.zeros(2, dtype=torch.long), props,
            torch.tensor([0.5, 0.0]), torch.tensor([False, False]))
    kw = dict(gamma=1.0, k=1, noise_std=0.0, noise_clip=0.0)
    y, _ = bellman_targets(*args, **kw)
    torch.testing.assert_close(y, torch.tensor([2.5, -4.0]))
    y, _ = bellman_targets(*args, **kw, bound=1.5)
    torch.testing.assert_close(y, torch.tensor([1.5, -1.5]))


def test_default_run_trains_algorithm_1s_target_bit_for_bit(tmp_path, monkeypatch):
    plain = _train(tmp_path, "plain.pt")
    monkeypatch.setattr(critic_targets, "td_targets", _reference_td)
    reference = _train(tmp_path, "reference.pt")
    assert plain["content_hash"] == reference["content_hash"]
    assert "target_clip" not in plain["training"]
    assert "clip_target" not in plain["provenance"]["config"]["train"]


def test_clip_target_run_keeps_every_target_in_range_and_records_it(tmp_path, monkeypatch):
    seen = []

    def spy(*args, **kw):
        y = td_targets(*args, **kw)
        seen.append((kw.get("bound", args[6] if len(args) > 6 else None), y))
        return y

    monkeypatch.setattr(critic_targets, "td_targets", spy)
    payload = _train(tmp_path, "clip.pt", clip_target=True)
    assert seen and all(b == 1.0 and y.abs().max() <= 1.0 for b, y in seen)
    assert payload["training"]["target_clip"] == [-1.0, 1.0]
    assert payload["provenance"]["config"]["train"]["clip_target"] is True
    assert resolve_config("tiny", {}).clip_target is False
