"""Atomic writers after the worst: a writer killed with SIGKILL (its temporary is removed by
the next write of that output, a live writer's never is), and environment failures (one line
naming the output, exit 1, no hidden temporary in the message)."""

from __future__ import annotations

import errno
import os
import signal
import socket
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from doppler_cli.artifacts import atomic
from doppler_cli.artifacts.atomic import (
    atomic_output,
    atomic_write_text,
    output_of_temporary,
    remove_stale_temporaries,
)
from doppler_cli.cli import main
from doppler_cli.errors import WorkError


def _hidden(d: Path) -> list[str]:
    return sorted(p.name for p in d.iterdir() if p.name.startswith("."))


def _dead_pid() -> int:
    p = subprocess.Popen([sys.executable, "-c", "pass"])
    p.wait()
    return p.pid


def _temp_name(out: Path, tag: str, pid: int, host: str | None = None) -> Path:
    host = host if host is not None else atomic._host_tag()
    return out.with_name(f".{out.name}.{tag}-{host}-{pid}-0123abcd")


# -- kill -9 ---------------------------------------------------------------------------------
def test_a_killed_writer_leaves_a_temporary_that_the_next_write_removes(tmp_path: Path) -> None:
    out = tmp_path / "a.zarr"
    script = textwrap.dedent(f"""
        import sys, time
        from doppler_cli.artifacts.atomic import atomic_output
        with atomic_output({str(out)!r}, is_dir=True) as tmp:
            (tmp / "chunk").write_bytes(b"x" * 4096)
            print("ready", flush=True)
            time.sleep(60)
    """)
    writer = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, text=True)
    try:
        assert writer.stdout.readline().strip() == "ready"
        left = _hidden(tmp_path)
        assert len(left) == 1 and left[0].startswith(".a.zarr.tmp-")
        # While the writer lives, another write of the same output leaves its temporary be.
        assert remove_stale_temporaries(out) == []
        assert _hidden(tmp_path) == left
    finally:
        writer.send_signal(signal.SIGKILL)
        writer.wait()
    assert _hidden(tmp_path) == left  # SIGKILL: nothing cleaned up
    with atomic_output(out, is_dir=True) as tmp:
        (tmp / "chunk").write_bytes(b"y")
    assert _hidden(tmp_path) == []
    assert (out / "chunk").read_bytes() == b"y"


def test_only_dead_writers_of_this_host_and_this_output_are_removed(tmp_path: Path) -> None:
    out = tmp_path / "m.pt"
    dead, live = _dead_pid(), os.getppid()
    doomed = [_temp_name(out, "tmp", dead), out.with_name(_temp_name(out, "tmp", dead).name
                                                           + ".stage-xyz")]
    kept = [
        _temp_name(out, "tmp", live),                          # a live process's
        _temp_name(out, "tmp", os.getpid()),                   # our own
        _temp_name(out, "tmp", dead, host="ffffff" if atomic._host_tag() != "ffffff"
                   else "000000"),                             # another host's
        _temp_name(tmp_path / "other.pt", "tmp", dead),        # another output's
        out.with_name(f".{out.name}.tmp-0123abcd"),            # no owner recorded
        out.with_name("m.pt.tmp-keep"),                        # not hidden: a user's file
    ]
    doomed[1].mkdir()
    (doomed[1] / "f").write_text("x")
    for p in [doomed[0], *kept]:
        p.write_text("x")
    atomic_write_text(out, "new")
    assert out.read_text() == "new"
    for p in doomed:
        assert not p.exists(), p
    for p in kept:
        assert p.exists(), p


def test_a_kill_between_the_two_renames_of_a_replace_is_repaired(tmp_path: Path) -> None:
    # --force moves the old output aside, then renames the new one in: killed in between,
    # only the aside copy holds the output, and the next write puts it back first.
    out = tmp_path / "d"
    old = _temp_name(out, "old", _dead_pid())
    old.mkdir()
    (old / "f").write_text("old")
    with pytest.raises(Exception, match="exists"):
        atomic_write_text(out, "new")
    assert (out / "f").read_text() == "old"
    assert _hidden(tmp_path) == []


