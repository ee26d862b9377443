"""Shared fixtures: one torch thread for every test, and the CLI run in-process with stdout
and stderr captured separately."""

from __future__ import annotations

from dataclasses import dataclass

import pytest

from doppler_cli.cli import main


@pytest.fixture(autouse=True)
def one_thread():
    """One torch thread: fast and deterministic on the shared 2-core machines (these models
    are small, so more threads only contend with the other jobs for the cores)."""
    import torch  # here, not at the top: the LTL tests never need it

    old = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(old)


@pytest.fixture(scope="session")
def gl() -> None:
    """Off-screen OpenGL for MuJoCo rendering; the test is skipped on a machine without it."""
    from doppler_cli.envs.rendering import ensure_gl
    from doppler_cli.errors import WorkError

    try:
        ensure_gl()
    except WorkError as e:  # pragma: no cover - machines without off-screen GL
        pytest.skip(str(e))


@dataclass
class Result:
    code: int
    out: str
    err: str


@pytest.fixture
def run_cli(capsys: pytest.CaptureFixture[str]):
    """Call `doppler ARGS...` in-process; returns exit code, stdout and stderr."""

    def run(*args: str) -> Result:
        capsys.readouterr()
        code = main([str(a) for a in args])
        cap = capsys.readouterr()
        return Result(code, cap.out, cap.err)

    return run
