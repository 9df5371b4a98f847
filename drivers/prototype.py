"""The prototype description: which panels a display has, where they are and how they are driven.

A prototype is a TOML file (an annotated example: ``calibration/example-prototype.toml``)::

    name = "dual-layer lab prototype"
    layout = "span"            # "span": one borderless window over all panels, one swap per subframe
                               # "windows": one window per panel, vsync on the last one only
    calibration = "lab-profile.toml"   # optional, relative to this file (drivers/calibration.py)

    [viewing]                  # optional: the geometry of synthesis for this prototype (hwdisplay/geometry.py)
    viewer_distance_mm = 500.0 # the viewer's distance from the front panel (default 500)
    fov_x_deg = 10.0           # the field of view the views span, horizontally and vertically (default 10, 10)
    fov_y_deg = 10.0
    display_plane_mm = 3.0     # the plane of disparity 0, as a position_mm (default: midway front to back)

    [[panels]]                 # front to back
    name = "front"             # which layer of a result it shows (front, back, …)
    monitor = "DP-1"           # monitor name, or its index in `hwdisplay monitors`
    resolution = [1920, 1080]  # width, height in pixels
    refresh_hz = 120           # 1-1000 Hz
    bit_depth = 8
    pixel_pitch_mm = 0.2715
    position_mm = 0.0          # distance of the layer from the front of the stack
    fullscreen = true          # false: a window at `window_position` on the monitor (tests, previews)
    window_position = [0, 0]   # panels must not overlap on the screen

    [backlight]                # optional: an LED backlight behind one panel, the HDR display (Sec. 5.4, Eq. 11)
    url = "serial:///dev/ttyACM0"   # or "/dev/ttyACM0", "usb:16c0:05dc", "socket://host:port", "loop://",
                               # "udp://host:port" (a network controller: WLED, DDP, TPM2.NET), "virtual"
    protocol = "native"        # native | adalight | tpm2 (drivers/backlight/PROTOCOL.md), or over udp://
                               # ddp | drgb | dnrgb | tpm2net | e131 (drivers/backlight/network.py)
    baudrate = 115200          # optional, serial ports: default the protocol's customary rate (native 1000000,
                               # adalight and tpm2 115200)
    leds = [32, 18]            # required: the LED grid, columns x rows (1x1 up to the LCD's pixel grid, at
                               # most 4096 LEDs)
    led_count = 576            # optional; must equal columns x rows
    positions = "leds.csv"     # optional: measured LED centres, one "x,y" line (LCD pixels) per LED in wire
                               # order (default: the centre of each cell of the grid)
    psf = "gaussian"           # or the path (relative to this file) of a measured kernel in EXR: odd size,
                               # at LCD pixel resolution
    psf_sigma = 1.0            # the Gaussian's sigma in LED pitches
    gains = "gains.csv"        # optional: measured LED gains, one value per line in wire order (default all 1)
    leakage = 0.001            # the LCD's transmittance when closed, in [0, 1)
    peak_nits = 4000.0         # full-white luminance
    max_total = 0.6            # host-side power cap: the most a frame draws, as a fraction of all LEDs at peak
    max_per_led = 1.0          # the most one LED is driven, as a fraction of its peak
    lcd = "lcd"                # the panel (a [[panels]] name) that is the HDR display's LCD; default: the
                               # only panel, else the one named "lcd"

An annotated HDR example: ``calibration/example-hdr-prototype.toml``. The LEDs are numbered row-major from
the top-left LED (as in ``leds.csv`` of an HDR result and on the wire). A calibration profile's ``[backlight]``
table (``hwdisplay calibrate --steps backlight``: ``psf``, ``psf_sigma``, ``positions``, ``gains``, paths relative
to the profile) replaces those keys of the prototype's.

All panels share one refresh rate: each presented subframe shows subframe m on every panel at once.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from hwdisplay.drivers.backlight.protocol import MAX_LEDS, PROTOCOLS
from hwdisplay.drivers.backlight_tables import led_gains, led_positions, profile_backlight
from hwdisplay.drivers.calibration import PanelCalibration, calibration_from_table, load_profile

from hwdisplay.errors import InputError
from hwdisplay.geometry import Viewing, viewing_from_table
from hwdisplay.io.config import read_toml
from hwdisplay.memory import check_allocation

LAYOUTS = ("span", "windows")
_BACKLIGHT_KEYS = {"url", "protocol", "baudrate", "leds", "led_count", "positions", "psf", "psf_sigma", "leakage",
                   "peak_nits", "max_total", "max_per_led", "lcd", "gains"}
#: Bytes per panel pixel of one subframe on its way out: 16-bit RGB levels, the float32 warp of the calibration,
#: the 64-bit LUT and dither integers per channel (``drivers/calibration.py``).
PANEL_BYTES_PER_PIXEL = 3 * (2 + 4 + 8 + 8)
_PANEL_KEYS = {"name", "monitor", "resolution", "refresh_hz", "bit_depth", "pixel_pitch_mm", "position_mm",
               "fullscreen", "window_position"}
_TOP_KEYS = {"name", "layout", "calibration", "panels", "backlight", "viewing"}


@dataclass
class PanelSpec:
    """One LCD panel of a prototype.

    Attributes
    ----------
    name
        The result layer it shows (``front``, ``back``, …).
    monitor
        Monitor name or index (live output only).
    resolution
        ``(width, height)`` in pixels.
    refresh_hz
        Refresh rate.
    bit_depth
        Bits per channel the panel shows (1…8).
    pixel_pitch_mm, position_mm
        Pixel pitch and the layer's distance from the front of the stack (for reports and geometry).
    fullscreen
        A fullscreen window on the monitor (``True``) or a plain window at ``window_position``.
    window_position
        ``(x, y)`` of the window relative to the monitor's origin, when not fullscreen.
    calibration
        The panel's output calibration (identity unless the prototype names a profile).
    """

    name: str
    resolution: tuple[int, int]
    refresh_hz: float = 60.0
    bit_depth: int = 8
    monitor: str | int = 0
    pixel_pitch_mm: float | None = None
    position_mm: float | None = None
    fullscreen: bool = True
    window_position: tuple[int, int] = (0, 0)
    calibration: PanelCalibration = field(default_factory=PanelCalibration)

    @property
    def width(self) -> int:
        """Panel width in pixels."""
        return self.resolution[0]

    @property
    def height(self) -> int:
        """Panel height in pixels."""
        return self.resolution[1]


@dataclass
class BacklightSpec:
    """The ``[backlight]`` table: the LED backlight of an HDR display (Sec. 5.4, Eq. 11).

    Attributes
    ----------
    leds
        The LED grid ``(columns, rows)``.
    url
        Where the controller is (:func:`hwdisplay.drivers.backlight.transport.open_transport`); ``"virtual"``: none.
    protocol
        ``native``, ``adalight`` or ``tpm2``; over ``udp://``, ``ddp``, ``drgb``, ``dnrgb``, ``tpm2net`` or
        ``e131``.
    baudrate
        The serial port's rate, or ``None``: the protocol's customary one
        (:func:`hwdisplay.drivers.backlight.transport.default_baudrate`).
    psf
        ``"gaussian"``, or the measured kernel's path as written in the file.
    psf_path
        The measured kernel's path, resolved against the prototype file (``None`` for the Gaussian).
    psf_sigma
        The Gaussian PSF's sigma in LED pitches.
    leakage
        The LCD's transmittance when closed.
    peak_nits
        Full-white luminance (all LEDs at peak, LCD open).
    max_total, max_per_led
        The host-side power caps (:func:`hwdisplay.drivers.backlight.driver.power_cap`), fractions in [0, 1].
    lcd
        The panel that is the HDR display's LCD.
    positions
        Measured LED centres ``(K, 2)`` as LCD pixel ``(x, y)``, in wire order, or ``None`` for the grid's
        cell centres.
    gains
        Measured LED gains ``(K,)`` (light per unit drive, relative), in wire order, or ``None`` for all 1.
    """

    leds: tuple[int, int]
    url: str = "virtual"
    protocol: str = "native"
    baudrate: int | None = None
    psf: str = "gaussian"
    psf_path: Path | None = None
    psf_sigma: float = 1.0
    leakage: float = 1e-3
    peak_nits: float = 4000.0
    max_total: float = 1.0
    max_per_led: float = 1.0
    lcd: str = "lcd"
    positions: np.ndarray | None = field(default=None, repr=False, compare=False)
    gains: np.ndarray | None = field(default=None, repr=False, compare=False)
    _kernel: np.ndarray | None = field(default=None, repr=False, compare=False)

    @property
    def columns(self) -> int:
        """LED columns."""
        return self.leds[0]

    @property
    def rows(self) -> int:
        """LED rows."""
        return self.leds[1]

    @property
    def led_count(self) -> int:
        """``columns × rows``: the LEDs per frame, row-major from the top-left."""
        return self.leds[0] * self.leds[1]

    def psf_kernel(self) -> np.ndarray | None:
        """The measured PSF kernel ``(h, w)`` float64 (odd size, at LCD pixel resolution; the channels of an RGB
        EXR are averaged), or ``None`` for the Gaussian.

        Raises
        ------
        InputError
            If the file is missing or unreadable, or the kernel is not odd-sized, finite, non-negative and
            non-zero.
        """
        if self.psf_path is None:
            return None
        if self._kernel is None:
            from hwdisplay.io.images import read_exr

            if not self.psf_path.is_file():
                raise InputError(f"backlight psf {self.psf_path}: file not found")
            kernel = np.asarray(read_exr(self.psf_path), dtype=np.float64).mean(axis=2)
            h, w = kernel.shape
            if h % 2 == 0 or w % 2 == 0:
                raise InputError(f"backlight psf {self.psf_path}: the kernel must be of odd size, got {w}x{h}")
            if not np.all(np.isfinite(kernel)) or kernel.min() < 0 or kernel.max() <= 0:
                raise InputError(f"backlight psf {self.psf_path}: the kernel must be finite, non-negative and "
                                 "not all zero")
            self._kernel = kernel
        return self._kernel


@dataclass
class Prototype:
    """A display prototype: its panels, front to back, how they are laid out on the desktop, and where they are
    seen from (``viewing``)."""

    panels: list[PanelSpec]
    name: str = "prototype"
    layout: str = "span"
    backlight: BacklightSpec | None = None
    source: Path | None = None
    viewing: Viewing = field(default_factory=Viewing)

    @property
    def refresh_hz(self) -> float:
        """The shared refresh rate of the panels."""
        return self.panels[0].refresh_hz

    @property
    def lcd(self) -> PanelSpec:
        """The HDR display's LCD panel (``backlight.lcd``).

        Raises
        ------
        InputError
            If the prototype has no ``[backlight]`` table.
        """
        if self.backlight is None:
            raise InputError(f"{self.source or 'prototype'}: has no [backlight] table (an HDR display needs one)")
        return self.panel(self.backlight.lcd)

    def panel(self, name: str) -> PanelSpec:
        """The panel showing layer ``name``."""
        for p in self.panels:
            if p.name == name:
                return p
        raise KeyError(name)

    def check_layers(self, layer_shapes: dict[str, tuple[int, int]]) -> None:
        """Raise ``InputError`` unless each panel has a layer of exactly its resolution and every layer a
        panel (a stack shown without one of its layers shows something else).

        ``layer_shapes`` maps a layer name to its ``(height, width)``.
        """
        where = self.source or "prototype"
        for p in self.panels:
            if p.name not in layer_shapes:
                raise InputError(f"{where}: panel {p.name!r} shows no layer of the result "
                                 f"(its layers: {', '.join(layer_shapes)})")
            h, w = layer_shapes[p.name]
            if (w, h) != p.resolution:
                raise InputError(f"{where}: panel {p.name!r} is {p.width}x{p.height} but the result's "
                                 f"{p.name} layer is {w}x{h} (synthesize for the panels with "
                                 "prototype, or fix resolution)", field="prototype")
        unshown = [name for name in layer_shapes if name not in {p.name for p in self.panels}]
        if unshown:
            raise InputError(f"{where}: no panel shows the result's layer(s) {', '.join(unshown)} (its panels: "
                             f"{', '.join(p.name for p in self.panels)})")

    @classmethod
    def virtual(cls, layer_shapes: dict[str, tuple[int, int]], refresh_hz: float = 60.0,
                bit_depth: int = 8) -> Prototype:
        """A virtual prototype with one panel per layer at exactly the layer's resolution."""
        return cls([PanelSpec(name, (w, h), refresh_hz, bit_depth) for name, (h, w) in layer_shapes.items()],
                   name="virtual")


