"""A plan records which critic variant ranked its options, so the report keeps the episodes of
a label-reading or clipped-target critic apart from the default critic's; likewise the option
model's start conditioning and LTLDoG-R's regressor target."""

from __future__ import annotations

from types import SimpleNamespace

from doppler_cli.evaluation.metrics import method_label, paper_comparable
from doppler_cli.planning.plan_stage import (
    critic_variant_settings,
    option_model_variant_settings,
    regressor_variant_settings,
)


def _critic(option_labels=None, training=None, known_reward=None, next_formula=False):
    return SimpleNamespace(config=SimpleNamespace(option_labels=option_labels,
                                                  known_reward=known_reward,
                                                  next_formula=next_formula),
                           training=training or {})


def test_a_default_critic_adds_nothing():
    assert critic_variant_settings({"critic": _critic()}) == {}
    assert critic_variant_settings({"plan": object()}) == {}


def test_the_variants_are_named():
    got = critic_variant_settings({"critic": _critic({"regions": []}, {"target_clip": [-1, 1]})})
    assert got == {"critic_inputs": "labels", "critic_target": "clipped"}


def test_a_critic_with_a_known_reward_is_named_and_stays_the_papers_method():
    critic = _critic({"regions": []}, known_reward={"gamma": 0.997, "true_terminal": True})
    settings = {"m": 4, "zeta": 1.0, **critic_variant_settings({"critic": critic})}
    assert settings["critic_reward"] == "known"
    assert method_label("doppler", settings) == \
        "doppler (critic_inputs=labels, critic_reward=known)"
    # Algorithm 1's loss and argmax on another function class of Q: beside the paper's figure
    assert paper_comparable("doppler", settings)


def test_a_critic_that_reads_the_formula_the_option_leaves_is_named_apart():
    critic = _critic({"regions": []}, known_reward={"gamma": 0.997, "true_terminal": True},
                     next_formula=True)
    settings = {"m": 4, "zeta": 1.0, **critic_variant_settings({"critic": critic})}
    assert settings["critic_inputs"] == "labels+next"
    assert method_label("doppler", settings) == \
        "doppler (critic_inputs=labels+next, critic_reward=known)"
    assert paper_comparable("doppler", settings)


def _option_model(inpaint):
    return SimpleNamespace(model=SimpleNamespace(config=SimpleNamespace(inpaint=inpaint)))


def test_an_option_model_conditioned_on_the_start_position_only_is_named():
    assert option_model_variant_settings({"diffusion": _option_model("obs")}) == {}
    assert option_model_variant_settings({"critic": _critic()}) == {}
    settings = {"m": 4, "zeta": 0.0,
                **option_model_variant_settings({"diffusion": _option_model("position")})}
    assert settings["inpaint"] == "position"
    assert method_label("doppler-iid", settings) == "doppler-iid (inpaint=position)"
    # the paper leaves open what of s_0 conditions the options: still the paper's ablation row
    assert paper_comparable("doppler-iid", settings)


def _regressor(target):
    return SimpleNamespace(model=SimpleNamespace(config=SimpleNamespace(target=target)))


def test_a_value_regressor_is_named_and_stays_ltldog_r():
    assert regressor_variant_settings({"regressor": _regressor("classifier")}) == {}
    assert regressor_variant_settings({"plan": object()}) == {}
    settings = {"m": 1, "guide_scale": 50.0, "n_guide_steps": 10, "guide_off_last": 2,
                **regressor_variant_settings({"regressor": _regressor("value")})}
    assert settings["regressor"] == "value"
    assert method_label("ltldog-r", settings) == "ltldog-r (regressor=value)"
    # the LTLDoG reference's own construction of LTLDoG-R: beside the paper's figure
    assert paper_comparable("ltldog-r", settings)
