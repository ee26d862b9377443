"""The CLI contract of DESIGN §2: exit codes, one-line errors, data on stdout only."""

from __future__ import annotations

import subprocess
import sys

from doppler_cli import __version__


def test_version(run_cli):
    r = run_cli("--version")
    assert r.code == 0
    assert r.out.strip() == f"doppler {__version__}"


def test_help_lists_registered_stages(run_cli):
    r = run_cli("--help")
    assert r.code == 0
    for name in ("ltl-sample", "closure", "diff"):
        assert name in r.out


def test_every_command_documents_every_flag(run_cli):
    from doppler_cli.cli import cli

    for name, command in cli.commands.items():
        assert command.help, f"{name} has no help text"
        for param in command.params:
            if param.param_type_name == "option":
                assert param.help, f"{name} {param.opts} has no help"


def test_unknown_command_is_usage_error(run_cli):
    r = run_cli("no-such-stage")
    assert r.code == 2
    assert r.out == ""
    assert r.err.startswith("doppler: error:")
    assert len(r.err.strip().splitlines()) == 1


def test_console_script_runs_as_subprocess():
    res = subprocess.run(
        [sys.executable, "-m", "doppler_cli.cli", "--version"], capture_output=True, text=True
    )
    assert res.returncode == 0
    assert res.stdout.strip() == f"doppler {__version__}"


def test_shard_option_parsing_and_slurm_defaults():
    import pytest

    from doppler_cli.commands._options import parse_shard, shard_from_environment
    from doppler_cli.errors import InputError

    assert parse_shard("3/8") == (3, 8)
    for bad in ("8/8", "1/0", "a/b", "-1/4"):
        with pytest.raises(InputError):
            parse_shard(bad)
    assert shard_from_environment({}) is None
    env = {"SLURM_ARRAY_TASK_ID": "5", "SLURM_ARRAY_TASK_COUNT": "8", "SLURM_ARRAY_TASK_MIN": "1"}
    assert shard_from_environment(env) == (4, 8)


def test_a_reader_that_stops_early_is_not_an_error():
    # `doppler ltl-sample ... | head -0`: the pipe is closed before the stage writes. click
    # itself would turn the EPIPE into a silent exit 1.
    proc = subprocess.Popen(
        [sys.executable, "-c", "import sys; from doppler_cli.cli import main; sys.exit(main())",
         "ltl-sample", "--n", "5", "--seed", "0"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    assert proc.stdout is not None
    proc.stdout.close()
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 0, err.decode()
    assert b"error" not in err.lower() and b"Traceback" not in err