def _number(value: Any, where: str, positive: bool = True) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise InputError(f"{where} must be a finite number, got {value!r}")
    if positive and not value > 0:
        raise InputError(f"{where} must be positive, got {value!r}")
    return float(value)


REFRESH_RANGE_HZ = (1.0, 1000.0)


def _refresh(value: Any, where: str) -> float:
    """A panel's refresh rate, within :data:`REFRESH_RANGE_HZ` (0.001 Hz would hold each flip 1000 s)."""
    hz = _number(value, where)
    low, high = REFRESH_RANGE_HZ
    if not low <= hz <= high:
        raise InputError(f"{where} must be {low:g}-{high:g} Hz, got {value!r}")
    return hz


def _pair(value: Any, where: str, positive: bool) -> tuple[int, int]:
    if (not isinstance(value, list) or len(value) != 2
            or not all(isinstance(v, int) and not isinstance(v, bool) for v in value)
            or (positive and min(value) < 1)):
        kind = "positive integers" if positive else "integers"
        raise InputError(f"{where} must be two {kind} [a, b], got {value!r}")
    return int(value[0]), int(value[1])


def _panel(table: dict[str, Any], i: int, path: Path, profile: dict[str, dict[str, Any]] | None,
           profile_path: Path | None) -> PanelSpec:
    where = f"{path}: panels[{i}]"
    unknown = set(table) - _PANEL_KEYS
    if unknown:
        raise InputError(f"{where}: unknown key(s) {', '.join(sorted(unknown))}")
    for key in ("name", "resolution"):
        if key not in table:
            raise InputError(f"{where}: missing {key!r}")
    name = table["name"]
    if not isinstance(name, str) or not name:
        raise InputError(f"{where}.name must be a non-empty string")
    monitor = table.get("monitor", 0)
    if isinstance(monitor, bool) or not isinstance(monitor, (str, int)):
        raise InputError(f"{where}.monitor must be a name or an index, got {monitor!r}")
    bits = table.get("bit_depth", 8)
    if isinstance(bits, bool) or not isinstance(bits, int) or not 1 <= bits <= 8:
        raise InputError(f"{where}.bit_depth must be an integer 1-8, got {bits!r}")
    resolution = _pair(table["resolution"], f"{where}.resolution", positive=True)
    check_allocation(f"{where}.resolution {resolution[0]}x{resolution[1]}",
                     resolution[0] * resolution[1] * PANEL_BYTES_PER_PIXEL)
    calibration = PanelCalibration(bits=bits)
    if profile is not None and name in profile:
        calibration = calibration_from_table(profile[name], bits, profile_path.parent, f"{profile_path}: [{name}]")
        calibration.check_warp((resolution[1], resolution[0]), f"{profile_path}: [{name}].homography")
    fullscreen = table.get("fullscreen", True)
    if not isinstance(fullscreen, bool):
        raise InputError(f"{where}.fullscreen must be true or false")
    optional = {k: _number(table[k], f"{where}.{k}", positive=(k == "pixel_pitch_mm"))
                for k in ("pixel_pitch_mm", "position_mm") if k in table}
    return PanelSpec(
        name=name,
        resolution=resolution,
        refresh_hz=_refresh(table.get("refresh_hz", 60), f"{where}.refresh_hz"),
        bit_depth=bits,
        monitor=monitor,
        fullscreen=fullscreen,
        window_position=_pair(table.get("window_position", [0, 0]), f"{where}.window_position", positive=False),
        calibration=calibration,
        **optional,
    )


