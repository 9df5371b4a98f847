"""Panels: the subframes on stacked LCDs, live in GLFW windows or on the headless virtual panel.

Both outputs draw with the same shader (``shaders/panel.frag``: warp, inverse-response LUT, dithering) from
the same per-panel state (:class:`PanelRenderer`); they differ only in where the pixels go:

* :class:`LiveOutput`: real monitors. ``layout = "span"``: one borderless window over all panels with a
  viewport per panel, so every panel changes in the same swap; ``"windows"``: one window (and GL context)
  per panel, vsync on the last one only, because several vsynced windows would run at refresh / N.
* :class:`VirtualOutput`: GLFW's null platform with OSMesa (or EGL): a framebuffer per panel, read back
  after every subframe (exactly what would be scanned out), and a simulated vblank clock.

Each presented subframe shows subframe m on *every* panel together.
"""

from __future__ import annotations

import time
from abc import ABC, abstractmethod
from dataclasses import dataclass

import glfw
import moderngl
import numpy as np
from hwdisplay.drivers.gl import GlfwLoader, context_hints, init_glfw, require_display, virtual_context
from hwdisplay.drivers.prototype import PanelSpec, Prototype
from hwdisplay.drivers.timing import VblankClock

from hwdisplay import shaders
from hwdisplay.errors import DeviceError, InputError

#: Key names the output loop understands, from GLFW key codes.
KEYS = {glfw.KEY_ESCAPE: "escape", glfw.KEY_Q: "q", glfw.KEY_SPACE: "space", glfw.KEY_RIGHT: "right",
        glfw.KEY_N: "n"}


def check_fits(ctx: moderngl.Context, spec: PanelSpec, slots: int, framebuffer: bool = False) -> None:
    """Raise ``DeviceError`` unless the GL implementation can hold the panel: its resolution within
    ``GL_MAX_TEXTURE_SIZE`` (and ``GL_MAX_RENDERBUFFER_SIZE`` for a virtual panel's ``framebuffer``), the
    ``slots`` subframes within ``GL_MAX_ARRAY_TEXTURE_LAYERS``."""
    info = ctx.info
    largest = int(info["GL_MAX_TEXTURE_SIZE"])
    if framebuffer:
        largest = min(largest, int(info["GL_MAX_RENDERBUFFER_SIZE"]))
    if max(spec.width, spec.height) > largest:
        raise DeviceError(f"panel {spec.name!r} is {spec.width}x{spec.height}: this OpenGL "
                          f"({info.get('GL_RENDERER', '?')}) holds at most {largest} pixels per side")
    if slots > int(info["GL_MAX_ARRAY_TEXTURE_LAYERS"]):
        raise DeviceError(f"panel {spec.name!r}: {slots} resident subframes, this OpenGL holds at most "
                          f"{info['GL_MAX_ARRAY_TEXTURE_LAYERS']} layers per texture")


