"""One thin module per stage; COMMANDS lists the stages that really work, in help order."""

from __future__ import annotations

from doppler_cli.commands.diff import diff_command

COMMANDS = [diff_command]
