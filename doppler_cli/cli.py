"""The `doppler` console script: a click group with one thin command per stage.

Conventions (DESIGN §2): data on stdout, logs and progress on stderr; exit 0 on success,
1 when the work failed, 2 for bad usage or input with a one-line `doppler: error: ...`;
`--debug` shows tracebacks.
"""

from __future__ import annotations

import os
import sys

import click

from doppler_cli import __version__
from doppler_cli.commands import COMMANDS
from doppler_cli.console import State, err_console, set_invocation
from doppler_cli.errors import DopplerError


@click.group(context_settings={"help_option_names": ["-h", "--help"], "max_content_width": 100})
@click.version_option(__version__, "--version", prog_name="doppler", message="%(prog)s %(version)s")
@click.option("--debug", is_flag=True, help="Show full tracebacks and debug logs on stderr.")
@click.option(
    "--seed",
    type=int,
    default=None,
    help="Default seed for every stage that draws random numbers (a stage's own --seed wins).",
)
@click.pass_context
def cli(ctx: click.Context, debug: bool, seed: int | None) -> None:
    """doppler: LTL instructions -> plans from offline robot data (DOPPLER, ICRA 2025).

    Stages read and write artifacts (zarr/HDF5 datasets, JSON, JSON lines) and chain in
    shell pipelines; see `doppler COMMAND --help` for each one.
    """
    ctx.obj = State(debug=debug, seed=seed)


for _command in COMMANDS:
    cli.add_command(_command)


def main(argv: list[str] | None = None) -> int:
    """Entry point: run the CLI and map errors to exit codes and one-line messages."""
    debug = "--debug" in (argv if argv is not None else sys.argv[1:])
    set_invocation(["doppler", *(argv if argv is not None else sys.argv[1:])])
    try:
        # Without standalone mode click *returns* the code of a command's Exit instead of
        # raising it (`doppler diff` exits 1 that way).
        rv = cli.main(args=argv, prog_name="doppler", standalone_mode=False)
    except click.exceptions.Exit as e:
        return int(e.exit_code)
    except click.Abort:
        err_console().print("doppler: aborted", style="red", highlight=False)
        return 130
    except click.UsageError as e:
        hint = f" (try 'doppler {e.ctx.command_path.split(' ', 1)[-1]} --help')" if e.ctx else ""
        _error(f"{e.format_message()}{hint}" if e.ctx and e.ctx.parent else e.format_message())
        return 2
    except click.ClickException as e:
        _error(e.format_message())
        return e.exit_code
    except DopplerError as e:
        if debug:
            err_console().print_exception()
        _error(str(e))
        return e.exit_code
    except BrokenPipeError:
        # `doppler plan ... | head` closes stdout early: not an error of ours.
        return _broken_pipe()
    except SystemExit:
        # click catches EPIPE itself, wraps stdout in a flush-pacifying wrapper and exits 1;
        # a reader that stopped early (`| head`) is not a failure of the stage.
        if type(sys.stdout).__name__ == "_PacifyFlushWrapper":
            return _broken_pipe()
        raise
    except KeyboardInterrupt:
        err_console().print("doppler: interrupted", style="red", highlight=False)
        return 130
    except OSError as e:
        # The environment failed (permission, disk, a path that is not what it should be):
        # say what happened to which file, not "internal error" (exit 1: the work failed).
        if debug:
            err_console().print_exception()
        _error(_os_error_message(e))
        return 1
    except Exception as e:  # noqa: BLE001 - the last line of defence prints one line
        if debug:
            err_console().print_exception()
        _error(f"internal error: {type(e).__name__}: {e} (rerun with --debug for the traceback)")
        return 1
    return rv if isinstance(rv, int) else 0


def _os_error_message(e: OSError) -> str:
    """``<file>: <reason>`` for an OSError, naming an output rather than its temporary."""
    from doppler_cli.artifacts.atomic import output_of_temporary

    reason = e.strerror or str(e) or type(e).__name__
    names = [output_of_temporary(os.fsdecode(n) if isinstance(n, (str, bytes, os.PathLike))
                                 else str(n)) for n in (e.filename, e.filename2) if n is not None]
    return f"{' -> '.join(names)}: {reason}" if names else reason


def _broken_pipe() -> int:
    # Point stdout at /dev/null so the interpreter's final flush cannot raise again.
    devnull = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(devnull, sys.__stdout__.fileno())
    except (OSError, AttributeError, ValueError):
        pass
    finally:
        os.close(devnull)
    return 0


def _error(message: str) -> None:
    # One line, no markup interpretation: file names may contain brackets.
    print(f"doppler: error: {message}", file=sys.stderr)


if __name__ == "__main__":
    sys.exit(main())
