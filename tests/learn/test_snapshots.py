"""``--snapshot-every N``: the model as it was after steps N, 2N, ... of one run.

What a snapshot must be, by definition: under a constant rate, the final checkpoint of the
same run with ``--steps`` at its step (same weights, same content hash); an observation that
leaves the run's own final checkpoint as it was; a checkpoint loaded like the final one; and
on ``--resume`` only the steps the resumed run takes are written.
"""

from __future__ import annotations

import os

import torch
from test_train_critic import H, _corridor, _lines

from doppler_cli.learn import train_critic, train_diffusion
from doppler_cli.learn.data import load_training_data
from doppler_cli.learn.windows import transitions
from doppler_cli.ltl import build_closure
from doppler_cli.models import load_diffusion
from doppler_cli.models.critic import load_critic
from doppler_cli.models.normalizer import LimitsNormalizer


def _same_weights(a: dict, b: dict) -> None:
    """Two checkpoints with the same tensors and the same content hash (provenance aside)."""
    assert a["state_dict"].keys() == b["state_dict"].keys()
    for key, value in a["state_dict"].items():
        assert torch.equal(value, b["state_dict"][key]), key
    assert a["content_hash"] == b["content_hash"]


def _load(path) -> dict:
    return torch.load(path, weights_only=True)


def _diffusion(data, out, steps: int, **kw) -> None:
    config = train_diffusion.resolve_config("tiny", {"steps": steps, "log_every": 2,
                                                      "checkpoint_every": 2})
    train_diffusion.train(data, config, out, seed=0, show_progress=False, threads=1,
                          argv=["test"], **kw)


def test_diffusion_snapshots_are_the_shorter_runs_and_leave_the_final_as_it_was(maze_zarr,
                                                                               tmp_path):
    data = load_training_data(maze_zarr)
    _diffusion(data, tmp_path / "a" / "diffusion.pt", 6, snapshot_every=3)
    _diffusion(data, tmp_path / "b" / "diffusion.pt", 6)
    _diffusion(data, tmp_path / "c" / "diffusion.pt", 3)
    a = tmp_path / "a"
    assert sorted(p.name for p in a.glob("diffusion.step-*.pt")) == [
        "diffusion.step-3.pt", "diffusion.step-6.pt"]
    _same_weights(_load(a / "diffusion.pt"), _load(tmp_path / "b" / "diffusion.pt"))
    _same_weights(_load(a / "diffusion.step-6.pt"), _load(a / "diffusion.pt"))
    _same_weights(_load(a / "diffusion.step-3.pt"), _load(tmp_path / "c" / "diffusion.pt"))
    loaded = load_diffusion(a / "diffusion.step-3.pt", env_id="maze2d-medium", obs_dim=4,
                            act_dim=2)
    assert loaded.training["steps"] == 3


def test_a_resumed_run_writes_only_the_snapshots_of_its_own_steps(maze_zarr, tmp_path):
    data = load_training_data(maze_zarr)
    out = tmp_path / "diffusion.pt"
    _diffusion(data, out, 4, snapshot_every=2)
    before = {n: os.stat(tmp_path / f"diffusion.step-{n}.pt") for n in (2, 4)}
    # Another --snapshot-every is no other run: the resume continues the state.
    _diffusion(data, out, 6, snapshot_every=3, resume=True, force=True)
    for n, st in before.items():
        now = os.stat(tmp_path / f"diffusion.step-{n}.pt")
        assert (now.st_ino, now.st_mtime_ns) == (st.st_ino, st.st_mtime_ns), n
    assert sorted(p.name for p in tmp_path.glob("diffusion.step-*.pt")) == [
        "diffusion.step-2.pt", "diffusion.step-4.pt", "diffusion.step-6.pt"]
    _same_weights(_load(tmp_path / "diffusion.step-6.pt"), _load(out))


def _critic(out, steps: int, **kw) -> None:
    data = _corridor(n_episodes=20, length=40)
    closure = build_closure(["~p0 U p1", "~p1 U p0"], ["p0", "p1"])
    normalizer = LimitsNormalizer.fit(transitions(data.obs, data.action))

    def propose(start_obs, m, generator):
        return normalizer.normalize(_lines(start_obs))

    config = train_critic.resolve_config("tiny", {
        "steps": steps, "batch_size": 16, "n_targets": 3, "bank_states": 32, "bank_chunks": 4,
        "bank_refresh": 3, "log_every": 4, "eval_pairs": 16})
    train_critic.train(data, closure, config, out, proposer=propose, normalizer=normalizer,
                       horizon=H, seed=0, show_progress=False, threads=1, argv=["test"], **kw)


def test_critic_snapshots_are_the_shorter_runs_and_leave_the_final_as_it_was(tmp_path):
    _critic(tmp_path / "a.pt", 8, snapshot_every=4)
    _critic(tmp_path / "b.pt", 8)
    _critic(tmp_path / "c.pt", 4)
    _same_weights(_load(tmp_path / "a.pt"), _load(tmp_path / "b.pt"))
    # log_every divides 4: the snapshot's metadata (last TD loss, held-out agreement) too
    _same_weights(_load(tmp_path / "a.step-4.pt"), _load(tmp_path / "c.pt"))
    assert load_critic(tmp_path / "a.step-4.pt").training["steps"] == 4


