"""The virtual rig: a simulated camera looking at the virtual panel, and the truth a calibration must find.

A rig is a TOML file (an annotated example: ``calibration/rig-example.toml``)::

    [camera]
    resolution = [640, 480]          # width, height in pixels
    focal_px = 1400.0                # focal length in pixels (or [fx, fy])
    principal_px = [320.0, 240.0]    # optional, default the image centre
    distortion = [-0.1, 0.02, 0, 0, 0]  # OpenCV k1, k2, p1, p2[, k3]
    position_mm = [20.0, 0.0, -300.0]   # relative to the front panel's centre: x right, y down, z into the stack
    look_at_mm = [0.0, 0.0, 0.0]
    response_gamma = 2.2             # recorded value = signal^(1/gamma)
    black_level = 0.01               # added to the signal, in full-scale units
    read_noise = 0.002               # standard deviation, full-scale units
    shot_noise = 0.005               # standard deviation at full scale (scales with sqrt(signal))
    bit_depth = 12
    exposure = 0.8                   # signal of a fully open stack
    supersample = 3                  # rays per camera pixel along each axis
    blur_px = 0.8                    # the lens's blur: a Gaussian of this sigma, camera pixels (0: none)
    seed = 0

    [panels.back]                    # the truth, per panel name of the prototype (omitted: ideal)
    offset_px = [2.5, -1.5]          # the panel's pixel p appears at M p in the ideal panel's pixel frame:
    rotation_deg = 0.3               # M rotates about the panel centre, then offsets
    gamma = 2.4                      # the panel's true response T = drive^gamma

    [backlight]                      # HDR prototypes: the LEDs behind the LCD (drivers/cameras/rig_backlight.py)
    psf_sigma = 1.1                  # the true Gaussian PSF, LED pitches
    gain_spread = 0.05               # LED gains ~ 1 + gain_spread N(0, 1) (seeded by the camera's seed)
    position_spread_px = 0.3         # LED centres ~ the grid's cell centres + position_spread_px N(0, 1)

    [defects]                        # what the display model does not know
    scatter_sigma_px = 0.8           # a blur between the layers, in back-panel pixels
    leakage = 0.002                  # each panel's transmittance when closed

Coordinates: millimetres, the origin at the front panel's centre, x to the right, y down (the panels' rows),
z from the viewer into the stack (the prototype's ``position_mm``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from hwdisplay.errors import InputError
from hwdisplay.io.config import read_toml

_CAMERA_KEYS = {"resolution", "focal_px", "principal_px", "distortion", "position_mm", "look_at_mm", "response_gamma",
                "black_level", "read_noise", "shot_noise", "bit_depth", "exposure", "supersample", "blur_px", "seed"}
_PANEL_KEYS = {"offset_px", "rotation_deg", "gamma"}
_BACKLIGHT_KEYS = {"psf_sigma", "gain_spread", "position_spread_px"}
_DEFECT_KEYS = {"scatter_sigma_px", "leakage"}
_TOP_KEYS = {"camera", "panels", "backlight", "defects"}


@dataclass
class RigCamera:
    """The simulated camera: pinhole with OpenCV distortion, its pose, and how it records light."""

    resolution: tuple[int, int] = (640, 480)
    focal_px: tuple[float, float] = (1400.0, 1400.0)
    principal_px: tuple[float, float] | None = None
    distortion: tuple[float, ...] = (0.0, 0.0, 0.0, 0.0, 0.0)
    position_mm: tuple[float, float, float] = (0.0, 0.0, -300.0)
    look_at_mm: tuple[float, float, float] = (0.0, 0.0, 0.0)
    response_gamma: float = 1.0
    black_level: float = 0.0
    read_noise: float = 0.0
    shot_noise: float = 0.0
    bit_depth: int = 12
    exposure: float = 0.8
    supersample: int = 3
    blur_px: float = 0.8
    seed: int = 0

    @property
    def matrix(self) -> np.ndarray:
        """The intrinsic matrix K (3×3)."""
        cx, cy = self.principal_px or (self.resolution[0] / 2, self.resolution[1] / 2)
        return np.array([[self.focal_px[0], 0, cx], [0, self.focal_px[1], cy], [0, 0, 1]], dtype=np.float64)

    @property
    def rotation(self) -> np.ndarray:
        """R, world → camera (rows: the camera's x right, y down, z forward, in world coordinates)."""
        centre, target = np.asarray(self.position_mm), np.asarray(self.look_at_mm)
        forward = (target - centre) / np.linalg.norm(target - centre)
        right = np.cross([0.0, 1.0, 0.0], forward)
        right /= np.linalg.norm(right)
        return np.stack([right, np.cross(forward, right), forward])


@dataclass
class PanelTruth:
    """How one physical panel differs from the prototype file: placement M and true response."""

    offset_px: tuple[float, float] = (0.0, 0.0)
    rotation_deg: float = 0.0
    gamma: float = 2.2

    def misplacement(self, resolution: tuple[int, int]) -> np.ndarray:
        """M (3×3): panel pixel p (corners at integers) → where it appears in the ideal panel's pixel frame,
        a rotation about the panel centre followed by the offset."""
        cx, cy = resolution[0] / 2, resolution[1] / 2
        a = math.radians(self.rotation_deg)
        c, s = math.cos(a), math.sin(a)
        to_centre = np.array([[1, 0, -cx], [0, 1, -cy], [0, 0, 1]], dtype=np.float64)
        rotate = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]], dtype=np.float64)
        back = np.array([[1, 0, cx + self.offset_px[0]], [0, 1, cy + self.offset_px[1]], [0, 0, 1]])
        return back @ rotate @ to_centre


