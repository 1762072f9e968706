"""Which OpenGL back end MuJoCo renders with, and one clear error (with the fix) when it cannot."""

from __future__ import annotations

import os
import sys
from typing import Any

from ..errors import PcnmpcError

__all__ = ["GLBackendError", "gl_backend_in_force", "make_renderer"]

_FIX = (
    "set MUJOCO_GL=egl (CPU rendering through Mesa: Debian packages libegl1 libgl1-mesa-dri) "
    "before Python starts, or import pcnmpc before mujoco, or use the geometric camera "
    "(--camera geometric)"
)


class GLBackendError(PcnmpcError, RuntimeError):
    """MuJoCo cannot render off screen with the OpenGL back end in force."""


def gl_backend_in_force() -> str:
    """The back end MuJoCo chose at its import (``egl``, ``osmesa``, ``glfw``, ...), or ``""``
    before MuJoCo is imported. MuJoCo reads ``MUJOCO_GL`` once: changing it later has no effect."""
    mj = sys.modules.get("mujoco")
    if mj is None:
        return ""
    ctx = getattr(mj, "GLContext", None)
    if ctx is None:
        return "disabled"
    module = getattr(ctx, "__module__", "") or ""
    return module.rsplit(".", 1)[-1] if module.startswith("mujoco.") else "unavailable"


def _has_display() -> bool:
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


def make_renderer(model: Any, height: int, width: int) -> Any:
    """``mujoco.Renderer(model, height, width)``, or :class:`GLBackendError` saying why it cannot
    render and what to do."""
    import mujoco

    backend = gl_backend_in_force()
    env = os.environ.get("MUJOCO_GL", "")
    if backend == "glfw" and sys.platform.startswith("linux") and not _has_display():
        why = f"MUJOCO_GL={env}" if env and env == "glfw" else "mujoco was imported before pcnmpc"
        raise GLBackendError(
            f"rendered camera: MuJoCo renders through glfw ({why}), which needs a display, and "
            f"there is none; {_FIX}"
        )
    if backend in ("disabled", "unavailable"):
        raise GLBackendError(
            f"rendered camera: MuJoCo has no OpenGL back end (MUJOCO_GL={env or 'unset'}); {_FIX}"
        )
    try:
        return mujoco.Renderer(model, height, width)
    except Exception as exc:  # mujoco.FatalError, ImportError of the back end, EGL errors
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise GLBackendError(
            f"rendered camera: MuJoCo cannot render with the {backend or 'default'} OpenGL back "
            f"end ({first}); {_FIX}"
        ) from None
