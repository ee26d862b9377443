"""``train-critic --option-labels``: the option's labels as critic input, by the dataset's
labeller (checked against data/labels), recorded in the checkpoint so ``doppler plan`` computes
them for its candidates; without the flag the critic trains bit for bit as before."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from test_step_exactness import _train
from test_train_critic import H, _corridor, _lines, maze_inputs  # noqa: F401 (a fixture)
from trainer_cli import assert_one_line_error

import doppler_cli.models.critic as critic_module
from doppler_cli.errors import InputError
from doppler_cli.learn.critic_targets import WindowRun
from doppler_cli.learn.train_critic import CriticData, option_label_regions, resolve_config, train
from doppler_cli.learn.windows import transitions
from doppler_cli.ltl import build_closure
from doppler_cli.models.critic import TwinCritic, label_features, load_critic, score
from doppler_cli.models.normalizer import LimitsNormalizer

# The corridor's labeller (x <= -0.8: p0, x >= 0.8: p1) as a region spec over obs (x, v).
CORRIDOR_REGIONS = {"propositions": ["p0", "p1"], "position_dims": [0, 1], "regions": [
    {"name": "p0", "kind": "box", "center": [-0.9, 0.0], "half": [0.1, 1.0]},
    {"name": "p1", "kind": "box", "center": [0.9, 0.0], "half": [0.1, 1.0]}]}


def _plain_option_features(self, traj_n):
    """The option features as defined before labels existed (obs of rows 1..k, flattened)."""
    cfg = self.config
    obs = traj_n[..., 1:, cfg.act_dim:]
    if cfg.option_dims is not None:
        obs = obs[..., list(cfg.option_dims)]
    return obs.reshape(*traj_n.shape[:-2], -1)


def test_default_run_trains_the_critic_of_plain_option_features(tmp_path, monkeypatch):
    plain = _train(tmp_path, "plain.pt")
    monkeypatch.setattr(TwinCritic, "option_features", _plain_option_features)
    reference = _train(tmp_path, "reference.pt")
    assert plain["content_hash"] == reference["content_hash"]
    assert "option_labels" not in plain["config"]
    assert "option_labels" not in plain["provenance"]["config"]["train"]


def _labelled_corridor(regions=CORRIDOR_REGIONS) -> CriticData:
    base = _corridor(n_episodes=20, length=40)
    arrays = {"data/obs": base.obs, "data/action": base.action,
              "meta/episode_ends": base.episode_ends, "data/labels": base.labels}
    attrs = {"env_id": "corridor", "propositions": ["p0", "p1"],
             "env_spec": {"regions": regions}}
    return CriticData.from_arrays(arrays, attrs, content_hash="synthetic")


def test_the_labeller_must_reproduce_the_datasets_labels():
    data = _labelled_corridor()
    assert option_label_regions(data)["regions"][1]["center"] == [0.9, 0.0]
    with pytest.raises(InputError, match="--option-labels: the dataset's env_spec has no"):
        option_label_regions(_corridor(n_episodes=2, length=40))
    shifted = json.loads(json.dumps(CORRIDOR_REGIONS))
    shifted["regions"][1]["center"] = [0.8, 0.0]
    with pytest.raises(InputError, match="do not reproduce data/labels"):
        option_label_regions(_labelled_corridor(shifted))


def test_option_labels_reach_training_windows_targets_and_the_checkpoint(tmp_path, monkeypatch):
    data = _labelled_corridor()
    closure = build_closure(["~p0 U p1", "~p1 U p0"], ["p0", "p1"])
    normalizer = LimitsNormalizer.fit(transitions(data.obs, data.action))
    fills = []
    real = WindowRun.propose_at_ends

    def spy(self, which, gen):
        out = real(self, which, gen)
        fills.append((self.obs[self.starts[which] + self.horizon - 1], out))
        return out

    monkeypatch.setattr(WindowRun, "propose_at_ends", spy)

    def propose(start_obs, m, generator):
        return normalizer.normalize(_lines(start_obs))

    config = resolve_config("tiny", {"steps": 6, "batch_size": 16, "n_targets": 3,
                                     "bank_states": 32, "bank_chunks": 4, "bank_refresh": 3,
                                     "log_every": 3, "eval_pairs": 16, "option_labels": True})
    train(data, closure, config, tmp_path / "labels.pt", proposer=propose,
          normalizer=normalizer, horizon=H, seed=0, show_progress=False, threads=1)
    # every bank proposal carries the labels of its rows by the corridor's own labeller
    assert fills
    for end_obs, feats in fills:
        rows = _lines(end_obs)[:, :, 1:, 1:].numpy()  # (B, 3, k, obs)
        truth = np.stack([rows[..., 0] <= -0.8, rows[..., 0] >= 0.8], axis=-1)
        torch.testing.assert_close(feats[..., -6:], label_features(torch.as_tensor(truth)))
    raw = torch.load(tmp_path / "labels.pt", weights_only=True)
    assert raw["config"]["option_labels"]["regions"] == CORRIDOR_REGIONS["regions"]
    assert raw["provenance"]["config"]["train"]["option_labels"] is True
    critic = load_critic(tmp_path / "labels.pt").critic
    assert critic.config.option_dim == (H - 1) * 2 + 6
    start = torch.tensor([[0.5, 0.0]])
    q = score(critic, start, "~p0 U p1", _lines(start))
    assert q.shape == (1, 3) and torch.isfinite(q).all()


def test_cli_option_labels_critic_plans_on_the_tiny_preset(maze_inputs, run_cli,  # noqa: F811
                                                           monkeypatch):
    d = maze_inputs
    run = d / "labels-run"
    run.mkdir()
    (run / "diffusion.pt").write_bytes((d / "diffusion.pt").read_bytes())
    args = ["train-critic", d / "maze.zarr", "--diffusion", run / "diffusion.pt", "--closure",
            d / "closure.json", "-o", run / "critic.pt", "--preset", "tiny", "--steps", 4,
            "--eval-pairs", 0, "--device", "cpu", "--threads", 1, "--option-labels",
            "--clip-target"]
    res = run_cli(*args)
    assert res.code == 0, res.err
    payload = torch.load(run / "critic.pt", weights_only=True)
    assert payload["config"]["option_labels"]["propositions"] == [f"p{i}" for i in range(6)]
    assert payload["training"]["target_clip"] == [-1.0, 1.0]
    # the planner's critic call computes the candidates' labels
    calls = []
    real = critic_module.label_features

    def spy(truth):
        calls.append(tuple(truth.shape))
        return real(truth)

    monkeypatch.setattr(critic_module, "label_features", spy)
    tasks = d / "tasks.txt"
    tasks.write_text("~p0 U (p1 & (~p2 U p3))\n", encoding="utf-8")
    res = run_cli("plan", "--ltl-file", tasks, "--env", "maze2d-medium", "--models", run,
                  "--starts", 1, "--max-options", 2, "-o", d / "labels-plans.jsonl")
    assert res.code == 0, res.err
    assert calls and all(s[-2:] == (7, 6) for s in calls)  # (n, M, k, P)
    recs = (d / "labels-plans.jsonl").read_text().splitlines()
    assert len(recs) == 2 and json.loads(recs[1])["method"] == "doppler"


def test_cli_option_labels_refused_without_the_labeller(maze_inputs, run_cli):  # noqa: F811
    d = maze_inputs
    from doppler_cli.artifacts import open_dataset, write_dataset

    with open_dataset(d / "maze.zarr") as ds:
        attrs, arrays = dict(ds.attrs), ds.load_all()
    attrs["env_spec"] = {k: v for k, v in attrs["env_spec"].items() if k != "regions"}
    write_dataset(d / "noregions.zarr", arrays, attrs)
    res = run_cli("train-critic", d / "noregions.zarr", "--diffusion", d / "diffusion.pt",
                  "--closure", d / "closure.json", "-o", d / "noregions.pt", "--preset", "tiny",
                  "--steps", 2, "--threads", 1, "--option-labels")
    assert_one_line_error(res, "--option-labels")
    assert not (d / "noregions.pt").exists()