def _fraction(table: dict[str, Any], key: str, where: str, default: float, low_open: bool = False) -> float:
    value = table.get(key, default)
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise InputError(f"{where}.{key} must be a number, got {value!r}")
    if not (0.0 < value <= 1.0 if low_open else 0.0 <= value <= 1.0):
        raise InputError(f"{where}.{key} must be in {'(0, 1]' if low_open else '[0, 1]'}, got {value!r}")
    return float(value)


def _leakage(table: dict[str, Any], where: str) -> float:
    """ℓ, the LCD's transmittance when closed: in [0, 1) (at 1 the LCD could not modulate at all)."""
    value = _fraction(table, "leakage", where, 1e-3)
    if value == 1.0:
        raise InputError(f"{where}.leakage must be in [0, 1), got {table['leakage']!r}")
    return value


def _backlight(table: Any, path: Path, panels: list[PanelSpec]) -> BacklightSpec:
    """The ``[backlight]`` table (see the module docstring); every problem is an ``InputError``."""
    where = f"{path}: backlight"
    if not isinstance(table, dict):
        raise InputError(f"{path}: backlight must be a table")
    unknown = set(table) - _BACKLIGHT_KEYS
    if unknown:
        raise InputError(f"{where}: unknown key(s) {', '.join(sorted(unknown))} "
                         f"(known: {', '.join(sorted(_BACKLIGHT_KEYS))})")
    names = [p.name for p in panels]
    lcd = table.get("lcd", names[0] if len(names) == 1 else "lcd")
    if not isinstance(lcd, str) or lcd not in names:
        raise InputError(f"{where}.lcd must name a panel ({', '.join(names)}), got {lcd!r}")
    panel = panels[names.index(lcd)]
    if "leds" not in table:
        raise InputError(f"{where}: missing 'leds' (the LED grid, [columns, rows])")
    leds = _pair(table["leds"], f"{where}.leds", positive=True)
    if leds[0] > panel.width or leds[1] > panel.height:
        raise InputError(f"{where}.leds = {list(leds)}: more LEDs than the LCD {lcd!r} has pixels "
                         f"({panel.width}x{panel.height})")
    count = leds[0] * leds[1]
    if "led_count" in table:
        n = table["led_count"]
        if isinstance(n, bool) or not isinstance(n, int):
            raise InputError(f"{where}.led_count must be an integer, got {n!r}")
        if n != count:
            raise InputError(f"{where}.led_count = {n} but leds = {list(leds)} is {leds[0]} x {leds[1]} = {count} "
                             "LEDs")

    if count > MAX_LEDS:
        raise InputError(f"{where}.leds = {list(leds)}: {count} LEDs, the protocol carries at most {MAX_LEDS}")
    url = table.get("url", "virtual")
    if not isinstance(url, str) or not url.strip():
        raise InputError(f"{where}.url must be a non-empty string, got {url!r}")
    protocol = table.get("protocol", "native")
    if protocol not in PROTOCOLS:
        raise InputError(f"{where}.protocol must be one of {', '.join(PROTOCOLS)}, got {protocol!r}")
    baudrate = table.get("baudrate")
    if baudrate is not None and (isinstance(baudrate, bool) or not isinstance(baudrate, int) or baudrate < 1):
        raise InputError(f"{where}.baudrate must be a positive integer (bits per second), got {baudrate!r}")
    psf = table.get("psf", "gaussian")
    if not isinstance(psf, str) or not psf:
        raise InputError(f"{where}.psf must be \"gaussian\" or the path of an EXR kernel, got {psf!r}")
    psf_path = None
    if psf != "gaussian":
        psf_path = path.parent / psf
        if not psf_path.is_file():
            raise InputError(f"{where}.psf: file not found: {psf_path}")
    positions = led_positions(table, where, path, count, panel) if "positions" in table else None
    gains = led_gains(table, where, path, count) if "gains" in table else None
    sigma = _number(table.get("psf_sigma", 1.0), f"{where}.psf_sigma")
    peak = _number(table.get("peak_nits", 4000.0), f"{where}.peak_nits")
    spec = BacklightSpec(leds=leds, url=url.strip(), protocol=protocol, baudrate=baudrate, psf=psf, psf_path=psf_path,
                         psf_sigma=sigma,
                         leakage=_leakage(table, where),
                         peak_nits=peak,
                         max_total=_fraction(table, "max_total", where, 1.0),
                         max_per_led=_fraction(table, "max_per_led", where, 1.0),
                         lcd=lcd, positions=positions, gains=gains)
    if psf_path is not None:
        try:
            spec.psf_kernel()
        except InputError as error:
            raise InputError(f"{where}.psf: {error}") from None
    return spec


