"""One thin module per stage; COMMANDS lists the stages that really work, in help order."""

from __future__ import annotations

from doppler_cli.commands.closure import closure_command
from doppler_cli.commands.collect import collect_command
from doppler_cli.commands.diff import diff_command
from doppler_cli.commands.export import export_command
from doppler_cli.commands.label import label_command
from doppler_cli.commands.ltl_sample import ltl_sample_command
from doppler_cli.commands.merge import merge_command
from doppler_cli.commands.methods import methods_command
from doppler_cli.commands.plan import plan_command
from doppler_cli.commands.report import report_command
from doppler_cli.commands.rollout import rollout_command
from doppler_cli.commands.task_sets import tasks_command
from doppler_cli.commands.train_critic import train_critic_command
from doppler_cli.commands.train_diffusion import train_diffusion_command
from doppler_cli.commands.train_regressor import train_regressor_command

# Pipeline order: data, tasks, learning, then tools.
COMMANDS = [
    collect_command,
    label_command,
    ltl_sample_command,
    tasks_command,
    closure_command,
    train_diffusion_command,
    train_critic_command,
    train_regressor_command,
    plan_command,
    rollout_command,
    merge_command,
    export_command,
    report_command,
    diff_command,
    methods_command,
]