# -- environment failures ---------------------------------------------------------------------
def test_output_under_a_regular_file(tmp_path: Path) -> None:
    (tmp_path / "blocker").write_text("a file, not a directory")
    out = tmp_path / "blocker" / "x.json"
    with pytest.raises(WorkError) as err:
        atomic_write_text(out, "{}")
    msg = str(err.value)
    assert msg.startswith(f"cannot write {out}: ") and ".tmp-" not in msg


@pytest.mark.parametrize(("code", "reason"), [(errno.ENOSPC, "No space left on device"),
                                              (errno.EACCES, "Permission denied"),
                                              (errno.EROFS, "Read-only file system")])
def test_write_failures_name_the_output(tmp_path: Path, code: int, reason: str) -> None:
    out = tmp_path / "a.txt"
    with pytest.raises(WorkError) as err, atomic_output(out) as tmp:
        raise OSError(code, os.strerror(code), str(tmp))
    assert str(err.value) == f"cannot write {out}: {reason}"
    assert _hidden(tmp_path) == [] and not out.exists()
    with pytest.raises(WorkError) as err, atomic_output(out) as tmp:
        tmp.write_text("x")
        raise OSError(code, os.strerror(code))  # a failed write(2) names no file
    assert str(err.value) == f"cannot write {out}: {reason}"


def test_an_unrelated_oserror_inside_the_block_is_not_blamed_on_the_output(tmp_path: Path
                                                                           ) -> None:
    with pytest.raises(FileNotFoundError), atomic_output(tmp_path / "a.txt"):
        open(tmp_path / "missing-input.txt")  # noqa: SIM115 - raises before anything opens
    assert _hidden(tmp_path) == []


def test_output_of_temporary() -> None:
    assert output_of_temporary(f"runs{os.sep}.x.zarr.tmp-abc123-77-0123abcd") == \
        f"runs{os.sep}x.zarr"
    assert output_of_temporary(".m.pt.tmp-abc123-77-0123abcd") == "m.pt"
    assert output_of_temporary("runs/plain.json") == "runs/plain.json"


def _errors(capsys: pytest.CaptureFixture[str]) -> list[str]:
    return capsys.readouterr().err.strip().splitlines()


def test_cli_reports_environment_failures_on_one_line(tmp_path: Path, capsys, monkeypatch
                                                      ) -> None:
    tasks = tmp_path / "tasks.txt"
    tasks.write_text("~p0 U p1\n", encoding="utf-8")
    (tmp_path / "blocker").write_text("x")
    out = tmp_path / "blocker" / "closure.json"
    assert main(["closure", str(tasks), "--env", "maze2d-medium", "-o", str(out)]) == 1
    (line,) = _errors(capsys)
    assert line.startswith(f"doppler: error: cannot write {out}: ")
    assert "internal error" not in line and "--debug" not in line and ".tmp-" not in line

    def full(self, *args, **kwargs):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(Path, "write_text", full)
    out = tmp_path / "closure.json"
    assert main(["closure", str(tasks), "--env", "maze2d-medium", "-o", str(out)]) == 1
    assert _errors(capsys) == [f"doppler: error: cannot write {out}: No space left on device"]
    assert _hidden(tmp_path) == [] and not out.exists()


def test_cli_last_line_of_defence_names_the_file_not_the_temporary(monkeypatch, capsys) -> None:
    hidden = os.path.join("runs", ".x.zarr.tmp-abc123-77-0123abcd")

    def denied(*args, **kwargs):
        raise PermissionError(errno.EACCES, os.strerror(errno.EACCES), hidden)

    monkeypatch.setattr("doppler_cli.cli.cli.main", denied)
    assert main(["tasks"]) == 1
    assert _errors(capsys) == [
        f"doppler: error: {os.path.join('runs', 'x.zarr')}: Permission denied"]


def test_host_tag_is_stable() -> None:
    assert atomic._host_tag() == atomic._host_tag()
    assert len(atomic._host_tag()) == 6 and socket.gethostname()


def test_temporaries_name_host_and_pid(tmp_path: Path) -> None:
    with atomic_output(tmp_path / "a.txt") as tmp:
        tmp.write_text("x")
        assert tmp.name.startswith(f".a.txt.tmp-{atomic._host_tag()}-{os.getpid()}-")