def test_cli_snapshot_every_below_one_is_one_line_and_writes_nothing(run_cli, maze_zarr,
                                                                     tmp_path):
    out = tmp_path / "run" / "m.pt"
    for argv in (["train-diffusion", maze_zarr],
                 ["train-critic", maze_zarr, "--diffusion", tmp_path / "d.pt", "--closure",
                  tmp_path / "c.json"]):
        r = run_cli(*argv, "-o", out, "--preset", "tiny", "--snapshot-every", "0")
        assert r.code == 2, r.err
        lines = [x for x in r.err.strip().splitlines() if x.strip()]
        assert len(lines) == 1 and "--snapshot-every must be >= 1" in lines[0], r.err
        assert not out.parent.exists()


def test_cli_writes_snapshots_and_refuses_a_stale_one(run_cli, maze_zarr, tmp_path):
    args = ("train-diffusion", maze_zarr, "--preset", "tiny", "--device", "cpu", "--threads",
            "1", "--steps", "4", "--snapshot-every", "2")
    r = run_cli(*args, "-o", tmp_path / "a" / "diffusion.pt")
    assert r.code == 0, r.err
    assert sorted(p.name for p in (tmp_path / "a").glob("*.step-*.pt")) == [
        "diffusion.step-2.pt", "diffusion.step-4.pt"]
    stale = tmp_path / "b" / "diffusion.step-3.pt"  # another run's, not a step of this one
    stale.parent.mkdir()
    stale.write_bytes(b"old")
    r = run_cli(*args, "-o", tmp_path / "b" / "diffusion.pt")
    assert r.code == 2 and str(stale) in r.err, r.err
    assert sorted(p.name for p in stale.parent.iterdir()) == ["diffusion.step-3.pt"]


def test_cli_a_forced_run_removes_the_old_runs_snapshots_and_any_new_run_refuses_them(
        run_cli, maze_zarr, tmp_path):
    """A new run's model replaces the old one, so the old run's snapshots must not stay
    beside it as one curve: without --force any new run (snapshotting or not) refuses them;
    with --force, those it does not rewrite are gone once it ends."""
    out = tmp_path / "diffusion.pt"
    base = ("train-diffusion", maze_zarr, "--preset", "tiny", "--device", "cpu", "--threads",
            "1", "--steps", "4", "-o", out)
    assert run_cli(*base, "--snapshot-every", "1").code == 0
    assert len(list(tmp_path.glob("diffusion.step-*.pt"))) == 4
    r = run_cli(*base, "--force", "--snapshot-every", "2")
    assert r.code == 0, r.err
    assert sorted(p.name for p in tmp_path.glob("diffusion.step-*.pt")) == [
        "diffusion.step-2.pt", "diffusion.step-4.pt"]
    for f in tmp_path.glob("diffusion.*"):  # the model and its state, not the snapshots
        if ".step-" not in f.name:
            f.unlink()
    r = run_cli(*base)  # no --snapshot-every, no --force: the old snapshots are refused
    assert r.code == 2 and "diffusion.step-2.pt" in r.err, r.err
    assert not out.exists()
    assert run_cli(*base, "--force").code == 0
    assert list(tmp_path.glob("diffusion.step-*.pt")) == []


def test_regressor_snapshots_are_the_shorter_runs_and_leave_the_final_as_it_was(tmp_path):
    """LTLDoG-R's regressor snapshots like the other trainers: its step-N snapshot is the
    N-step run's checkpoint, and snapshots leave the final checkpoint as it was."""
    from test_train_regressor import _corridor, _plan_model

    from doppler_cli.learn import train_regressor
    from doppler_cli.models.regressor import load_regressor

    data = _corridor(n_episodes=20)
    closure = build_closure(["F p1", "F p0"], ["p0", "p1"])
    plan = _plan_model(data.obs, data.action)

    def regressor(out, steps: int, **kw) -> None:
        config = train_regressor.resolve_config("tiny", {"steps": steps, "log_every": 2,
                                                         "batch_size": 16, "eval_pairs": 64})
        train_regressor.train(data, closure, plan, config, out, plan_hash="h", seed=0,
                              show_progress=False, threads=1, **kw)

    regressor(tmp_path / "a" / "regressor.pt", 4, snapshot_every=2)
    regressor(tmp_path / "b" / "regressor.pt", 4)
    regressor(tmp_path / "c" / "regressor.pt", 2)
    _same_weights(_load(tmp_path / "a" / "regressor.pt"), _load(tmp_path / "b" / "regressor.pt"))
    _same_weights(_load(tmp_path / "a" / "regressor.step-2.pt"),
                  _load(tmp_path / "c" / "regressor.pt"))
    load_regressor(tmp_path / "a" / "regressor.step-2.pt", env_id="corridor")