class PanelRenderer:
    """One panel's GL state: resident subframes (texture slots), its LUT, and the output program.

    Parameters
    ----------
    ctx, program, vao
        The context, the ``panel.vert``/``panel.frag`` program compiled for this panel's calibration (see
        :meth:`_Surface.program_for`) and an attribute-less vertex array.
    spec
        The panel.
    slots
        How many subframes stay resident (the loop uses two banks of M: showing one frame while the next
        is uploaded).
    """

    def __init__(self, ctx: moderngl.Context, program: moderngl.Program, vao: moderngl.VertexArray,
                 spec: PanelSpec, slots: int) -> None:
        check_fits(ctx, spec, slots)
        self.spec, self.program, self.vao = spec, program, vao
        self.texture = ctx.texture_array((spec.width, spec.height, slots), 3, dtype="u2")
        self.texture.filter = (moderngl.NEAREST, moderngl.NEAREST)
        self.lut = ctx.texture_array((256, 256, 3), 1, dtype="u2")
        self.lut.filter = (moderngl.NEAREST, moderngl.NEAREST)
        self.lut.write(np.ascontiguousarray(spec.calibration.lut).tobytes())
        self.resident: list[object] = [None] * slots

    def upload(self, slot: int, key: object, image: np.ndarray) -> None:
        """Make ``image`` (uint16, height × width × 3) resident in ``slot`` unless ``key`` already is."""
        if self.resident[slot] == key:
            return
        if image.shape != (self.spec.height, self.spec.width, 3):
            raise InputError(f"panel {self.spec.name!r} is {self.spec.width}x{self.spec.height}, got a "
                             f"subframe of {image.shape[1]}x{image.shape[0]}")
        self.texture.write(np.ascontiguousarray(image, dtype=np.uint16),
                           viewport=(0, 0, slot, self.spec.width, self.spec.height, 1))
        self.resident[slot] = key

    def draw(self, slot: int, origin: tuple[int, int]) -> None:
        """Draw resident ``slot`` into the bound framebuffer's viewport at ``origin`` (lower left)."""
        cal = self.spec.calibration
        self.texture.use(0)
        self.lut.use(1)
        uniforms = {"subframes": 0, "lut": 1, "slot": slot, "origin": origin, "panel_size": self.spec.resolution,
                    "warp": tuple(cal.homography.T.ravel()),  # GLSL matrices are column-major
                    "levels": cal.levels, "ordered_dither": cal.dither == "ordered"}
        for name, value in uniforms.items():
            if name in self.program:  # a specialised program lacks the uniforms of what it compiled out
                self.program[name] = value
        self.vao.render(moderngl.TRIANGLES, vertices=3)

    def release(self) -> None:
        """Free the textures."""
        self.texture.release()
        self.lut.release()


@dataclass
class _Target:
    """Where one panel is drawn: a framebuffer and the viewport origin in it."""

    renderer: PanelRenderer
    framebuffer: moderngl.Framebuffer
    origin: tuple[int, int]


class _Surface:
    """One GL context with the panels it draws (a window, or the virtual panel's offscreen context)."""

    def __init__(self, ctx: moderngl.Context, window=None) -> None:
        self.ctx, self.window = ctx, window
        self.programs: dict[tuple[bool, bool], tuple[moderngl.Program, moderngl.VertexArray]] = {}
        self.targets: list[_Target] = []

    def program_for(self, spec: PanelSpec) -> tuple[moderngl.Program, moderngl.VertexArray]:
        """The output program specialised for the panel's calibration (identity warp / LUT compiled out)."""
        key = (not spec.calibration.identity_warp, not spec.calibration.identity_lut)
        if key not in self.programs:
            program = self.ctx.program(vertex_shader=shaders.source("panel.vert"),
                                       fragment_shader=shaders.source("panel.frag", {"WARP": key[0], "LUT": key[1]}))
            self.programs[key] = (program, self.ctx.vertex_array(program, []))
        return self.programs[key]

    def add(self, spec: PanelSpec, slots: int, framebuffer: moderngl.Framebuffer, origin: tuple[int, int]) -> None:
        program, vao = self.program_for(spec)
        self.targets.append(_Target(PanelRenderer(self.ctx, program, vao, spec, slots), framebuffer, origin))

    def current(self) -> None:
        if self.window is not None:
            glfw.make_context_current(self.window)

    def draw(self, slot: int) -> None:
        self.current()
        if self.window is not None:  # a span window's gaps between panels: black, not stale memory
            self.ctx.screen.use()
            self.ctx.screen.viewport = (0, 0, *self.ctx.screen.size)
            self.ctx.screen.clear(0.0, 0.0, 0.0, 1.0)
        for t in self.targets:
            t.framebuffer.use()
            t.framebuffer.viewport = (*t.origin, t.renderer.spec.width, t.renderer.spec.height)
            t.renderer.draw(slot, t.origin)

    def release(self) -> None:
        self.current()
        for t in self.targets:
            t.renderer.release()
        for program, vao in self.programs.values():
            vao.release()
            program.release()


@dataclass
class Presented:
    """What one flip put on the panels: its timestamp and, on the virtual panel, the scanned-out images."""

    timestamp: float
    scanned: dict[str, np.ndarray] | None


