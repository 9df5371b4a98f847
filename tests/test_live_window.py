"""Live output in real GLFW windows (X11, Mesa GLX) under Xvfb, checked from outside the process.

The module starts its own Xvfb server. Screenshots come from ``xwd -root`` (decoded by ``tests/xwd.py``),
window lists from ``xwininfo``, and window creation/mapping/destruction from a second X client that
watches the root window's substructure through libX11. None of that goes through GLFW or moderngl, so
the checks do not trust the code under test. The expected pixels are
:meth:`hwdisplay.drivers.calibration.PanelCalibration.scanout`, the numpy reference of the panel shader.

The tests are skipped only when the ``Xvfb`` binary is missing (``scripts/system-packages.sh test``
installs it with ``xwd`` and ``xwininfo``). No test asserts anything about timing; the deadlines below
only keep a broken run from hanging.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import json
import os
import re
import select
import shutil
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pytest
from hwdisplay.drivers.loop import play
from hwdisplay.drivers.panels import LiveOutput
from hwdisplay.drivers.prototype import load_prototype
from hwdisplay.drivers.sequence import read_result_layers
from hwdisplay.drivers.timing import TimingRecord
from xwd import parse_xwd

from hwdisplay.io.images import write_png, write_png_levels
from hwdisplay.playback import play_live

pytestmark = pytest.mark.skipif(shutil.which("Xvfb") is None,
                                reason="Xvfb is not installed (scripts/system-packages.sh test installs it)")

HWDISPLAY = [sys.executable, "-m", "hwdisplay"]
WIDTH, HEIGHT = 96, 64
POSITIONS = {"front": (40, 30), "back": (300, 200)}  # window_position of each panel on monitor "screen"
STARTUP_S = 30.0  # deadlines (not assertions): how long a step may take before the test gives up
SHOW_S = 20.0


# -- the X server and the tools that look at it ----------------------------------------------------------
def _x_tool(*args: str) -> subprocess.CompletedProcess:
    tool = args[0]
    if shutil.which(tool) is None:
        pytest.fail(f"{tool} is not installed (scripts/system-packages.sh test installs x11-apps, x11-utils)")
    return subprocess.run(list(args), capture_output=True, timeout=30)


@pytest.fixture(scope="module")
def xvfb(tmp_path_factory):
    """A private Xvfb server (1280x800, 24 bit) on a free display number; yields ``":N"``."""
    log = tmp_path_factory.mktemp("xvfb") / "xvfb.log"
    read_fd, write_fd = os.pipe()
    with log.open("wb") as log_file:
        # -displayfd: the server picks a free display number itself and writes it to the pipe when ready;
        # -noreset: else it resets whenever its last client leaves (the probe below, every hwdisplay run)
        # and refuses the clients that connect meanwhile
        server = subprocess.Popen(["Xvfb", "-displayfd", str(write_fd), "-screen", "0", "1280x800x24",
                                   "-nolisten", "tcp", "-noreset"], pass_fds=(write_fd,), stdout=log_file,
                                  stderr=subprocess.STDOUT)
    os.close(write_fd)
    try:
        number = b""
        deadline = time.monotonic() + STARTUP_S
        while not number.endswith(b"\n") and time.monotonic() < deadline and server.poll() is None:
            ready, _, _ = select.select([read_fd], [], [], 0.1)
            if ready:
                chunk = os.read(read_fd, 64)
                if not chunk:
                    break
                number += chunk
        if not number.strip().isdigit():
            pytest.fail(f"Xvfb did not start (exit status {server.poll()}): {log.read_text(errors='replace')}")
        display = f":{int(number)}"
        while _x_tool("xwininfo", "-root", "-display", display).returncode != 0:
            if time.monotonic() > deadline or server.poll() is not None:
                pytest.fail(f"Xvfb {display} accepts no connections: {log.read_text(errors='replace')}")
            time.sleep(0.05)
        yield display
    finally:
        os.close(read_fd)
        server.terminate()
        try:
            server.wait(timeout=10)
        except subprocess.TimeoutExpired:
            server.kill()
            server.wait()


def display_env(display: str | None) -> dict[str, str]:
    """The environment with ``DISPLAY`` (only) pointing at ``display``, or with no display at all."""
    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY")}
    if display is not None:
        env["DISPLAY"] = display
    return env


@dataclass
class XWindow:
    """A window as ``xwininfo -tree`` lists it: id, size, absolute position and title."""

    id: str
    width: int
    height: int
    x: int
    y: int
    title: str


_NAMED = re.compile(r'^\s*0x[0-9a-f]+ "hwdisplay — [^"]+":')
# "  0x200007 "hwdisplay — front": ("hwdisplay — front" "hwdisplay — front")  356x234+40+30  +40+30": title,
# size, position in the parent, absolute position (xwininfo prints "+%d", so a negative one reads "+-10")
_TREE_LINE = re.compile(r'^\s*(0x[0-9a-f]+) "(hwdisplay — [^"]+)":.*?(\d+)x(\d+)[+-]-?\d+[+-]-?\d+\s+'
                        r'\+(-?\d+)\+(-?\d+)\s*$')


def hwdisplay_windows(display: str) -> list[XWindow]:
    """Every window titled ``hwdisplay — PANELS`` on ``display`` (mapped or not), by ``xwininfo -root -tree``."""
    for _ in range(50):  # xwininfo fails when a window it is walking to disappears meanwhile: ask again
        tree = _x_tool("xwininfo", "-root", "-tree", "-display", display)
        if tree.returncode == 0:
            break
        time.sleep(0.02)
    assert tree.returncode == 0, tree.stderr
    windows = []
    for line in tree.stdout.decode(errors="replace").splitlines():
        if not _NAMED.match(line):  # GLFW names a window just after creating it: "(has no name)" till then
            continue
        match = _TREE_LINE.match(line)
        assert match, f"unexpected xwininfo line: {line!r}"
        wid, title, w, h, x, y = match.groups()
        windows.append(XWindow(wid, int(w), int(h), int(x), int(y), title))
    return sorted(windows, key=lambda w: (w.y, w.x))


def eventually(check, message, seconds: float = 10.0):
    """Wait for ``check()`` to hold (the X server handles a client that left a moment after it left)."""
    deadline = time.monotonic() + seconds
    while not (value := check()):
        if time.monotonic() > deadline:
            pytest.fail(message())
        time.sleep(0.02)
    return value


def no_hwdisplay_window(display: str) -> None:
    eventually(lambda: hwdisplay_windows(display) == [],
               lambda: f"hwdisplay windows remain: {hwdisplay_windows(display)}")


def viewable(display: str, window: XWindow) -> bool:
    info = _x_tool("xwininfo", "-id", window.id, "-display", display)
    return info.returncode == 0 and b"Map State: IsViewable" in info.stdout


def screenshot(display: str) -> np.ndarray:
    """The whole screen as the X server has it, ``xwd -root``: height × width × 3, uint8 RGB."""
    dump = _x_tool("xwd", "-root", "-silent", "-display", display)
    assert dump.returncode == 0, dump.stderr
    return parse_xwd(dump.stdout).rgb


class _Event(ctypes.Structure):
    """The leading fields of XCreateWindowEvent; XMapEvent, XUnmapEvent and XDestroyWindowEvent share
    them up to ``window`` (their ``event`` sits where CreateNotify has ``parent``)."""

    _fields_ = [("type", ctypes.c_int), ("serial", ctypes.c_ulong), ("send_event", ctypes.c_int),
                ("display", ctypes.c_void_p), ("parent", ctypes.c_ulong), ("window", ctypes.c_ulong),
                ("x", ctypes.c_int), ("y", ctypes.c_int), ("width", ctypes.c_int), ("height", ctypes.c_int)]


CREATE_NOTIFY, DESTROY_NOTIFY, MAP_NOTIFY = 16, 17, 19
SUBSTRUCTURE_NOTIFY_MASK = 1 << 19


@dataclass
class WindowWatch:
    """What happened to the root window's children while watching: created (id -> width, height), mapped,
    destroyed. ``opened`` leaves out GLFW's own 1x1 helper window, which ``glfwInit`` creates and never
    maps; any other window counts, even one destroyed again before anyone could see it."""

    created: dict[int, tuple[int, int]] = field(default_factory=dict)
    mapped: set[int] = field(default_factory=set)
    destroyed: set[int] = field(default_factory=set)

    @property
    def opened(self) -> set[int]:
        return {w for w, (width, height) in self.created.items() if width * height > 1} | self.mapped


def _library(name: str, package: str) -> ctypes.CDLL:
    found = ctypes.util.find_library(name)
    if found is None:
        pytest.fail(f"lib{name} not found (Debian {package})")
    return ctypes.CDLL(found)


def libx11() -> ctypes.CDLL:
    """libX11 with the signatures used here (GLFW's X11 platform needs the library anyway)."""
    x = _library("X11", "libx11-6")
    vp, ul = ctypes.c_void_p, ctypes.c_ulong
    x.XOpenDisplay.restype, x.XOpenDisplay.argtypes = vp, [ctypes.c_char_p]
    x.XDefaultRootWindow.restype, x.XDefaultRootWindow.argtypes = ul, [vp]
    x.XSelectInput.argtypes = [vp, ul, ctypes.c_long]
    x.XSync.argtypes = [vp, ctypes.c_int]
    x.XPending.argtypes = [vp]
    x.XNextEvent.argtypes = [vp, vp]
    x.XCloseDisplay.argtypes = [vp]
    x.XSetInputFocus.argtypes = [vp, ul, ctypes.c_int, ul]
    x.XKeysymToKeycode.restype, x.XKeysymToKeycode.argtypes = ctypes.c_ubyte, [vp, ul]
    return x


def open_display(x: ctypes.CDLL, display: str) -> int:
    dpy = x.XOpenDisplay(display.encode())
    if not dpy:
        pytest.fail(f"libX11 cannot open display {display}")
    return dpy


XK_ESCAPE, XK_Q, XK_SPACE, XK_RIGHT = 0xFF1B, 0x71, 0x20, 0xFF53
REVERT_TO_PARENT, CURRENT_TIME = 2, 0


def send_key(display: str, window: XWindow, keysym: int) -> None:
    """Focus ``window`` and press and release a key through the server's XTEST extension: the event
    reaches the window as a keyboard would send it (Debian libxtst6, a dependency of x11-utils)."""
    x, xtst = libx11(), _library("Xtst", "libxtst6")
    xtst.XTestFakeKeyEvent.argtypes = [ctypes.c_void_p, ctypes.c_uint, ctypes.c_int, ctypes.c_ulong]
    dpy = open_display(x, display)
    try:
        x.XSetInputFocus(dpy, int(window.id, 16), REVERT_TO_PARENT, CURRENT_TIME)
        code = x.XKeysymToKeycode(dpy, keysym)
        assert code, f"no keycode for keysym {keysym:#x}"
        xtst.XTestFakeKeyEvent(dpy, code, 1, CURRENT_TIME)
        xtst.XTestFakeKeyEvent(dpy, code, 0, CURRENT_TIME)
        x.XSync(dpy, 0)
    finally:
        x.XCloseDisplay(dpy)


class RootWatcher:
    """A second X client (plain libX11, not GLFW) selecting SubstructureNotify on the root window."""

    def __init__(self, display: str) -> None:
        x = self.x = libx11()
        self.dpy = open_display(x, display)
        x.XSelectInput(self.dpy, x.XDefaultRootWindow(self.dpy), SUBSTRUCTURE_NOTIFY_MASK)
        x.XSync(self.dpy, 0)  # from here on, every change under the root is reported to us
        self.watch = WindowWatch()

    def poll(self) -> WindowWatch:
        """Take in every event the server generated up to now (XSync is a round trip)."""
        self.x.XSync(self.dpy, 0)
        buffer = (ctypes.c_long * 24)()  # sizeof(XEvent)
        event = ctypes.cast(buffer, ctypes.POINTER(_Event)).contents
        while self.x.XPending(self.dpy):
            self.x.XNextEvent(self.dpy, buffer)
            if event.type == CREATE_NOTIFY:
                self.watch.created[event.window] = (event.width, event.height)
            elif event.type == MAP_NOTIFY:
                self.watch.mapped.add(event.window)
            elif event.type == DESTROY_NOTIFY:
                self.watch.destroyed.add(event.window)
        return self.watch

    def __enter__(self) -> RootWatcher:
        return self

    def __exit__(self, *exc) -> None:
        self.poll()
        self.x.XCloseDisplay(self.dpy)


# -- a result directory and prototypes made for the test --------------------------------------------------
def layer_images(distinct: bool) -> dict[str, list[np.ndarray]]:
    """Two subframes of a front and a back layer (uint16, HEIGHT × WIDTH × 3): ramps that need the dither,
    checkers that show any shift or flip. ``distinct``: subframe 1 is the negative of subframe 0."""
    y, x = np.mgrid[0:HEIGHT, 0:WIDTH].astype(np.int64)
    ramp_x, ramp_y = x * 65535 // (WIDTH - 1), y * 65535 // (HEIGHT - 1)
    front = np.stack([ramp_x, ramp_y, (x // 8 + y // 8) % 2 * 65535], axis=-1)
    back = np.stack([(x // 4 + y // 2) % 3 * 30000 + 5000, 65535 - ramp_x, (x + y) * 65535 // (WIDTH + HEIGHT - 2)],
                    axis=-1)
    out = {}
    for name, image in (("front", front), ("back", back)):
        image = image.astype(np.uint16)
        out[name] = [image, (65535 - image).astype(np.uint16) if distinct else image.copy()]
    return out


def write_result(directory: Path, images: dict[str, list[np.ndarray]]) -> Path:
    (directory / "layers").mkdir(parents=True)
    # a dual-layer record of one view (layers in the screen plane: no margin), as the result schema wants it
    lattice = {"frames": 1, "views_y": 1, "views_x": 1, "height": HEIGHT, "width": WIDTH, "channels": 3}
    config = {"rank": 2, "layer_depths": [0.0, 0.0], "layer_scale": 1.0, "margin": [0, 0],
              "layer_shape": [HEIGHT, WIDTH]}
    (directory / "result.json").write_text(json.dumps({"display": "dual-layer", "lattice": lattice,
                                                       "display_config": config}))
    for name, subframes in images.items():
        for m, image in enumerate(subframes):
            write_png_levels(directory / "layers" / f"{name}_{m:02d}.png", image)
    return directory


def write_prototype(path: Path, layout: str, monitor: str = "screen",
                    front_resolution: tuple[int, int] = (WIDTH, HEIGHT)) -> Path:
    panels = []
    for name, (x, y) in POSITIONS.items():
        w, h = front_resolution if name == "front" else (WIDTH, HEIGHT)
        mon = monitor if name == "front" else "screen"
        panels.append(f'[[panels]]\nname = "{name}"\nmonitor = {json.dumps(mon)}\nresolution = [{w}, {h}]\n'
                      f"refresh_hz = 60\nbit_depth = 8\nfullscreen = false\nwindow_position = [{x}, {y}]\n")
    path.write_text(f'name = "xvfb-{layout}"\nlayout = "{layout}"\n\n' + "\n".join(panels))
    return path


def expected_windows(layout: str) -> list[tuple[int, int, int, int]]:
    """``(x, y, width, height)`` of the windows each layout must open, top to bottom."""
    rects = [(x, y, WIDTH, HEIGHT) for x, y in POSITIONS.values()]
    if layout == "windows":
        return rects
    x0, y0 = min(r[0] for r in rects), min(r[1] for r in rects)
    x1, y1 = max(r[0] + r[2] for r in rects), max(r[1] + r[3] for r in rects)
    return [(x0, y0, x1 - x0, y1 - y0)]


def expected_titles(layout: str) -> list[str]:
    """The window titles of each layout, top to bottom: one per panel, or the span window naming both."""
    return ["hwdisplay — front", "hwdisplay — back"] if layout == "windows" else ["hwdisplay — front + back"]


PLAY_HINT = "hwdisplay play: Esc/Q quit, Space pause/resume, Right/N step one subframe while paused"


def start_play(result: Path, prototype: Path, env: dict[str, str], frames: int = 100000) -> subprocess.Popen:
    return subprocess.Popen([*HWDISPLAY, "play", str(result), "--prototype", str(prototype), "--frames", str(frames)],
                            env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def stop(proc: subprocess.Popen) -> None:
    if proc.poll() is None:
        proc.kill()
        proc.communicate()


def terminate(proc: subprocess.Popen) -> None:
    """SIGTERM first, so a playback still running blanks the LEDs on its way out; then :func:`stop`."""
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
    stop(proc)


def wait_for_windows(display: str, count: int, proc: subprocess.Popen) -> list[XWindow]:
    """Wait until ``count`` hwdisplay windows are mapped (the process still running)."""
    deadline = time.monotonic() + STARTUP_S
    while True:
        if proc.poll() is not None:
            out, err = proc.communicate()
            pytest.fail(f"hwdisplay play exited with {proc.returncode} before its windows showed:\n{out}{err}")
        windows = hwdisplay_windows(display)
        if len(windows) == count and all(viewable(display, w) for w in windows):
            # list them again: the first list may predate the move that comes before the map
            return hwdisplay_windows(display)
        if time.monotonic() > deadline:
            pytest.fail(f"no {count} mapped hwdisplay window(s) after {STARTUP_S:g} s, have {windows}")
        time.sleep(0.05)


def shown_subframe(view: np.ndarray, expected: list[np.ndarray]) -> int | None:
    """Which subframe ``view`` shows exactly (``None``: none of them)."""
    return next((m for m, image in enumerate(expected) if np.array_equal(view, image)), None)


# -- 1. the screenshot shows exactly what the shader must write -------------------------------------------
@pytest.mark.parametrize("distinct", [False, True], ids=["equal-subframes", "distinct-subframes"])
@pytest.mark.parametrize("layout", ["span", "windows"])
def test_windows_show_the_scanout_of_a_subframe_on_every_panel(xvfb, tmp_path, layout, distinct):
    images = layer_images(distinct)
    result = write_result(tmp_path / "result", images)
    prototype_path = write_prototype(tmp_path / "prototype.toml", layout)
    prototype = load_prototype(prototype_path)
    expected = {name: [prototype.panel(name).calibration.scanout(im, (HEIGHT, WIDTH)) for im in subframes]
                for name, subframes in images.items()}
    assert not np.array_equal(expected["front"][0], expected["back"][0])
    assert np.array_equal(expected["front"][0], expected["front"][1]) != distinct

    proc = start_play(result, prototype_path, display_env(xvfb))
    try:
        windows = wait_for_windows(xvfb, len(expected_windows(layout)), proc)
        assert [(w.x, w.y, w.width, w.height) for w in windows] == expected_windows(layout)
        assert [w.title for w in windows] == expected_titles(layout)

        # the first mapped frame may not be drawn yet: look until every panel shows one subframe exactly
        deadline = time.monotonic() + SHOW_S
        while True:
            shot = screenshot(xvfb)
            views = {name: shot[y : y + HEIGHT, x : x + WIDTH] for name, (x, y) in POSITIONS.items()}
            shown = {name: shown_subframe(views[name], expected[name]) for name in POSITIONS}
            if all(m is not None for m in shown.values()):
                break
            if time.monotonic() > deadline or proc.poll() is not None:
                write_png(tmp_path / "screenshot.png", shot / 255.0, bits=8)
                wrong = {name: [int(np.count_nonzero(np.any(views[name] != e, axis=-1))) for e in expected[name]]
                         for name in POSITIONS}
                pytest.fail(f"panels never showed a subframe exactly; differing pixels per subframe {wrong} "
                            f"(screenshot: {tmp_path / 'screenshot.png'})")
            time.sleep(0.02)
        if layout == "span":  # one window, one swap: every panel shows the same subframe
            assert shown["front"] == shown["back"], shown
    finally:
        if proc.poll() is None:
            proc.send_signal(signal.SIGTERM)
        try:
            out, err = proc.communicate(timeout=STARTUP_S)
        except subprocess.TimeoutExpired:
            stop(proc)
            pytest.fail("hwdisplay play did not quit on SIGTERM")

    assert proc.returncode == 0, f"exit {proc.returncode}: {out}{err}"
    assert out.splitlines()[0] == PLAY_HINT  # printed when the panels start, before any summary
    assert f"timing record -> {result / 'timing.json'}" in out
    timing = json.loads((result / "timing.json").read_text())
    assert timing["frames"] > 0 and len(timing["timestamps_s"]) == timing["frames"]
    no_hwdisplay_window(xvfb)


# -- 2. bad input: one line, the right status, and no window ever opened ---------------------------------
def _missing_monitor(tmp_path: Path) -> tuple[Path, Path]:
    return write_result(tmp_path / "r", layer_images(False)), write_prototype(tmp_path / "p.toml", "span", "DP-9")


def _wrong_resolution(tmp_path: Path) -> tuple[Path, Path]:
    return (write_result(tmp_path / "r", layer_images(False)),
            write_prototype(tmp_path / "p.toml", "windows", front_resolution=(100, HEIGHT)))


def _missing_subframe(tmp_path: Path) -> tuple[Path, Path]:
    result = write_result(tmp_path / "r", layer_images(True))
    (result / "layers" / "back_01.png").unlink()
    return result, write_prototype(tmp_path / "p.toml", "span")


def _overlapping(tmp_path: Path) -> tuple[Path, Path]:
    prototype = write_prototype(tmp_path / "p.toml", "windows")
    text = prototype.read_text()
    x, y = POSITIONS["back"]
    fx, fy = POSITIONS["front"]
    prototype.write_text(text.replace(f"window_position = [{x}, {y}]", f"window_position = [{fx + 10}, {fy + 5}]"))
    return write_result(tmp_path / "r", layer_images(False)), prototype


def _good(tmp_path: Path) -> tuple[Path, Path]:
    return write_result(tmp_path / "r", layer_images(False)), write_prototype(tmp_path / "p.toml", "span")


@pytest.mark.parametrize(
    ("make", "with_display", "status", "prefix", "needles"),
    [
        (_missing_monitor, True, 2, "error", ["'DP-9' not found", "connected: 0 'screen' 1280x800"]),
        (_wrong_resolution, True, 2, "error", ["'front' is 100x64", "front layer is 96x64"]),
        (_missing_subframe, True, 2, "error", ["back_01.png", "subframe 1 of layer 'back' is missing"]),
        (_overlapping, True, 2, "error", ["panels 'front' and 'back' overlap on the screen", "window_position"]),
        (_good, False, 1, "device error", ["no display", "DISPLAY"]),
    ],
    ids=["missing-monitor", "wrong-resolution", "missing-subframe", "overlapping", "no-display"],
)
def test_bad_input_is_one_line_and_opens_no_window(xvfb, tmp_path, make, with_display, status, prefix, needles):
    result, prototype = make(tmp_path)
    with RootWatcher(xvfb) as watcher:
        proc = start_play(result, prototype, display_env(xvfb if with_display else None), frames=3)
        try:
            out, err = proc.communicate(timeout=STARTUP_S)
        finally:
            stop(proc)
        # the server tears an exited client down a moment later: wait until every window it made is gone
        # (finding the monitor missing takes GLFW, so that run must have made at least GLFW's helper window)
        needs_glfw = make in (_missing_monitor, _overlapping)

        def client_gone():
            w = watcher.poll()
            return w if (w.created or not needs_glfw) and set(w.created) <= w.destroyed else None

        watch = eventually(client_gone, lambda: f"the client's windows were not all destroyed: {watcher.watch}")
    lines = err.strip().splitlines()
    assert proc.returncode == status, f"{out}{err}"
    assert len(lines) == 1 and lines[0].startswith(f"hwdisplay play: {prefix}: "), err
    for needle in needles:
        assert needle in lines[0]
    assert not (result / "timing.json").exists()
    # not even briefly: the watcher saw every window created or mapped during the run
    assert watch.opened == set(), watch
    assert hwdisplay_windows(xvfb) == []


# -- 3. in-process: a failing run closes its windows, GLFW starts again; Esc quits -------------------------
@pytest.fixture
def live(xvfb, monkeypatch, tmp_path):
    """``DISPLAY`` on the Xvfb server for this process; the sequence and a prototype factory."""
    monkeypatch.setenv("DISPLAY", xvfb)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    sequence = read_result_layers(write_result(tmp_path / "result", layer_images(True)))
    return sequence, lambda layout: load_prototype(write_prototype(tmp_path / f"{layout}.toml", layout))


@pytest.mark.parametrize("layout", ["span", "windows"])
def test_a_window_failing_mid_run_is_closed_and_glfw_starts_again(xvfb, live, layout):
    sequence, prototype_for = live
    prototype = prototype_for(layout)
    during: list[list[XWindow]] = []

    def fail_at_flip_5(flip):
        if flip.index == 2:
            during.append(hwdisplay_windows(xvfb))
        if flip.index == 5:
            raise RuntimeError("injected fault at flip 5")

    with RootWatcher(xvfb) as watcher:
        with pytest.raises(RuntimeError, match="injected fault at flip 5"):
            play_live(sequence, prototype, on_flip=fail_at_flip_5)
        watch = watcher.poll()
    assert len(during) == 1 and len(during[0]) == len(expected_windows(layout))
    assert hwdisplay_windows(xvfb) == []
    assert len(watch.mapped) == len(expected_windows(layout)), watch
    # this process is still connected: only close() and glfw.terminate() can have destroyed them,
    # GLFW's helper window included
    assert watch.created and set(watch.created) <= watch.destroyed, watch

    record = play_live(sequence, prototype, frames=3)  # GLFW initialises again in the same process
    assert isinstance(record, TimingRecord) and len(record.timestamps) == 3 * sequence.rank
    assert hwdisplay_windows(xvfb) == []


@pytest.mark.parametrize("layout", ["span", "windows"])
def test_escape_stops_the_loop_and_returns_the_timing_record(xvfb, live, layout):
    sequence, prototype_for = live
    out = LiveOutput(prototype_for(layout), 2 * sequence.rank)
    with out:
        assert len(hwdisplay_windows(xvfb)) == len(expected_windows(layout))
        record = play(out, sequence, None, lambda flip: out.press("escape") if flip.index == 3 else None)
    assert isinstance(record, TimingRecord)
    assert len(record.timestamps) == 4  # the key is read before the next subframe is shown
    assert out.closed and hwdisplay_windows(xvfb) == []


@pytest.mark.parametrize("keysym", [XK_ESCAPE, XK_Q], ids=["escape", "q"])
@pytest.mark.parametrize("layout", ["span", "windows"])
def test_a_key_pressed_on_the_x_server_quits_the_loop(xvfb, live, layout, keysym):
    """The path a keyboard takes: X server -> GLFW key callback -> ``keys()`` -> the loop returns."""
    sequence, prototype_for = live
    sent: list[float] = []

    def press_at_flip_3(flip):
        if flip.index == 3:
            send_key(xvfb, hwdisplay_windows(xvfb)[-1], keysym)
            sent.append(time.monotonic())
        elif sent and time.monotonic() - sent[0] > SHOW_S:  # not a timing check: only ends a hung run
            raise RuntimeError(f"the key press never reached the loop ({flip.index} flips)")

    record = play_live(sequence, prototype_for(layout), on_flip=press_at_flip_3)
    assert isinstance(record, TimingRecord) and sent and len(record.timestamps) >= 4
    assert hwdisplay_windows(xvfb) == []


def test_a_two_second_pause_is_acknowledged_and_left_out_of_the_drop_count(xvfb, live):
    """Space, then Right a second later, then Space after two seconds, pressed on the X server: each is one
    line for the operator, the step shows the next subframe, and the pause's refreshes, made slow here (30 ms
    each, over 1.2 periods of 60 Hz, as a camera exposing each might), are none of the record's drops."""
    sequence, prototype_for = live
    lines: list[str] = []
    state: dict[str, object] = {}

    def press(name: str, keysym: int) -> None:
        if name not in state:
            state[name] = time.monotonic()
            send_key(xvfb, state["window"], keysym)

    def on_flip(flip):
        if flip.index == 0:
            state["window"], state["start"] = hwdisplay_windows(xvfb)[-1], time.monotonic()
        elif time.monotonic() - state["start"] > STARTUP_S:  # not a timing check: only ends a hung run
            raise RuntimeError(f"the keys never reached the loop ({flip.index} flips; {lines})")
        if flip.index == 3:
            press("space", XK_SPACE)
        if lines[-1].startswith(("paused", "step")):
            paused_at = state.setdefault("paused", time.monotonic())
            state.setdefault("positions", []).append(flip.position)
            time.sleep(0.03)
            if time.monotonic() - paused_at >= 1.0:
                press("right", XK_RIGHT)
            if time.monotonic() - paused_at >= 2.0 and lines[-1].startswith("step"):
                press("resume", XK_SPACE)
        elif lines[-1].startswith("resumed"):
            press("escape", XK_ESCAPE)

    record = play_live(sequence, prototype_for("windows"), on_flip=on_flip, notify=lines.append)
    assert lines[0] == "Esc/Q quit, Space pause/resume, Right/N step one subframe while paused"
    assert len(lines) == 4, lines
    pause = re.fullmatch(r"paused on frame 0, subframe (\d) \(Space resumes, Right/N steps\)", lines[1])
    step = re.fullmatch(r"step to frame 0, subframe (\d)", lines[2])
    assert pause and step and lines[3] == f"resumed at frame 0, subframe {step[1]}", lines
    assert int(step[1]) == (int(pause[1]) + 1) % sequence.rank
    held = state["positions"]  # the paused subframe, then the next one after the step
    assert held[0] + 1 == held[-1] and sorted(set(held)) == [held[0], held[-1]]
    paused = [i for i, p in enumerate(record.paused) if p]
    assert paused == list(range(paused[0], paused[0] + len(paused))) and len(paused) >= len(held)
    slow = np.flatnonzero(np.diff(record.timestamps) > 1.2 / 60) + 1
    assert np.isin(np.arange(paused[0] + 1, paused[-1] + 1), slow).all()  # each of them would have been a drop
    s = record.summary()
    assert set(s["dropped_at"]).isdisjoint(range(paused[0], paused[-1] + 2)) and s["paused_flips"] == len(paused)
    assert s["paused_s"] >= 2.0
    assert hwdisplay_windows(xvfb) == []


def test_monitors_lists_the_x_screen_and_says_why_when_there_is_none(xvfb):
    listed = subprocess.run([*HWDISPLAY, "monitors"], env=display_env(xvfb), capture_output=True, text=True,
                            timeout=60)
    assert listed.returncode == 0, listed.stderr
    assert re.search(r"0: 'screen' at 0,0, \d+x\d+ mm, now 1280x800@\d+Hz", listed.stdout)
    assert "modes: 1280x800@" in listed.stdout
    assert "serial ports:" in listed.stdout and "USB devices:" in listed.stdout
    headless = subprocess.run([*HWDISPLAY, "monitors"], env=display_env(None), capture_output=True, text=True,
                              timeout=60)
    assert headless.returncode == 0 and "unavailable: no display" in headless.stdout


# -- 4. HDR playback: the LCD in a real window, the LEDs on the backlight emulator ------------------------
HDR_FRAMES, HDR_GRID, HDR_MAX_TOTAL, HDR_MAX_PER_LED = 3, (4, 2), 0.5, 0.9
HDR_LEDS = HDR_GRID[0] * HDR_GRID[1]
HDR_POSITION = POSITIONS["front"]


def write_hdr_result(directory: Path) -> tuple[list[np.ndarray], np.ndarray]:
    """An HDR result (``hdr synth``'s format) of ``HDR_FRAMES`` distinct WIDTH × HEIGHT LCD frames (16-bit RGB)
    and ``leds.csv`` for the ``HDR_GRID``; returns (LCD levels per frame, LED levels per frame)."""
    rng = np.random.default_rng(7)
    (directory / "lcd").mkdir(parents=True)
    lcd = []
    for f in range(HDR_FRAMES):
        levels = rng.integers(0, 65536, (HEIGHT, WIDTH, 3), dtype=np.int64).astype(np.uint16)
        write_png_levels(directory / "lcd" / f"lcd_{f:03d}.png", levels)
        lcd.append(levels)
    leds = np.round(rng.uniform(0.3, 1.0, (HDR_FRAMES, HDR_LEDS)), 6)
    leds[:, 0] = (np.arange(HDR_FRAMES) + 1) / 10  # LED 0 names the frame
    np.savetxt(directory / "leds.csv", leds, delimiter=",", fmt="%.6f")
    (directory / "result.json").write_text(json.dumps({"display": "hdr", "frames": HDR_FRAMES,
                                                       "led_grid": list(HDR_GRID), "lcd_size": [WIDTH, HEIGHT]}))
    return lcd, leds


def write_hdr_prototype(path: Path, url: str) -> Path:
    """One windowed LCD panel ``lcd`` on the Xvfb screen and a native-protocol backlight at ``url``."""
    x, y = HDR_POSITION
    path.write_text(f'name = "xvfb-hdr"\n\n[[panels]]\nname = "lcd"\nmonitor = "screen"\n'
                    f"resolution = [{WIDTH}, {HEIGHT}]\nrefresh_hz = 60\nbit_depth = 8\nfullscreen = false\n"
                    f"window_position = [{x}, {y}]\n\n[backlight]\nurl = {json.dumps(url)}\n"
                    f'protocol = "native"\nleds = [{HDR_GRID[0]}, {HDR_GRID[1]}]\n'
                    f"max_total = {HDR_MAX_TOTAL}\nmax_per_led = {HDR_MAX_PER_LED}\n")
    return path


def start_hdr_play(result: Path, prototype: Path, backlight: str, env: dict[str, str],
                   *extra: str) -> subprocess.Popen:
    return subprocess.Popen([*HWDISPLAY, "hdr", "play", str(result), "--prototype", str(prototype),
                             "--backlight", backlight, *extra],
                            env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def quit_with_escape(display: str, window: XWindow, proc: subprocess.Popen) -> tuple[str, str]:
    """Press Esc in ``window`` and wait for ``hdr play`` to quit; its standard output and error."""
    send_key(display, window, XK_ESCAPE)
    try:
        return proc.communicate(timeout=STARTUP_S)
    except subprocess.TimeoutExpired:
        pytest.fail("hwdisplay hdr play did not quit on Esc")


@pytest.fixture
def led_emulator(tmp_path):
    """The backlight emulator (the firmware core on a pty) with the HDR grid's LED count, under ``tmp_path``."""
    from hwdisplay.drivers.backlight.emulator import DeviceEmulator

    (tmp_path / "dev").mkdir()
    with DeviceEmulator(HDR_LEDS, directory=tmp_path / "dev") as emulator:
        yield emulator


def test_hdr_play_shows_lcd_frames_in_the_window_and_led_levels_on_the_backlight(xvfb, tmp_path, led_emulator):
    from hwdisplay.drivers.backlight.driver import power_cap

    emu = led_emulator
    result = tmp_path / "result"
    lcd, leds = write_hdr_result(result)
    prototype_path = write_hdr_prototype(tmp_path / "hdr.toml", "virtual")  # the emulator comes by --backlight
    calibration = load_prototype(prototype_path).panel("lcd").calibration
    expected_lcd = [calibration.scanout(levels, (HEIGHT, WIDTH)) for levels in lcd]
    expected_leds = [power_cap(row, HDR_LEDS, HDR_MAX_TOTAL, HDR_MAX_PER_LED) for row in leds]
    assert len({image.tobytes() for image in expected_lcd}) == HDR_FRAMES  # distinct on the screen
    assert len({row.tobytes() for row in expected_leds}) == HDR_FRAMES  # and on the LEDs
    assert any(int(np.rint(row * 65535).sum()) > HDR_MAX_TOTAL * 65535 * HDR_LEDS for row in leds)  # the cap acts
    assert emu.blanked and emu.frames == []

    # 10 frames/s: each LCD frame stays up for 6 refreshes (only so screenshots can catch several of them)
    timing = tmp_path / "hdr-timing.json"
    # --max-missed 1: Xvfb flips far faster than a real 60 Hz panel, so the driver supersedes frames the pty
    # cannot carry in time (checked below: skipped, never reordered), which is no failure here
    proc = start_hdr_play(result, prototype_path, emu.path, display_env(xvfb), "--loop", "--frame-rate", "10",
                          "--timing", str(timing), "--max-missed", "1")
    try:
        [window] = wait_for_windows(xvfb, 1, proc)
        assert (window.x, window.y, window.width, window.height) == (*HDR_POSITION, WIDTH, HEIGHT)
        assert window.title == "hwdisplay — lcd"

        # the LCD: a screenshot shows one frame's scan-out exactly; keep looking until two different frames
        # were seen (the first mapped frame may not be drawn yet)
        x, y = HDR_POSITION
        seen: set[int] = set()
        deadline = time.monotonic() + SHOW_S
        while len(seen) < 2:
            shot = screenshot(xvfb)
            view = shot[y : y + HEIGHT, x : x + WIDTH]
            shown = shown_subframe(view, expected_lcd)
            if shown is not None:
                seen.add(shown)
            elif seen:  # once a frame was drawn, every screenshot must show one of them exactly
                write_png(tmp_path / "screenshot.png", shot / 255.0, bits=8)
                wrong = [int(np.count_nonzero(np.any(view != e, axis=-1))) for e in expected_lcd]
                pytest.fail(f"the window shows no LCD frame exactly (differing pixels per frame {wrong}; "
                            f"screenshot: {tmp_path / 'screenshot.png'})")
            if len(seen) < 2 and (time.monotonic() > deadline or proc.poll() is not None):
                write_png(tmp_path / "screenshot.png", shot / 255.0, bits=8)
                pytest.fail(f"the window showed LCD frames {sorted(seen)} only (exit status {proc.poll()}; "
                            f"screenshot: {tmp_path / 'screenshot.png'})")
            time.sleep(0.02)

        # the LEDs: every frame the device showed is one row of leds.csv after the power cap, all rows appear
        def all_rows_shown() -> bool:
            return {row.tobytes() for row in expected_leds} <= {s.levels.tobytes() for s in list(emu.frames)}

        assert emu.wait_for(all_rows_shown, SHOW_S), f"the device showed {len(emu.frames)} frame(s), not every row"
        assert not emu.blanked
        out, err = quit_with_escape(xvfb, window, proc)
    finally:
        terminate(proc)

    assert proc.returncode == 0, f"exit {proc.returncode}: {out}{err}"
    assert re.search(r"^hdr play: \d+ frame\(s\) \(6 refresh\(es\) each\).*backlight: \d+ frame\(s\) sent", out,
                     re.MULTILINE), out
    assert out.splitlines()[0] == "hwdisplay hdr play: Esc/Q quit, Space pause/resume", out
    # the timing record, as play writes it: every flip, both drop thresholds, nothing in the result directory
    assert f"timing record -> {timing}" in out and not (result / "timing.json").exists()
    record = json.loads(timing.read_text())
    assert record["frames"] > 6 and len(record["timestamps_s"]) == record["frames"] and record["refresh_hz"] == 60
    assert record["drop_threshold_s"] == pytest.approx(1.2 / 60) and "measured_drop_threshold_s" in record
    # after the process exits the LEDs are blank: a BLANK from the driver, not the device's keep-alive timeout
    assert emu.wait_for(lambda: emu.blanked, 3.0), "the LEDs were left lit"
    assert emu.blanks[-1].reason == "blank", emu.blanks
    shown = list(emu.frames)
    rows = [next((f for f, e in enumerate(expected_leds) if np.array_equal(s.levels, e)), None) for s in shown]
    assert None not in rows, f"the device showed levels that are no capped row of leds.csv: {shown[rows.index(None)]}"
    # in the order sent: each shown frame newer than the last (the driver may supersede frames it could not send
    # in time, and Xvfb flips far faster than a real 60 Hz panel, so frames can be skipped, never reordered)
    assert all(0 < (b.seq - a.seq) % 65536 < 32768 for a, b in zip(shown, shown[1:], strict=False)), \
        [s.seq for s in shown]  # 16-bit sequence numbers
    assert emu.counters()["stale"] == 0 and emu.counters()["bad_crc"] == 0, emu.counters()
    assert all(int(s.levels.astype(np.int64).sum()) <= int(HDR_MAX_TOTAL * 65535 * HDR_LEDS) for s in shown)
    no_hwdisplay_window(xvfb)


def test_a_still_hdr_result_is_held_on_the_live_panel_until_esc(xvfb, tmp_path, led_emulator):
    """One LCD frame and one row of LED levels, played live without --loop or --frames: the window keeps
    showing the frame and the LEDs stay lit (a still is held, as ``play`` holds a light field) until Esc,
    which exits 0 and blanks the LEDs. It used to show one refresh and exit."""
    from hwdisplay.drivers.backlight.driver import power_cap

    emu = led_emulator
    result = tmp_path / "still"
    lcd, leds = write_hdr_result(result)
    for f in range(1, HDR_FRAMES):
        (result / "lcd" / f"lcd_{f:03d}.png").unlink()
    np.savetxt(result / "leds.csv", leds[:1], delimiter=",", fmt="%.6f")
    record = json.loads((result / "result.json").read_text())
    (result / "result.json").write_text(json.dumps({**record, "frames": 1}))
    prototype = write_hdr_prototype(tmp_path / "hdr.toml", "virtual")
    expected = load_prototype(prototype).panel("lcd").calibration.scanout(lcd[0], (HEIGHT, WIDTH))
    proc = start_hdr_play(result, prototype, emu.path, display_env(xvfb))
    try:
        [window] = wait_for_windows(xvfb, 1, proc)
        x, y = HDR_POSITION
        eventually(lambda: np.array_equal(screenshot(xvfb)[y : y + HEIGHT, x : x + WIDTH], expected) or None,
                   lambda: "the still LCD frame never appeared")
        assert emu.wait_frames(1, SHOW_S)
        time.sleep(1.0)  # many refreshes later: still up, LEDs lit
        assert proc.poll() is None, proc.communicate()
        assert np.array_equal(screenshot(xvfb)[y : y + HEIGHT, x : x + WIDTH], expected)
        assert not emu.blanked
        assert np.array_equal(emu.levels, power_cap(leds[0], HDR_LEDS, HDR_MAX_TOTAL, HDR_MAX_PER_LED))
        out, err = quit_with_escape(xvfb, window, proc)
    finally:
        terminate(proc)
    assert proc.returncode == 0, f"exit {proc.returncode}: {out}{err}"
    assert emu.wait_for(lambda: emu.blanked, 3.0) and emu.blanks[-1].reason == "blank"
    # what it was: a still held for a time (over the second slept above), not a count of its refreshes
    assert re.search(r"^hdr play: held a still for \d+\.\d s, \d+ flips at 60 Hz", out, re.MULTILINE), out
    assert f"timing record -> {result / 'timing.json'}" in out  # the default: beside the result, as for play
    assert json.loads((result / "timing.json").read_text())["frames"] > 1


def test_hdr_play_with_a_missing_backlight_fails_naming_it_and_opens_no_window(xvfb, tmp_path):
    result = tmp_path / "result"
    write_hdr_result(result)
    missing = str(tmp_path / "ttyMISSING0")
    prototype = write_hdr_prototype(tmp_path / "hdr.toml", "virtual")
    with RootWatcher(xvfb) as watcher:
        proc = start_hdr_play(result, prototype, f"serial://{missing}", display_env(xvfb), "--loop")
        try:
            out, err = proc.communicate(timeout=STARTUP_S)
        finally:
            stop(proc)

        def client_gone():
            w = watcher.poll()
            return w if set(w.created) <= w.destroyed else None

        watch = eventually(client_gone, lambda: f"the client's windows were not all destroyed: {watcher.watch}")
    lines = err.strip().splitlines()
    assert proc.returncode == 1, f"{out}{err}"
    assert len(lines) == 1 and lines[0].startswith("hwdisplay hdr play: device error: "), err
    assert missing in lines[0]
    assert watch.opened == set(), watch  # the backlight is opened before any window, so none ever appeared
    assert hwdisplay_windows(xvfb) == []


def test_hdr_play_stopped_by_sigterm_blanks_the_leds(xvfb, tmp_path, led_emulator):
    emu = led_emulator
    result = tmp_path / "result"
    write_hdr_result(result)
    prototype = write_hdr_prototype(tmp_path / "hdr.toml", "virtual")
    proc = start_hdr_play(result, prototype, emu.path, display_env(xvfb), "--loop")
    try:
        wait_for_windows(xvfb, 1, proc)
        assert emu.wait_frames(HDR_FRAMES, SHOW_S) and not emu.blanked
        proc.send_signal(signal.SIGTERM)
        try:
            out, err = proc.communicate(timeout=STARTUP_S)
        except subprocess.TimeoutExpired:
            pytest.fail("hwdisplay hdr play did not quit on SIGTERM")
    finally:
        stop(proc)
    no_hwdisplay_window(xvfb)
    assert emu.wait_for(lambda: emu.blanked, 3.0), "the LEDs were left lit"
    assert emu.blanks[-1].reason == "blank", f"blanked by {emu.blanks[-1].reason}, not by the driver (exit " \
                                             f"{proc.returncode}: {out}{err})"
    assert proc.returncode in (0, 130), f"exit {proc.returncode}: {out}{err}"