@dataclass
class Rig:
    """A virtual rig (see the module docstring)."""

    camera: RigCamera = field(default_factory=RigCamera)
    panels: dict[str, PanelTruth] = field(default_factory=dict)
    psf_sigma: float = 1.0
    gain_spread: float = 0.0
    position_spread_px: float = 0.0
    scatter_sigma_px: float = 0.0
    leakage: float = 0.0
    source: Path | None = None

    def truth(self, panel: str) -> PanelTruth:
        """The truth of panel ``panel`` (an ideal panel of gamma 2.2 if the rig does not name it)."""
        return self.panels.get(panel, PanelTruth())


def _numbers(value: Any, where: str, count: int | tuple[int, ...]) -> tuple[float, ...]:
    counts = (count,) if isinstance(count, int) else count
    if (not isinstance(value, list) or len(value) not in counts
            or not all(isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v) for v in value)):
        raise InputError(f"{where} must be a list of {' or '.join(map(str, counts))} numbers, got {value!r}")
    return tuple(float(v) for v in value)


def _scalar(value: Any, where: str, low: float = -math.inf, high: float = math.inf, low_open: bool = False) -> float:
    ok = isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value)
    if not ok or not (low < value if low_open else low <= value) or value > high:
        raise InputError(f"{where} must be a number in {'(' if low_open else '['}{low:g}, {high:g}], got {value!r}")
    return float(value)