class PanelOutput(ABC):
    """The panels of a prototype, drawn in lock-step. Use as a context manager: leaving it (normally or
    by an exception) closes every window and restores the desktop.

    Parameters
    ----------
    prototype
        The panels.
    slots
        Subframe slots resident per panel.
    """

    def __init__(self, prototype: Prototype, slots: int) -> None:
        self.prototype = prototype
        self.slots = slots
        self.surfaces: list[_Surface] = []
        self._keys: list[str] = []
        self.closed = False

    @property
    def refresh_hz(self) -> float:
        """The panels' refresh rate."""
        return self.prototype.refresh_hz

    def renderers(self) -> dict[str, PanelRenderer]:
        """The renderer of each panel, by name."""
        return {t.renderer.spec.name: t.renderer for s in self.surfaces for t in s.targets}

    def upload(self, slot: int, key: object, images: dict[str, np.ndarray]) -> None:
        """Make one subframe resident in ``slot`` on every panel (``images`` by panel name)."""
        for surface in self.surfaces:
            surface.current()
            for t in surface.targets:
                t.renderer.upload(slot, key, images[t.renderer.spec.name])

    def show(self, slot: int) -> None:
        """Draw resident ``slot`` on every panel (not yet visible: :meth:`flip` presents it)."""
        for surface in self.surfaces:
            surface.draw(slot)

    @abstractmethod
    def flip(self) -> Presented:
        """Present what :meth:`show` drew, at the next vblank."""

    def press(self, key: str) -> None:
        """Queue a key press (what GLFW's key callback does; tests and scripted runs call it directly)."""
        self._keys.append(key)

    def keys(self) -> list[str]:
        """Key presses since the last call."""
        keys, self._keys = self._keys, []
        return keys

    def close(self) -> None:
        """Release the GL state, close the windows, restore the desktop; safe to call twice."""
        if self.closed:
            return
        self.closed = True
        try:
            for surface in self.surfaces:
                surface.release()
        finally:
            self._close_platform()

    @abstractmethod
    def _close_platform(self) -> None: ...

    def __enter__(self) -> PanelOutput:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


class VirtualOutput(PanelOutput):
    """The headless virtual panel: every configured panel as a framebuffer, a simulated vblank clock.

    Parameters
    ----------
    prototype, slots
        As :class:`PanelOutput`.
    clock
        The vblank clock (default: real time at the prototype's refresh rate).
    readback
        Read every presented subframe back from every panel (``Presented.scanned``).
    """

    def __init__(self, prototype: Prototype, slots: int, clock: VblankClock | None = None,
                 readback: bool = True) -> None:
        super().__init__(prototype, slots)
        self.clock = clock or VblankClock(prototype.refresh_hz)
        self.readback = readback
        self.gl = virtual_context()
        try:
            surface = _Surface(self.gl.ctx)
            self.surfaces.append(surface)
            self.framebuffers = {}
            for spec in prototype.panels:
                check_fits(self.gl.ctx, spec, slots, framebuffer=True)
                fbo = self.gl.ctx.simple_framebuffer((spec.width, spec.height), components=4)
                self.framebuffers[spec.name] = fbo
                surface.add(spec, slots, fbo, (0, 0))
        except BaseException:
            self.close()
            raise

    @property
    def backend(self) -> str:
        """The GL backend in use (``osmesa`` or ``egl``)."""
        return self.gl.backend

    def scanout(self) -> dict[str, np.ndarray]:
        """Read back every panel: 8-bit RGB, rows from the top, as the panel would scan it out.

        Each image is a read-only view into the RGBA read buffer (reading RGBA and not copying is 3-10x
        faster than an RGB read or a contiguous copy on llvmpipe)."""
        out = {}
        for name, fbo in self.framebuffers.items():
            w, h = fbo.size
            data = np.frombuffer(fbo.read(components=4), dtype=np.uint8).reshape(h, w, 4)  # RGBA reads fastest
            out[name] = data[::-1, :, :3]
        return out

    def flip(self) -> Presented:
        """Read the panels back (the frame's work), then wait for the simulated vblank."""
        scanned = self.scanout() if self.readback else None
        if not self.readback:
            self.gl.ctx.finish()
        return Presented(self.clock.wait_vblank(), scanned)

    def _close_platform(self) -> None:
        for fbo in getattr(self, "framebuffers", {}).values():
            fbo.release()
        self.gl.close()


