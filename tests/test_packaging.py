"""The distribution: the wheel built from the project, installed into a fresh venv, gives a
working `doppler` (console script and ``python -m doppler_cli``) with the shipped task sets.

The fresh venv gets its dependencies from the project's own environment through a ``.pth``
line (a path added that way has its own ``.pth`` files ignored, so the project's editable
install stays out), and the wheel with ``--no-deps``: nothing is downloaded or reinstalled.
"""

from __future__ import annotations

import email
import json
import os
import shutil
import site
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

pytestmark = pytest.mark.packaging

REPO = Path(__file__).resolve().parents[1]
TASKS = REPO / "doppler_cli" / "tasks"
# What a checkout holds that a build reads (tests included: the wheel must leave them out).
SOURCES = ("doppler_cli", "tests", "setup.cfg", "pyproject.toml", "README.md")
_IGNORE = shutil.ignore_patterns("__pycache__", "*.pyc", "*.egg-info", ".pytest_cache")


def _run(*cmd, cwd: Path, env: dict[str, str] | None = None) -> subprocess.CompletedProcess:
    res = subprocess.run([str(c) for c in cmd], cwd=cwd, env=env, capture_output=True,
                         text=True, timeout=300)
    assert res.returncode == 0, f"{cmd}: exit {res.returncode}\n{res.stdout}\n{res.stderr}"
    return res


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> Path:
    """The wheel, built from a copy of the sources (the build writes build/ and egg-info
    beside them, which the checkout must not get)."""
    tmp = tmp_path_factory.mktemp("build")
    src = tmp / "src"
    src.mkdir()
    for name in SOURCES:
        p = REPO / name
        if p.is_dir():
            shutil.copytree(p, src / name, symlinks=True, ignore=_IGNORE)
        else:
            shutil.copy2(p, src / name)
    # The PEP 517 hook `pip wheel --no-deps --no-build-isolation` calls, without pip's start-up.
    _run(sys.executable, "-c", "import sys; from setuptools import build_meta; "
         "build_meta.build_wheel(sys.argv[1])", tmp / "dist", cwd=src)
    (whl,) = (tmp / "dist").glob("*.whl")
    return whl


@pytest.fixture(scope="module")
def venv(wheel, tmp_path_factory) -> dict[str, str]:
    """A fresh venv with the wheel installed; returns the environment to run it in."""
    tmp = tmp_path_factory.mktemp("venv")
    root = tmp / "venv"
    _run(sys.executable, "-m", "venv", "--without-pip", root, cwd=tmp)
    py = root / "bin" / "python"
    purelib = _run(py, "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])",
                   cwd=tmp).stdout.strip()
    deps = [p for p in site.getsitepackages() if Path(p).is_dir()]
    (Path(purelib) / "project-deps.pth").write_text("".join(f"{p}\n" for p in deps))
    _run(sys.executable, "-m", "pip", "--python", py, "install", "--no-deps", "--no-index",
         "-q", wheel, cwd=tmp)
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV")}
    env["PATH"] = f"{root / 'bin'}{os.pathsep}{env.get('PATH', '')}"
    env["HOME"] = str(tmp)
    return {"root": str(root), "purelib": purelib, "cwd": str(tmp), "env": env}


def test_wheel_holds_the_package_and_task_sets_and_no_tests(wheel):
    assert wheel.name.startswith("doppler_ltl-")
    with zipfile.ZipFile(wheel) as z:
        names = z.namelist()
        (meta,) = [n for n in names if n.endswith(".dist-info/METADATA")]
        metadata = email.message_from_string(z.read(meta).decode())
        (eps,) = [n for n in names if n.endswith(".dist-info/entry_points.txt")]
        entry_points = z.read(eps).decode()
    assert metadata["Name"] == "doppler-ltl"
    shipped = sorted(p.name for p in TASKS.glob("*.txt"))
    assert shipped and sorted(n.rsplit("/", 1)[1] for n in names
                              if n.startswith("doppler_cli/tasks/")) == shipped
    assert "doppler_cli/__main__.py" in names and "doppler_cli/cli.py" in names
    assert not [n for n in names if n.startswith("tests/") or "/tests/" in n]
    assert "doppler = doppler_cli.cli:main" in entry_points
    requires = metadata.get_all("Requires-Dist")
    torch = [r for r in requires if r.split(";")[0].strip().startswith("torch")
             and "geometric" not in r]
    assert torch and "==" not in torch[0]  # a range, not a pin
    # torch-geometric is the tests' oracle only: never an unconditional requirement
    assert all("extra ==" in r for r in requires if "geometric" in r)


def test_installed_doppler_runs_from_the_wheel(venv):
    env, cwd, root = venv["env"], venv["cwd"], Path(venv["root"])
    py = root / "bin" / "python"
    where = _run(py, "-c", "import doppler_cli; print(doppler_cli.__file__)", cwd=cwd, env=env)
    assert Path(where.stdout.strip()).is_relative_to(venv["purelib"])
    for cmd in ([root / "bin" / "doppler", "--help"], [py, "-m", "doppler_cli", "--help"]):
        out = _run(*cmd, cwd=cwd, env=env).stdout
        assert out.startswith("Usage: doppler ") and "closure" in out and "tasks" in out
    rows = [r.split("\t") for r in
            _run(root / "bin" / "doppler", "tasks", cwd=cwd, env=env).stdout.splitlines()]
    assert [name for name, _ in rows] == sorted(p.stem for p in TASKS.glob("*.txt"))
    counts = dict(rows)
    lines = [t for t in (TASKS / "pusht-until-train.txt").read_text().splitlines()
             if t.strip() and not t.startswith("#")]
    assert int(counts["pusht-until-train"]) == len(lines)
    # a tiny stage on a shipped set by name
    res = _run(py, "-m", "doppler_cli", "closure", "pusht-until-train", "--props", "p0..p3",
               "-o", "closure.json", cwd=cwd, env=env)
    assert json.loads(res.stdout)["tasks"] == len(lines)
    body = json.loads((Path(cwd) / "closure.json").read_text())
    assert Path(body["provenance"]["inputs"][0]["path"]).is_relative_to(venv["purelib"])
