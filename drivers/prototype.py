"""The prototype description: which panels a display has, where they are and how they are driven.

A prototype is a TOML file (an annotated example: ``calibration/example-prototype.toml``)::

    name = "dual-layer lab prototype"
    layout = "span"            # "span": one borderless window over all panels, one swap per subframe
                               # "windows": one window per panel, vsync on the last one only
    calibration = "lab-profile.toml"   # optional, relative to this file (drivers/calibration.py)

    [[panels]]                 # front to back
    name = "front"             # which layer of a result it shows (front, back, …)
    monitor = "DP-1"           # monitor name, or its index in `hwdisplay monitors`
    resolution = [1920, 1080]  # width, height in pixels
    refresh_hz = 120
    bit_depth = 8
    pixel_pitch_mm = 0.2715
    position_mm = 0.0          # distance of the layer from the front of the stack
    fullscreen = true          # false: a window at `window_position` on the monitor (tests, previews)
    window_position = [0, 0]

    [backlight]                # optional (the HDR issue drives it)
    url = "serial:///dev/ttyACM0"
    protocol = "native"

All panels share one refresh rate: each presented subframe shows subframe m on every panel at once.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from drivers.calibration import PanelCalibration, calibration_from_table, load_profile
from hwdisplay.errors import InputError
from hwdisplay.io.config import read_toml

LAYOUTS = ("span", "windows")
_PANEL_KEYS = {"name", "monitor", "resolution", "refresh_hz", "bit_depth", "pixel_pitch_mm", "position_mm",
               "fullscreen", "window_position"}
_TOP_KEYS = {"name", "layout", "calibration", "panels", "backlight"}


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
class Prototype:
    """A display prototype: its panels, front to back, and how they are laid out on the desktop."""

    panels: list[PanelSpec]
    name: str = "prototype"
    layout: str = "span"
    backlight: dict[str, Any] | None = None
    source: Path | None = None

    @property
    def refresh_hz(self) -> float:
        """The shared refresh rate of the panels."""
        return self.panels[0].refresh_hz

    def panel(self, name: str) -> PanelSpec:
        """The panel showing layer ``name``."""
        for p in self.panels:
            if p.name == name:
                return p
        raise KeyError(name)

    def check_layers(self, layer_shapes: dict[str, tuple[int, int]]) -> None:
        """Raise ``InputError`` unless each panel has a layer of exactly its resolution.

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
                                 f"{p.name} layer is {w}x{h} (synthesize for the panel, e.g. with "
                                 "--layer-scale, or fix resolution)")

    @classmethod
    def virtual(cls, layer_shapes: dict[str, tuple[int, int]], refresh_hz: float = 60.0,
                bit_depth: int = 8) -> Prototype:
        """A virtual prototype with one panel per layer at exactly the layer's resolution."""
        return cls([PanelSpec(name, (w, h), refresh_hz, bit_depth) for name, (h, w) in layer_shapes.items()],
                   name="virtual")


def _number(value: Any, where: str, positive: bool = True) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise InputError(f"{where} must be a number, got {value!r}")
    if positive and not value > 0:
        raise InputError(f"{where} must be positive, got {value!r}")
    return float(value)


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
    calibration = PanelCalibration(bits=bits)
    if profile is not None and name in profile:
        calibration = calibration_from_table(profile[name], bits, profile_path.parent, f"{profile_path}: [{name}]")
    fullscreen = table.get("fullscreen", True)
    if not isinstance(fullscreen, bool):
        raise InputError(f"{where}.fullscreen must be true or false")
    optional = {k: _number(table[k], f"{where}.{k}", positive=(k == "pixel_pitch_mm"))
                for k in ("pixel_pitch_mm", "position_mm") if k in table}
    return PanelSpec(
        name=name,
        resolution=_pair(table["resolution"], f"{where}.resolution", positive=True),
        refresh_hz=_number(table.get("refresh_hz", 60), f"{where}.refresh_hz"),
        bit_depth=bits,
        monitor=monitor,
        fullscreen=fullscreen,
        window_position=_pair(table.get("window_position", [0, 0]), f"{where}.window_position", positive=False),
        calibration=calibration,
        **optional,
    )


def load_prototype(path: str | Path) -> Prototype:
    """Read and check a prototype file (see the module docstring); every problem is an ``InputError``."""
    path = Path(path)
    data = read_toml(path, f"--prototype {path}: file not found")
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
    backlight = data.get("backlight")
    if backlight is not None and not isinstance(backlight, dict):
        raise InputError(f"{path}: backlight must be a table")
    return Prototype(panels, name=str(data.get("name", path.stem)), layout=layout, backlight=backlight,
                     source=path)