def _monitor_label(i: int, monitor) -> str:
    mode = glfw.get_video_mode(monitor)
    return (f"{i} {glfw.get_monitor_name(monitor).decode(errors='replace')!r} "
            f"{mode.size.width}x{mode.size.height}@{mode.refresh_rate}Hz")


def find_monitor(spec: PanelSpec, monitors: list) -> object:
    """The GLFW monitor a panel names (by name or index); ``InputError`` naming the connected ones."""
    names = [glfw.get_monitor_name(m).decode(errors="replace") for m in monitors]
    if isinstance(spec.monitor, int) and 0 <= spec.monitor < len(monitors):
        return monitors[spec.monitor]
    if isinstance(spec.monitor, str) and spec.monitor in names:
        return monitors[names.index(spec.monitor)]
    connected = ", ".join(_monitor_label(i, m) for i, m in enumerate(monitors)) or "none"
    raise InputError(f"panel {spec.name!r}: monitor {spec.monitor!r} not found (connected: {connected})")


def window_title(panels: list[PanelSpec]) -> str:
    """The title of the window that shows ``panels``: ``hwdisplay — front`` (``layout = "windows"``), or
    ``hwdisplay — front + back`` for the one window of ``layout = "span"``."""
    return "hwdisplay — " + " + ".join(spec.name for spec in panels)


