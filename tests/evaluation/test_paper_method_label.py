"""Which rows are the paper's methods: a row's label names every setting that differs from the
method's deployment defaults, and only the paper's method (up to the settings the paper
leaves open, or the reference protocol behind a baseline's published figure) stands beside
the paper's figures (DESIGN §7)."""

from __future__ import annotations

from doppler_cli.evaluation.metrics import method_label, paper_comparable
from doppler_cli.planning.methods import get_method


def test_the_paper_method_at_its_defaults_is_comparable():
    assert method_label("doppler", {"m": 4, "zeta": 1.0}) == "doppler"
    assert paper_comparable("doppler", {"m": 4, "zeta": 1.0})


def test_zeta_is_named_but_stays_beside_the_paper():
    assert method_label("doppler", {"m": 4, "zeta": 0.5}) == "doppler (zeta=0.5)"
    assert paper_comparable("doppler", {"m": 4, "zeta": 0.5})


def test_another_rule_or_m_is_an_extra_row():
    assert method_label("doppler", {"m": 4, "zeta": 1.0, "select": "progress"}) == \
        "doppler (select=progress)"
    assert not paper_comparable("doppler", {"m": 4, "zeta": 1.0, "select": "progress"})
    assert not paper_comparable("doppler", {"m": 8, "zeta": 1.0})


def test_the_reference_execution_of_a_baseline_is_named_and_comparable():
    settings = {"m": 1, "open_loop_steps": "limit"}
    assert method_label("diffuser", settings) == "diffuser (open_loop_steps=limit)"
    assert paper_comparable("diffuser", settings)
    assert method_label("diffuser", {"m": 1, "open_loop_steps": "plan"}) == "diffuser"


def test_a_baselines_guidance_scale_is_named_and_comparable():
    """LTLDoG's guidance scale re-derived for our score's units (plan --guide-scale) is a
    value the reference set for its own units: named, and beside the baseline's figure."""
    for method, key in (("ltldog-s", "scale"), ("ltldog-r", "guide_scale")):
        settings = {**get_method(method).settings(4, 1.0), key: 1.0}
        assert method_label(method, settings) == f"{method} ({key}=1)"
        assert paper_comparable(method, settings)
    assert not paper_comparable("ltldog-s", {**get_method("ltldog-s").settings(4, 1.0),
                                             "precision": "bfloat16"})


def test_a_lower_precision_sampler_is_an_extra_row():
    """bfloat16 denoising changes the samples' floats: its row is named and stands apart
    until validation shows it plans as float32 does."""
    settings = {"m": 4, "zeta": 1.0, "precision": "bfloat16"}
    assert method_label("doppler", settings) == "doppler (precision=bfloat16)"
    assert not paper_comparable("doppler", settings)
    assert method_label("doppler", {"m": 4, "zeta": 1.0, "precision": "float32"}) == "doppler"


def test_a_critic_variant_is_named_and_stays_the_papers_method():
    """A critic that reads the options' labels, or was trained on clipped targets, is
    Algorithm 1 with another network input or target: named, beside the paper's figures."""
    settings = {"m": 4, "zeta": 1.0, "critic_inputs": "labels", "critic_target": "clipped"}
    assert method_label("doppler", settings) == \
        "doppler (critic_inputs=labels, critic_target=clipped)"
    assert paper_comparable("doppler", settings)
