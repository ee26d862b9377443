"""Each training setting is declared once, on its config dataclass: the trainers' click
options, their help (with the presets' values) and the overrides come from that declaration."""

from __future__ import annotations

import dataclasses

import click
import pytest

from doppler_cli.commands.train_critic import train_critic_command
from doppler_cli.commands.train_diffusion import train_diffusion_command
from doppler_cli.commands.train_regressor import train_regressor_command
from doppler_cli.errors import InputError
from doppler_cli.learn import critic_config, diffusion_config, regressor_config
from doppler_cli.learn.settings import (
    flag_of,
    parse_overrides,
    preset_note,
    resolve,
    setting,
    settings_of,
)

TRAINERS = [
    (train_diffusion_command, diffusion_config.TrainConfig, diffusion_config.PRESETS),
    (train_critic_command, critic_config.CriticTrainConfig, critic_config.PRESETS),
    (train_regressor_command, regressor_config.RegressorTrainConfig, regressor_config.PRESETS),
]


@pytest.mark.parametrize("command,config_cls,presets", TRAINERS)
def test_every_declared_setting_is_an_option_with_its_help(command, config_cls, presets):
    options = {p.name: p for p in command.params if isinstance(p, click.Option)}
    for f, s in settings_of(config_cls):
        if not s.cli:
            assert f.name not in options
            continue
        opt = options[f.name]
        assert flag_of(f, s) in opt.opts
        assert opt.help.startswith(s.help)
        for name, values in presets.items():  # the help shows every preset's value
            value = values.get(f.name, f.default)
            if value is not None and len({repr(v.get(f.name, f.default))
                                          for v in presets.values()}) > 1:
                assert f" {name} " in opt.help


@pytest.mark.parametrize("command,config_cls,presets", TRAINERS)
def test_every_config_field_is_declared(command, config_cls, presets):
    declared = {f.name for f, _ in settings_of(config_cls)}
    assert declared == {f.name for f in dataclasses.fields(config_cls)}


def test_the_existing_flag_names_stay():
    flags = {o for p in train_diffusion_command.params for o in getattr(p, "opts", [])}
    assert {"--mults", "--n-diffusion-steps", "--cross-episodes", "--inpaint"} <= flags
    flags = {o for p in train_critic_command.params for o in getattr(p, "opts", [])}
    secondary = {o for p in train_critic_command.params
                 for o in getattr(p, "secondary_opts", [])}
    assert {"--n-targets", "--option-dims", "--shared-encoder", "--task-reward-phase"} <= flags
    assert {"--separate-encoders", "--no-option-actions"} <= secondary
    flags = {o for p in train_regressor_command.params for o in getattr(p, "opts", [])}
    assert {"--dim-mults", "--balance", "--candidates"} <= flags
    assert "--gnn-hidden" not in flags  # declared without a flag


@dataclasses.dataclass(frozen=True)
class _Toy:
    steps: int = setting("Optimizer steps.", minimum=1)
    sizes: tuple[int, ...] = setting("Widths.", kind="sizes", example="8,8", default=(4,))
    on: bool = setting("A flag.", kind="flag", default=False)
    decay: float = setting("Weight decay.", kind="float", default=0.0)


_TOY_PRESETS = {"tiny": {"steps": 2}, "small": {"steps": 20}}


def test_one_declaration_is_a_flag_a_preset_note_and_an_override():
    assert preset_note(_Toy, _TOY_PRESETS, "steps") == "(preset: tiny 2 / small 20)"
    assert preset_note(_Toy, _TOY_PRESETS, "decay") == "(default 0)"
    over = parse_overrides(_Toy, {"steps": None, "sizes": "8,16", "on": False, "decay": 0.1})
    assert over == {"steps": None, "sizes": (8, 16), "on": None, "decay": 0.1}
    cfg = resolve(_Toy, _TOY_PRESETS, "tiny", over)
    assert cfg == _Toy(steps=2, sizes=(8, 16), on=False, decay=0.1)
    with pytest.raises(InputError, match="--steps must be >= 1, got 0"):
        resolve(_Toy, _TOY_PRESETS, "tiny", {"steps": 0})
    with pytest.raises(InputError, match="--sizes: expected positive integers like 8,8"):
        parse_overrides(_Toy, {"sizes": "8,-1"})
