"""``bench/candidate_diversity.py`` (the diversity of M candidates from one decision state)
against its definitions: the cosine of identical / opposite / orthogonal paths, heading sectors
and maze cells of known points, a set that ends together, the data windows' radius and spacing,
the stratified decision states, the variants' noise scale and inpainting (restored after), and
the same JSON for the same seed end to end."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch
from bench_scripts import load_bench

from doppler_cli.cli import main as cli
from doppler_cli.errors import InputError
from doppler_cli.models.checkpoint import load_diffusion

ENV = "maze2d-medium"
H = 16


B = load_bench("candidate_diversity")


def _line(start, direction, h=5) -> np.ndarray:
    """A straight (h, 2) path from ``start`` moving ``direction`` per row."""
    return np.asarray(start, float) + np.arange(h)[:, None] * np.asarray(direction, float)


def test_cosine_of_identical_opposite_and_orthogonal_paths():
    far = (100.0, 100.0)
    same = np.stack([_line(far, (1, 0)), _line(far, (1, 0))])
    opposite = np.stack([_line(far, (1, 0)), _line(far, (-1, 0))])
    orthogonal = np.stack([_line(far, (1, 0)), _line(far, (0, 1))])
    assert B.mean_pairwise_cosine(same) == pytest.approx(1.0)
    assert B.mean_pairwise_cosine(opposite) == pytest.approx(-1.0)
    assert B.mean_pairwise_cosine(orthogonal) == pytest.approx(0.0, abs=1e-12)
    # without the shift to the start, a far start makes any two paths look alike
    assert B.mean_pairwise_cosine(opposite, relative=False) > 0.99


def test_headings_cells_and_a_set_that_ends_together():
    disp = np.array([[1, 0], [0, 1], [-1, 0], [0, -1], [1, 1], [0.01, 0.0]], float)
    assert B.heading_classes(disp).tolist() == [0, 2, 4, 6, 1, -1]
    # cell i spans [i - 0.7, i + 0.3): 0.29 is in cell 0, 0.31 in cell 1
    ends = np.array([[[0, 0], [0.29, 0.29]], [[0, 0], [0.31, 0.29]], [[0, 0], [0.29, 0.2]]])
    assert B.end_cells(ends) == 2
    together = np.stack([_line((1, 1), (0.1, 0))] * 4)
    m = B.set_metrics(np.concatenate([together, np.zeros_like(together)], axis=-1), 0.5,
                      velocity=np.zeros(2))
    assert m["together"] == 1.0 and m["end_dist"] == 0.0 and m["cells"] == 1
    assert m["headings"] == 1 and m["disp"] == pytest.approx(0.4)
    assert m["step"] == pytest.approx(0.1) and m["vel_gap"] == 0.0
    apart = np.stack([_line((1, 1), d) for d in ((0.2, 0), (-0.2, 0), (0, 0.2), (0, -0.2))])
    m = B.set_metrics(np.concatenate([apart, np.ones_like(apart)], axis=-1), 0.5,
                      velocity=np.zeros(2))
    assert m["together"] == 0.0 and m["headings"] == 4
    assert m["end_dist"] == pytest.approx((4 * 0.8 * np.sqrt(2) + 2 * 1.6) / 6)
    assert m["vel_gap"] == pytest.approx(np.sqrt(2))


def test_data_sets_match_radius_velocity_and_spacing():
    n = 400
    obs = np.zeros((n, 4))
    obs[:, 0] = np.arange(n) % 100 * 0.01  # the same 100 positions, four passes
    obs[:, 2] = np.where(np.arange(n) < 200, 1.0, -1.0)
    starts = np.arange(n - H + 1)
    state = np.array([[0.5, 0.0, 1.0, 0.0]])
    (pos_only,) = B.data_sets(obs, starts, state, horizon=H, m=4, radius=0.05, vel_tol=None,
                              pos_dims=(0, 1), vel_dims=(2, 3), seed=0)
    assert pos_only is not None and pos_only.shape == (4, H, 4)
    assert np.all(np.abs(pos_only[:, 0, 0] - 0.5) < 0.05)
    # one window per pass: the only way to get four, H rows apart
    (with_vel,) = B.data_sets(obs, starts, state, horizon=H, m=4, radius=0.05, vel_tol=0.5,
                              pos_dims=(0, 1), vel_dims=(2, 3), seed=0)
    assert with_vel is None  # only the first two passes move at +1
    picked = B.spaced_pick(np.arange(100), 3, 40, np.random.default_rng(0))
    assert len(picked) <= 3 and all(abs(a - b) >= 40 for a in picked for b in picked if a != b)


def _plan_file(path: Path, n_episodes: int = 6) -> Path:
    lines = [json.dumps({"provenance": {}})]
    for e in range(n_episodes):
        states = [[float(e), float(k), 0.0, 0.0] for k in range(10)]
        lines.append(json.dumps({"states": states, "decision_steps": [0, 3, 6]}))
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")
    return path


def test_decision_states_are_stratified_and_seeded(tmp_path):
    plans = _plan_file(tmp_path / "plans.jsonl")
    states, first = B.decision_states(str(plans), 6, 0)
    assert first.tolist() == [True] * 3 + [False] * 3
    assert np.all(states[first][:, 1] == 0) and np.all(np.isin(states[~first][:, 1], [3, 6]))
    again, _ = B.decision_states(str(plans), 6, 0)
    assert np.array_equal(states, again)
    with pytest.raises(InputError):
        B.decision_states(str(plans), 14, 0)  # 7 first decisions asked, 6 episodes


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    """A collected dataset, a tiny option model of H rows on it, and a plan file of its
    states."""
    old = torch.get_num_threads()
    torch.set_num_threads(1)
    d = tmp_path_factory.mktemp("candidate_diversity")
    try:
        assert cli(["collect", "--env", ENV, "--steps", "2000", "--seed", "0", "-o",
                    str(d / "data.zarr")]) == 0
        assert cli(["train-diffusion", str(d / "data.zarr"), "-o", str(d / "diffusion.pt"),
                    "--preset", "tiny", "--horizon", str(H), "--steps", "4", "--batch-size",
                    "8", "--threads", "1"]) == 0
    finally:
        torch.set_num_threads(old)
    from doppler_cli.learn.data import load_training_data

    obs = load_training_data(d / "data.zarr").obs
    lines = [json.dumps({"provenance": {}})]
    for e in range(4):
        rows = obs[e * 300:e * 300 + 40].tolist()
        lines.append(json.dumps({"states": rows, "decision_steps": [0, 15, 30]}))
    (d / "plans.jsonl").write_text("\n".join(lines) + "\n", encoding="utf-8")
    return d


def test_variants_scale_the_noise_and_inpaint_the_position_only(tiny):
    model = load_diffusion(tiny / "diffusion.pt").model
    std, mask = list(model.std), model.mask.clone()
    states, _ = B.decision_states(str(tiny / "plans.jsonl"), 4, 0)
    act = model.config.act_dim
    with B.variant_model(model, temp=1.5, inpaint="position"):
        assert model.std == pytest.approx([s * 1.5 for s in std])
        assert model.mask[0, :, 0].nonzero().flatten().tolist() == list(
            model.config.position_channels)
    assert model.std == std and torch.equal(model.mask, mask)
    iid = B.candidates(model, states, "iid", m=3, zeta=1.0, seed=0)
    assert np.allclose(iid[:, :, 0, act:], states[:, None], atol=1e-5)  # the whole start obs
    assert np.array_equal(iid, B.candidates(model, states, "iid", m=3, zeta=1.0, seed=0))
    pos = B.candidates(model, states, "iid:inpaint=position", m=3, zeta=1.0, seed=0)
    pch = list(model.config.position_channels)
    assert np.allclose(pos[:, :, 0, pch], states[:, None, :2], atol=1e-5)
    assert not np.allclose(pos[:, :, 0, act + 2:], states[:, None, 2:], atol=1e-3)
    with pytest.raises(InputError):
        B.parse_variant("iid:temp=0")


def test_main_writes_the_same_json_for_the_same_seed(tiny, capsys):
    args = ["--diffusion", str(tiny / "diffusion.pt"), "--plans", str(tiny / "plans.jsonl"),
            "--dataset", str(tiny / "data.zarr"), "--states", "6", "--radius", "1.0",
            "--variant", "iid", "--variant", "diverse:temp=1.2", "--seed", "3"]
    outs = []
    for _ in range(2):
        assert B.main(args) == 0
        outs.append(capsys.readouterr().out)
    assert outs[0] == outs[1]
    rows = json.loads(outs[0])["rows"]
    assert set(rows) == {"iid", "diverse:temp=1.2", "data-pos", "data-pos-vel"}
    assert rows["iid"]["all"]["n_sets"] == 6 and rows["iid"]["start"]["n_sets"] == 3
    assert 0 <= rows["iid"]["all"]["together"]["mean"] <= 1
