"""The training steps' shortcuts compute what their definitions do, bit for bit: window
gathers by ``index_select`` are ``data[rows]``, bank draws are ``options[slots]``, and the
target embeddings held between Polyak updates are the ones recomputed every step."""

from __future__ import annotations

import numpy as np
import torch
from test_train_critic import H, _corridor, _lines

from doppler_cli.learn.critic_targets import BankTargets, WindowRun
from doppler_cli.learn.train_critic import CriticTrainer, resolve_config, train
from doppler_cli.learn.windows import WindowSampler, transitions
from doppler_cli.ltl import build_closure
from doppler_cli.models.normalizer import LimitsNormalizer


def test_window_sampler_gather_is_data_indexed_by_rows():
    gen = torch.Generator().manual_seed(0)
    data = torch.randn(500, 6, generator=gen)
    starts = np.arange(0, 500 - 32, 3)
    s = WindowSampler(data, starts, 32)
    which = s.indices(64, gen)
    rows = torch.as_tensor(starts)[which][:, None] + torch.arange(32)
    assert torch.equal(s.gather(which), data[rows])


def test_window_run_windows_and_bank_batch_are_plain_indexing():
    gen = torch.Generator().manual_seed(1)
    data = torch.randn(300, 3, generator=gen)
    starts = torch.arange(0, 300 - H, 2)
    run = WindowRun(data, data[:, 1:], starts, H, critic=None, proposer=None,  # type: ignore
                    m=2, sample_batch=8)
    which = torch.randint(len(starts), (40,), generator=gen)
    assert torch.equal(run.windows(which), data[starts[which][:, None] + torch.arange(H)])
    bank = BankTargets(states=16, chunks=2, refresh=0)
    bank.which = torch.randint(len(starts), (16,), generator=gen)
    bank.options = torch.randn(16, 2, 5, generator=gen)
    w, o = bank.batch(32, torch.Generator().manual_seed(2), 0)
    slots = torch.randint(16, (32,), generator=torch.Generator().manual_seed(2))
    assert torch.equal(w, bank.which[slots]) and torch.equal(o, bank.options[slots])


def _train(tmp_path, name, **over):
    data = _corridor(n_episodes=20, length=40)
    closure = build_closure(["~p0 U p1", "~p1 U p0"], ["p0", "p1"])
    normalizer = LimitsNormalizer.fit(transitions(data.obs, data.action))

    def propose(start_obs, m, generator):
        return normalizer.normalize(_lines(start_obs))

    config = resolve_config("tiny", {"steps": 9, "batch_size": 16, "n_targets": 3,
                                     "bank_states": 32, "bank_chunks": 4, "bank_refresh": 3,
                                     "log_every": 4, "eval_pairs": 16, **over})
    train(data, closure, config, tmp_path / name, proposer=propose, normalizer=normalizer,
          horizon=H, seed=0, show_progress=False, threads=1)
    return torch.load(tmp_path / name, weights_only=True)


def test_held_target_embeddings_train_the_same_critic(tmp_path, monkeypatch):
    held = _train(tmp_path, "held.pt")
    # The definition: embed the closure with the target encoder at every step.
    monkeypatch.setattr(CriticTrainer, "target_embeddings",
                        lambda self: self.target.embed(self.all_graphs))
    fresh = _train(tmp_path, "fresh.pt")
    assert held["content_hash"] == fresh["content_hash"]
    for key, value in fresh["state_dict"].items():
        assert torch.equal(held["state_dict"][key], value), key
