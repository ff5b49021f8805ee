"""MuJoCo's OpenGL backend must be chosen before anything imports mujoco."""

from __future__ import annotations

import contextlib
import ctypes.util
import os
import subprocess
import sys
import tempfile

BACKENDS = ("egl", "osmesa")
INSTALL_HINT = (
    "MuJoCo cannot render offscreen: install EGL (apt-get install libegl-mesa0 "
    "libgl1-mesa-dri) or OSMesa (apt-get install libosmesa6), or set MUJOCO_GL"
)
_LIBRARIES = {"egl": "EGL", "osmesa": "OSMesa"}
_PROBE = "import mujoco; c = mujoco.GLContext(8, 8); c.make_current(); c.free()"


def _set(backend: str) -> str:
    os.environ["MUJOCO_GL"] = backend
    os.environ["PYOPENGL_PLATFORM"] = backend
    return backend


def quiet_headless_sdl() -> None:
    """Classic-control tasks draw their frames with pygame, whose SDL prints "XDG_RUNTIME_DIR
    is invalid or not set" on a headless machine: give it a private runtime folder and no
    display to look for (a user's own settings win)."""
    if "XDG_RUNTIME_DIR" not in os.environ:
        folder = os.path.join(tempfile.gettempdir(), f"mbrl-runtime-{os.getuid()}")
        with contextlib.suppress(OSError):
            os.makedirs(folder, mode=0o700, exist_ok=True)
            os.environ["XDG_RUNTIME_DIR"] = folder
    os.environ.setdefault("SDL_VIDEODRIVER", "dummy")


def configure_default_backend() -> str | None:
    """Cheap choice for processes that may never render: the first backend whose library
    is installed. A user's MUJOCO_GL wins; PYOPENGL_PLATFORM is kept equal to it, since a
    mismatch gives a misleading 'MuJoCo is not installed'."""
    quiet_headless_sdl()
    chosen = os.environ.get("MUJOCO_GL")
    if chosen:
        os.environ.setdefault("PYOPENGL_PLATFORM", chosen)
        return chosen
    for backend in BACKENDS:
        if ctypes.util.find_library(_LIBRARIES[backend]):
            return _set(backend)
    return None


def probe_backend(backend: str, timeout_s: float = 30.0) -> bool:
    """Whether `backend` can make a context, tried in a fresh process (mujoco binds its
    backend at import, so this process cannot try twice)."""
    env = dict(os.environ, MUJOCO_GL=backend, PYOPENGL_PLATFORM=backend)
    try:
        done = subprocess.run(
            [sys.executable, "-c", _PROBE], env=env, capture_output=True, timeout=timeout_s
        )
    except subprocess.TimeoutExpired:
        return False
    return done.returncode == 0


def configure_rendering_backend() -> str | None:
    """For runs that render: egl, falling back to osmesa, proven by a probe. Only valid
    before mujoco is imported in this process; None when neither works."""
    if "mujoco" in sys.modules or os.environ.get("MBRL_GL_PROBED"):
        return os.environ.get("MUJOCO_GL")
    os.environ["MBRL_GL_PROBED"] = "1"
    user_choice = os.environ.get("MUJOCO_GL")
    for backend in (user_choice,) if user_choice else BACKENDS:
        if probe_backend(backend):
            return _set(backend)
    return None
