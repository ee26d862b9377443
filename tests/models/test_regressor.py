"""LTLDoG-R's satisfaction regressor: checkpoint round trip, refusal of another plan model,
and training labels equal to the exact finite-trace verdict (against ltl.progress)."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
import torch

from doppler_cli.errors import InputError
from doppler_cli.learn.train_regressor import final_satisfied, window_labels
from doppler_cli.ltl import build_closure, parse, progress, verdict
from doppler_cli.models.checkpoint import (
    content_hash,
    diffusion_payload,
    load_diffusion,
    save_diffusion,
)
from doppler_cli.models.diffusion import DiffusionConfig, OptionDiffusion
from doppler_cli.models.normalizer import LimitsNormalizer
from doppler_cli.models.regressor import (
    RegressorConfig,
    SatisfactionRegressor,
    load_regressor,
    regressor_payload,
    save_regressor,
)
from doppler_cli.models.rgcn import FormulaGraphs

PROPS = ("p0", "p1", "p2")


def _normalizer() -> LimitsNormalizer:
    return LimitsNormalizer(np.full(6, -2.0), np.full(6, 3.0))


def _plan(seed: int, horizon: int = 16) -> OptionDiffusion:
    torch.manual_seed(seed)
    cfg = DiffusionConfig(obs_dim=4, act_dim=2, horizon=horizon, n_diffusion_steps=4, dim=8,
                          dim_mults=(1, 2))
    return OptionDiffusion(cfg, _normalizer()).eval()


def _regressor(seed: int = 0, horizon: int = 16) -> SatisfactionRegressor:
    torch.manual_seed(seed)
    cfg = RegressorConfig(obs_dim=4, act_dim=2, horizon=horizon, n_diffusion_steps=4,
                          propositions=PROPS, dim=8, dim_mults=(1, 2), hidden=16, gnn_layers=2)
    return SatisfactionRegressor(cfg, _normalizer())


def _save_plan(path, model: OptionDiffusion, env_id: str = "maze2d-medium") -> str:
    payload = diffusion_payload(model, env_id=env_id, env_spec={}, training={}, provenance=None)
    save_diffusion(path, payload)
    return payload["content_hash"]


def _save_regressor(path, model: SatisfactionRegressor, plan_hash: str | None) -> dict:
    payload = regressor_payload(
        model, env_id="maze2d-medium", env_spec={"x": 1},
        plan={"content_hash": plan_hash, "horizon": model.config.horizon,
              "n_diffusion_steps": model.config.n_diffusion_steps},
        training={"steps": 3}, provenance={"tool": "test"})
    save_regressor(path, payload)
    return payload


# -- the model ----------------------------------------------------------------------------------
def test_logits_shape_and_per_row_formulas():
    reg = _regressor().eval()
    formulas = [parse(f, PROPS) for f in ("~p0 U p1", "F p2")]
    graphs = FormulaGraphs(formulas, PROPS).all()
    x = torch.randn(3, 6, 16)
    t = torch.tensor([0, 1, 3])
    out = reg(x, t, graphs, torch.tensor([0, 1, 0]))
    assert out.shape == (3,) and torch.isfinite(out).all()
    # rows are independent: row 2 alone gives the same logit
    alone = reg(x[2:], t[2:], graphs, torch.tensor([0]))
    torch.testing.assert_close(alone, out[2:])
    with pytest.raises(ValueError, match="x_t must be"):
        reg(torch.randn(1, 6, 8), t[:1], graphs, torch.tensor([0]))


def test_round_trip_is_bit_identical(tmp_path):
    reg = _regressor(seed=3)
    payload = _save_regressor(tmp_path / "regressor.pt", reg, "sha256:abc")
    loaded = load_regressor(tmp_path / "regressor.pt", env_id="maze2d-medium")
    assert loaded.content_hash == payload["content_hash"] == content_hash(payload)
    assert loaded.config == reg.config and loaded.plan["content_hash"] == "sha256:abc"
    assert loaded.trained_with == {"plan": "sha256:abc"}
    for key, value in reg.state_dict().items():
        assert torch.equal(loaded.model.state_dict()[key], value), key
    x, t = torch.randn(2, 6, 16), torch.tensor([0, 2])
    graphs = FormulaGraphs([parse("~p0 U p1", PROPS)], PROPS).all()
    pos = torch.zeros(2, dtype=torch.long)
    assert torch.equal(reg.eval()(x, t, graphs, pos), loaded.model(x, t, graphs, pos))
    # saving again gives the same content hash (no time or path in the hashed part)
    again = _save_regressor(tmp_path / "again.pt", reg, "sha256:abc")
    assert again["content_hash"] == payload["content_hash"]
    with pytest.raises(InputError, match="exists"):
        _save_regressor(tmp_path / "regressor.pt", reg, "sha256:abc")


def test_load_refuses_other_env_and_other_formats(tmp_path):
    _save_regressor(tmp_path / "r.pt", _regressor(), None)
    with pytest.raises(InputError, match="regressor is for env 'maze2d-medium', not 'pusht'"):
        load_regressor(tmp_path / "r.pt", env_id="pusht")
    _save_plan(tmp_path / "plan.pt", _plan(0))
    with pytest.raises(InputError, match="not a regressor checkpoint") as exc:
        load_regressor(tmp_path / "plan.pt")
    assert str(tmp_path / "plan.pt") in str(exc.value)
    (tmp_path / "junk.pt").write_bytes(b"not a checkpoint")
    with pytest.raises(InputError, match="not a readable regressor checkpoint"):
        load_regressor(tmp_path / "junk.pt")


def test_refuses_a_plan_model_it_was_not_trained_for(tmp_path):
    own = _plan(0)
    own_hash = _save_plan(tmp_path / "own.pt", own)
    _save_plan(tmp_path / "other.pt", _plan(1))  # same shape, other weights
    _save_plan(tmp_path / "short.pt", _plan(0, horizon=8))
    _save_plan(tmp_path / "pusht.pt", own, env_id="pusht")
    _save_regressor(tmp_path / "r.pt", _regressor(), own_hash)
    reg = load_regressor(tmp_path / "r.pt")
    reg.check_plan(load_diffusion(tmp_path / "own.pt"))  # its own: accepted
    with pytest.raises(InputError, match="trained for plan model") as exc:
        reg.check_plan(load_diffusion(tmp_path / "other.pt"))
    assert str(tmp_path / "r.pt") in str(exc.value)
    with pytest.raises(InputError, match="horizon 16"):
        reg.check_plan(load_diffusion(tmp_path / "short.pt"))
    with pytest.raises(InputError, match="'pusht'"):
        reg.check_plan(load_diffusion(tmp_path / "pusht.pt"))


def test_the_planner_refuses_a_mismatched_plan_model(tmp_path):
    from doppler_cli.planning.methods import get_method, load_models

    run = tmp_path / "run"
    run.mkdir()
    own_hash = _save_plan(tmp_path / "own.pt", _plan(0))
    _save_plan(run / "plan.pt", _plan(1))
    _save_regressor(run / "regressor.pt", _regressor(), own_hash)
    method = get_method("ltldog-r")
    # Refused when the run folder is loaded, before any decision: the regressor names the
    # content hash of the plan model it was trained on.
    with pytest.raises(InputError, match="trained for plan model") as err:
        load_models(run, method.requires, env_id="maze2d-medium")
    assert str(run / "regressor.pt") in str(err.value)


# -- labels -------------------------------------------------------------------------------------
TASKS = ["~p0 U p1", "F p2", "G ~p0", "~p2 U (p1 & (~p0 U p2))", "X p1", "p1 U p2",
         "G (~p0 & ~p1)", "F p0 & F p1"]


def _closure():
    return build_closure(TASKS, list(PROPS))


def _reference(formula, sequence) -> bool:
    """Step-by-step progression on each label after the first, then the final verdict."""
    phi = formula
    for props in sequence[1:]:
        phi = progress(phi, props)
    return verdict(phi, final=True) == "satisfied"


def _assign(closure, sequence) -> np.ndarray:
    return np.asarray([closure.assignment_index(s) for s in sequence], dtype=np.int64)


@pytest.mark.parametrize("task, sequence, expected", [
    ("~p0 U p1", [{"p0"}, set(), {"p1"}], True),      # row 0's label is not counted again
    ("~p0 U p1", [set(), {"p0"}, {"p1"}], False),     # p0 before p1
    ("~p0 U p1", [set(), set(), set()], False),       # pending Until fails at the end
    ("G ~p0", [{"p0"}, set(), set()], True),          # G holds at the end of a finite run
    ("G ~p0", [set(), set(), {"p0"}], False),
    ("F p2", [set(), {"p2"}, set()], True),
    # φ is judged on the trace from row 1 on: X p1 asks for p1 at row 2
    ("X p1", [set(), set(), {"p1"}], True),
    ("X p1", [set(), {"p1"}, set()], False),
    ("~p2 U (p1 & (~p0 U p2))", [set(), {"p1"}, set(), {"p2"}], True),
    ("~p2 U (p1 & (~p0 U p2))", [set(), {"p1"}, {"p0"}, {"p2"}], False),
    ("~p2 U (p1 & (~p0 U p2))", [set(), {"p1"}, set(), set()], False),  # p2 still owed
])
def test_labels_are_the_exact_finite_trace_verdict(task, sequence, expected):
    closure = _closure()
    seq = [frozenset(s) for s in sequence]
    assert _reference(parse(task, PROPS), seq) is expected
    row = closure.index(task)
    got = window_labels(closure, _assign(closure, seq), np.array([0]), np.array([row]),
                        horizon=len(seq))
    assert got.tolist() == [expected]


def test_labels_match_progression_on_every_short_sequence():
    closure = _closure()
    assignments = closure.assignments
    rows = np.nonzero(~closure.terminal)[0]
    horizon = 4
    sequences = list(itertools.product(range(len(assignments)), repeat=horizon))
    # one long "episode" holding every sequence back to back; windows start at each block
    assign = np.concatenate([np.asarray(s) for s in sequences])
    starts = np.arange(len(sequences)) * horizon
    ok = final_satisfied(closure)
    for r in rows:
        got = window_labels(closure, assign, starts, np.full(len(starts), r), horizon, ok)
        want = [_reference(closure.formulas[r], [assignments[a] for a in s]) for s in sequences]
        assert got.tolist() == want, str(closure.formulas[r])


def test_final_satisfied_table():
    closure = _closure()
    ok = final_satisfied(closure)
    assert ok[closure.true_index] and not ok[closure.false_index]
    assert ok[closure.index("G ~p0")] and not ok[closure.index("F p2")]