def _integer(value: Any, where: str, low: int, high: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or not low <= value <= high:
        raise InputError(f"{where} must be an integer {low}-{high}, got {value!r}")
    return value


def _table(data: dict[str, Any], key: str, keys: set[str], where: str) -> dict[str, Any]:
    table = data.get(key, {})
    if not isinstance(table, dict):
        raise InputError(f"{where}: [{key}] must be a table")
    _check_keys(table, keys, f"{where}: [{key}]")
    return table


def _check_keys(table: dict[str, Any], keys: set[str], where: str) -> None:
    unknown = set(table) - keys
    if unknown:
        raise InputError(f"{where}: unknown key(s) {', '.join(sorted(unknown))} (known: {', '.join(sorted(keys))})")


def _camera(table: dict[str, Any], where: str) -> RigCamera:
    w = f"{where}: camera"
    default = RigCamera()
    res = table.get("resolution", list(default.resolution))
    if (not isinstance(res, list) or len(res) != 2
            or not all(isinstance(v, int) and not isinstance(v, bool) and 8 <= v <= 8192 for v in res)):
        raise InputError(f"{w}.resolution must be two integers 8-8192 [width, height], got {res!r}")
    size = (res[0], res[1])
    focal = table.get("focal_px", default.focal_px[0])
    if isinstance(focal, list):
        focal = _numbers(focal, f"{w}.focal_px", 2)
    else:
        focal = (_scalar(focal, f"{w}.focal_px", 0, low_open=True),) * 2
    if min(focal) <= 0:
        raise InputError(f"{w}.focal_px must be positive, got {table['focal_px']!r}")
    principal = _numbers(table["principal_px"], f"{w}.principal_px", 2) if "principal_px" in table else None
    distortion = _numbers(table.get("distortion", list(default.distortion)), f"{w}.distortion", (4, 5))
    position = _numbers(table.get("position_mm", list(default.position_mm)), f"{w}.position_mm", 3)
    look_at = _numbers(table.get("look_at_mm", list(default.look_at_mm)), f"{w}.look_at_mm", 3)
    if position[2] >= 0 or np.allclose(position, look_at):
        raise InputError(f"{w}: position_mm {list(position)} must be in front of the panels (z < 0) and differ "
                         f"from look_at_mm {list(look_at)}")
    return RigCamera(
        resolution=size, focal_px=focal, principal_px=principal, distortion=distortion, position_mm=position,
        look_at_mm=look_at,
        response_gamma=_scalar(table.get("response_gamma", 1.0), f"{w}.response_gamma", 0.1, 10.0),
        black_level=_scalar(table.get("black_level", 0.0), f"{w}.black_level", 0.0, 0.5),
        read_noise=_scalar(table.get("read_noise", 0.0), f"{w}.read_noise", 0.0, 0.5),
        shot_noise=_scalar(table.get("shot_noise", 0.0), f"{w}.shot_noise", 0.0, 0.5),
        bit_depth=_integer(table.get("bit_depth", 12), f"{w}.bit_depth", 1, 16),
        exposure=_scalar(table.get("exposure", 0.8), f"{w}.exposure", 0.0, 1e6, low_open=True),
        supersample=_integer(table.get("supersample", 3), f"{w}.supersample", 1, 8),
        blur_px=_scalar(table.get("blur_px", 0.8), f"{w}.blur_px", 0.0, 20.0),
        seed=_integer(table.get("seed", 0), f"{w}.seed", 0, 2**32 - 1))


def _panel_truth(table: Any, where: str) -> PanelTruth:
    if not isinstance(table, dict):
        raise InputError(f"{where} must be a table")
    _check_keys(table, _PANEL_KEYS, where)
    return PanelTruth(offset_px=_numbers(table.get("offset_px", [0.0, 0.0]), f"{where}.offset_px", 2),
                      rotation_deg=_scalar(table.get("rotation_deg", 0.0), f"{where}.rotation_deg", -45.0, 45.0),
                      gamma=_scalar(table.get("gamma", 2.2), f"{where}.gamma", 0.1, 10.0))


def load_rig(path: str | Path) -> Rig:
    """Read and check a rig file (see the module docstring); every problem is an ``InputError``."""
    path = Path(path)
    data = read_toml(path, f"virtual camera rig {path}: file not found")
    _check_keys(data, _TOP_KEYS, str(path))
    camera = _camera(_table(data, "camera", _CAMERA_KEYS, str(path)), str(path))
    panels = data.get("panels", {})
    if not isinstance(panels, dict):
        raise InputError(f"{path}: panels must be tables [panels.NAME]")
    truth = {name: _panel_truth(t, f"{path}: panels.{name}") for name, t in panels.items()}
    backlight = _table(data, "backlight", _BACKLIGHT_KEYS, str(path))
    defects = _table(data, "defects", _DEFECT_KEYS, str(path))
    return Rig(camera=camera, panels=truth,
               psf_sigma=_scalar(backlight.get("psf_sigma", 1.0), f"{path}: backlight.psf_sigma", 0.0, 100.0, True),
               gain_spread=_scalar(backlight.get("gain_spread", 0.0), f"{path}: backlight.gain_spread", 0.0, 1.0),
               position_spread_px=_scalar(backlight.get("position_spread_px", 0.0),
                                          f"{path}: backlight.position_spread_px", 0.0, 100.0),
               scatter_sigma_px=_scalar(defects.get("scatter_sigma_px", 0.0), f"{path}: defects.scatter_sigma_px",
                                        0.0, 100.0),
               leakage=_scalar(defects.get("leakage", 0.0), f"{path}: defects.leakage", 0.0, 0.5),
               source=path)