class LiveOutput(PanelOutput):
    """Real panels in GLFW windows on their monitors (see the module docstring for the two layouts).

    Everything is checked (display reachable, monitors present, modes available) before any window opens;
    key presses are Esc/Q (quit), Space (pause), Right/N (step one subframe while paused). Each window is
    titled with the panels it shows (:func:`window_title`), so a window manager or ``xprop`` tells them apart.
    """

    def __init__(self, prototype: Prototype, slots: int) -> None:
        super().__init__(prototype, slots)
        require_display()
        init_glfw(glfw.ANY_PLATFORM)
        self.windows: list = []
        try:
            monitors = list(glfw.get_monitors() or [])
            placed = [(spec, find_monitor(spec, monitors)) for spec in prototype.panels]
            for spec, monitor in placed:
                self._check_mode(spec, monitor)
            self._check_apart(placed)
            if prototype.layout == "span":
                self._open_span(placed)
            else:
                self._open_windows(placed)
        except BaseException:
            self.close()
            raise

    @staticmethod
    def _check_mode(spec: PanelSpec, monitor) -> None:
        if not spec.fullscreen:
            return
        modes = glfw.get_video_modes(monitor)
        sizes = {(m.size.width, m.size.height) for m in modes}
        if spec.resolution not in sizes:
            have = ", ".join(f"{w}x{h}" for w, h in sorted(sizes))
            raise InputError(f"panel {spec.name!r}: monitor {spec.monitor!r} has no {spec.width}x{spec.height} "
                             f"mode (modes: {have})")
        rates = {m.refresh_rate for m in modes if (m.size.width, m.size.height) == spec.resolution}
        if 0 not in rates and not any(abs(r - spec.refresh_hz) < 1 for r in rates):
            raise InputError(f"panel {spec.name!r}: monitor {spec.monitor!r} has no {spec.refresh_hz:g} Hz "
                             f"mode at {spec.width}x{spec.height} (rates: {sorted(rates)})")

    @classmethod
    def _check_apart(cls, placed: list) -> None:
        """Refuse panels whose screen rectangles overlap: one would paint over the other (two fullscreen
        panels on one monitor, or window positions too close), and a stacked display needs every layer."""
        rects = [(spec, cls._rectangle(spec, monitor)) for spec, monitor in placed]
        for i, (a, (ax, ay, aw, ah)) in enumerate(rects):
            for b, (bx, by, bw, bh) in rects[i + 1:]:
                if ax < bx + bw and bx < ax + aw and ay < by + bh and by < ay + ah:
                    raise InputError(f"panels {a.name!r} and {b.name!r} overlap on the screen ({aw}x{ah} at "
                                     f"({ax}, {ay}) and {bw}x{bh} at ({bx}, {by})): give them their own "
                                     "monitors or window_position")

    @staticmethod
    def _rectangle(spec: PanelSpec, monitor) -> tuple[int, int, int, int]:
        mx, my = glfw.get_monitor_pos(monitor)
        ox, oy = (0, 0) if spec.fullscreen else spec.window_position
        return mx + ox, my + oy, spec.width, spec.height

    def _window(self, title: str, size: tuple[int, int], position: tuple[int, int], monitor=None):
        glfw.default_window_hints()
        context_hints()
        glfw.window_hint(glfw.VISIBLE, False)
        glfw.window_hint(glfw.DECORATED, False)
        glfw.window_hint(glfw.RESIZABLE, False)
        glfw.window_hint(glfw.AUTO_ICONIFY, False)
        glfw.window_hint(glfw.FLOATING, True)
        glfw.window_hint(glfw.SCALE_TO_MONITOR, False)
        if monitor is not None:
            glfw.window_hint(glfw.REFRESH_RATE, int(round(self.refresh_hz)))
        try:
            window = glfw.create_window(size[0], size[1], title, monitor, None)
        except glfw.GLFWError as error:
            raise DeviceError(f"cannot open a {size[0]}x{size[1]} window: {error}") from None
        self.windows.append(window)
        if monitor is None:
            glfw.set_window_pos(window, *position)
        glfw.set_key_callback(window, self._on_key)
        glfw.show_window(window)
        glfw.make_context_current(window)
        fb = glfw.get_framebuffer_size(window)
        if tuple(fb) != tuple(size):
            raise DeviceError(f"window framebuffer is {fb[0]}x{fb[1]}, not {size[0]}x{size[1]} (desktop scaling?)")
        moderngl.init_context(GlfwLoader())
        return window, moderngl.get_context()

    def _open_span(self, placed: list) -> None:
        rects = [self._rectangle(spec, monitor) for spec, monitor in placed]
        x0, y0 = min(r[0] for r in rects), min(r[1] for r in rects)
        x1, y1 = max(r[0] + r[2] for r in rects), max(r[1] + r[3] for r in rects)
        window, ctx = self._window(window_title([spec for spec, _ in placed]), (x1 - x0, y1 - y0), (x0, y0))
        glfw.swap_interval(1)
        surface = _Surface(ctx, window)
        self.surfaces.append(surface)
        for (spec, _), (x, y, _, h) in zip(placed, rects, strict=True):
            surface.add(spec, self.slots, ctx.screen, (x - x0, (y1 - y0) - (y - y0) - h))  # GL origin: lower left

    def _open_windows(self, placed: list) -> None:
        for i, (spec, monitor) in enumerate(placed):
            x, y, w, h = self._rectangle(spec, monitor)
            window, ctx = self._window(window_title([spec]), (w, h), (x, y), monitor if spec.fullscreen else None)
            glfw.swap_interval(1 if i == len(placed) - 1 else 0)  # vsync on one window only
            surface = _Surface(ctx, window)
            self.surfaces.append(surface)
            surface.add(spec, self.slots, ctx.screen, (0, 0))

    def _on_key(self, window, key: int, scancode: int, action: int, mods: int) -> None:
        if action == glfw.PRESS and key in KEYS:
            self.press(KEYS[key])

    def keys(self) -> list[str]:
        """Key presses since the last call (GLFW events are polled here); a closed window is a quit."""
        glfw.poll_events()
        if any(glfw.window_should_close(w) for w in self.windows):
            self.press("escape")
        return super().keys()

    def flip(self) -> Presented:
        """Swap every window (the vsynced one last), wait for the GPU, timestamp."""
        for surface in self.surfaces:
            surface.current()
            glfw.swap_buffers(surface.window)
        for surface in self.surfaces:
            surface.current()
            surface.ctx.finish()
        return Presented(time.perf_counter(), None)

    def _close_platform(self) -> None:
        try:
            for window in self.windows:
                glfw.destroy_window(window)
        finally:
            self.windows = []
            glfw.terminate()