def load_prototype(path: str | Path) -> Prototype:
    """Read and check a prototype file (see the module docstring); every problem is an ``InputError``."""
    path = Path(path)
    data = read_toml(path, f"prototype {path}: file not found", field="prototype")
    unknown = set(data) - _TOP_KEYS
    if unknown:
        raise InputError(f"{path}: unknown key(s) {', '.join(sorted(unknown))}")
    layout = data.get("layout", "span")
    if layout not in LAYOUTS:
        raise InputError(f"{path}: layout must be one of {', '.join(LAYOUTS)}, got {layout!r}")
    tables = data.get("panels")
    if not isinstance(tables, list) or not tables or not all(isinstance(t, dict) for t in tables):
        raise InputError(f"{path}: needs at least one [[panels]] table")
    profile = profile_path = None
    if "calibration" in data:
        profile_path = path.parent / str(data["calibration"])
        profile = load_profile(profile_path)
        if "backlight" in profile:
            profile_backlight(data, profile, profile_path)
    panels = [_panel(t, i, path, profile, profile_path) for i, t in enumerate(tables)]
    names = [p.name for p in panels]
    if len(set(names)) != len(names):
        raise InputError(f"{path}: panel names must be unique, got {names}")
    if profile is not None and set(profile) - set(names):
        raise InputError(f"{profile_path}: profile names panel(s) {', '.join(sorted(set(profile) - set(names)))} "
                         f"that {path} does not have")
    rates = {p.refresh_hz for p in panels}
    if len(rates) > 1:
        raise InputError(f"{path}: all panels must share one refresh rate for lock-step subframes, got "
                         f"{sorted(rates)} Hz")
    backlight = _backlight(data["backlight"], path, panels) if "backlight" in data else None
    return Prototype(panels, name=str(data.get("name", path.stem)), layout=layout, backlight=backlight,
                     source=path, viewing=viewing_from_table(data.get("viewing"), str(path)))
