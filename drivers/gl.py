"""OpenGL contexts for the panel output: real windows (GLFW on X11/Wayland) or the headless virtual panel.

The virtual panel runs GLFW's null platform (one fake 60 Hz monitor, no-op swaps) with an OSMesa context
(Debian ``libosmesa6``); moderngl's own loader does not see that context, so :class:`GlfwLoader` hands it
GLFW's function pointers. Where OSMesa is missing (Mesa 25.1 removed it) the virtual panel falls back to
an EGL surfaceless context from moderngl's ``egl`` backend (Debian ``libegl1``, ``libegl-mesa0``).
``HWDISPLAY_GL=osmesa`` or ``egl`` forces one of them.
"""

from __future__ import annotations

import ctypes.util
import os
from collections.abc import Callable
from dataclasses import dataclass

import glfw
import moderngl

from hwdisplay.errors import DeviceError

GL_VERSION = (3, 3)
BACKENDS = ("osmesa", "egl")


class GlfwLoader:
    """The function loader moderngl needs for a context GLFW made current (``moderngl.init_context``)."""

    def load_opengl_function(self, name: str) -> int:
        """The address of GL function ``name`` in the current context (0 if absent)."""
        return glfw.get_proc_address(name) or 0

    def release(self) -> None:
        """Nothing to free: GLFW owns the context."""


@dataclass
class VirtualGL:
    """A headless GL context: ``ctx``, the backend it runs on, and how to release it."""

    ctx: moderngl.Context
    backend: str
    close: Callable[[], None]


def context_hints() -> None:
    glfw.window_hint(glfw.CONTEXT_VERSION_MAJOR, GL_VERSION[0])
    glfw.window_hint(glfw.CONTEXT_VERSION_MINOR, GL_VERSION[1])
    glfw.window_hint(glfw.OPENGL_PROFILE, glfw.OPENGL_CORE_PROFILE)


def init_glfw(platform: int) -> None:
    """Initialise GLFW on ``platform`` (``glfw.PLATFORM_NULL``, ``PLATFORM_X11``, ``ANY_PLATFORM``…)."""
    glfw.ERROR_REPORTING = "raise"
    glfw.init_hint(glfw.PLATFORM, platform)
    try:
        ok = glfw.init()
    except glfw.GLFWError as error:
        raise DeviceError(f"GLFW cannot start: {error}") from None
    if not ok:
        raise DeviceError("GLFW cannot start")


def _osmesa() -> VirtualGL:
    if ctypes.util.find_library("OSMesa") is None:
        raise DeviceError("libOSMesa not found (apt-get install libosmesa6)")
    init_glfw(glfw.PLATFORM_NULL)
    try:
        glfw.default_window_hints()
        context_hints()
        glfw.window_hint(glfw.CONTEXT_CREATION_API, glfw.OSMESA_CONTEXT_API)
        glfw.window_hint(glfw.VISIBLE, False)
        window = glfw.create_window(16, 16, "hwdisplay virtual panel", None, None)
        glfw.make_context_current(window)
        moderngl.init_context(GlfwLoader())
        ctx = moderngl.get_context()
    except (glfw.GLFWError, moderngl.Error) as error:
        glfw.terminate()
        raise DeviceError(f"OSMesa context failed: {error}") from None

    def close() -> None:
        ctx.release()
        glfw.destroy_window(window)
        glfw.terminate()

    return VirtualGL(ctx, "osmesa", close)


def _egl() -> VirtualGL:
    try:
        ctx = moderngl.create_standalone_context(backend="egl", require=GL_VERSION[0] * 100 + GL_VERSION[1] * 10)
    except Exception as error:  # glcontext raises plain Exceptions when libEGL or a device is missing
        raise DeviceError(f"EGL context failed: {error} (apt-get install libegl1 libegl-mesa0)") from None
    return VirtualGL(ctx, "egl", ctx.release)


def virtual_context(order: tuple[str, ...] = BACKENDS) -> VirtualGL:
    """A headless GL context for the virtual panel: OSMesa, else EGL surfaceless (the backends in ``order``;
    ``HWDISPLAY_GL`` picks one). A context held for the whole process puts EGL first: OSMesa's lives in a
    window of GLFW's null platform, and GLFW, one per process, up on the null platform would give a live
    panel opened meanwhile the null platform's fake monitor instead of the desktop's.

    Raises
    ------
    DeviceError
        If neither works (the message names both failures and the packages to install).
    """
    forced = os.environ.get("HWDISPLAY_GL", "")
    if forced and forced not in BACKENDS:
        raise DeviceError(f"HWDISPLAY_GL={forced!r}: must be one of {', '.join(BACKENDS)}")
    failures = []
    for backend in [forced] if forced else list(order):
        try:
            return {"osmesa": _osmesa, "egl": _egl}[backend]()
        except DeviceError as error:
            failures.append(f"{backend}: {error}")
    raise DeviceError("no OpenGL for the virtual panel (" + "; ".join(failures) + ")")


def require_display() -> None:
    """Raise ``DeviceError`` unless a desktop to open windows on is reachable (before any window opens)."""
    if not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
        raise DeviceError("no display: neither DISPLAY nor WAYLAND_DISPLAY is set (use virtual for the "
                          "headless virtual panel)", field="virtual")
