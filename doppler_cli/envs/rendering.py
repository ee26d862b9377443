"""Off-screen MuJoCo rendering on headless machines.

MuJoCo picks its GL backend from MUJOCO_GL when it is first imported, so every module that
needs mujoco gets it through ``import_mujoco()``, which makes the choice first: EGL when it
works (fast, no display), OSMesa as the software fallback, and a clear error naming the
Debian packages when neither can create a context.
"""

from __future__ import annotations

import os
import subprocess
import sys
from functools import lru_cache

from doppler_cli.errors import WorkError

_PACKAGES = {
    "egl": "libegl1 libegl-mesa0 libgl1-mesa-dri libopengl0",
    "osmesa": "libosmesa6",
}
_PROBE = (
    "import mujoco; m = mujoco.MjModel.from_xml_string('<mujoco/>'); "
    "r = mujoco.Renderer(m, 8, 8); r.close()"
)


def _backend_works(backend: str) -> bool:
    # A failed GL context can leave the process unable to try another backend, so probe
    # in a child process.
    env = {**os.environ, "MUJOCO_GL": backend, "PYOPENGL_PLATFORM": backend}
    try:
        res = subprocess.run([sys.executable, "-c", _PROBE], env=env, capture_output=True,
                             timeout=60)
    except (OSError, subprocess.TimeoutExpired):
        return False
    return res.returncode == 0


@lru_cache(maxsize=1)
def ensure_gl() -> str:
    """Choose the GL backend (respecting a MUJOCO_GL the user set) and return its name."""
    chosen = os.environ.get("MUJOCO_GL")
    if chosen:
        os.environ.setdefault("PYOPENGL_PLATFORM", chosen if chosen != "glfw" else "")
        return chosen
    for backend in ("egl", "osmesa"):
        if _backend_works(backend):
            os.environ["MUJOCO_GL"] = backend
            os.environ["PYOPENGL_PLATFORM"] = backend
            return backend
    raise WorkError(
        "no off-screen OpenGL for MuJoCo: install the Debian packages "
        f"'{_PACKAGES['egl']}' (EGL) or '{_PACKAGES['osmesa']}' (OSMesa), "
        "e.g. apt-get install -y " + " ".join(_PACKAGES.values())
    )


def import_mujoco():
    """Import mujoco with the GL backend chosen first.

    ``import mujoco`` loads its GL context module, which reads MUJOCO_GL once, so the backend
    must be settled before the first import anywhere in the process. Without any off-screen
    GL the simulator still works; rendering then raises ensure_gl's error naming the packages.
    """
    if "mujoco" not in sys.modules:
        try:
            ensure_gl()
        except WorkError:
            pass
    import mujoco

    return mujoco


def make_renderer(model, height: int = 480, width: int = 480, shadows: bool = False):
    """A ``mujoco.Renderer`` for ``model``; shadows off by default (software GL renders
    many times more frames per second without them)."""
    ensure_gl()
    mujoco = import_mujoco()
    renderer = mujoco.Renderer(model, height=height, width=width)
    if not shadows:
        renderer.scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = 0
        renderer.scene.flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = 0
    return renderer
