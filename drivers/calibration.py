"""Per-panel output calibration: inverse response LUT, geometric warp and dithering.

This module is the specification of ``shaders/panel.frag`` and its reference implementation in numpy:
:meth:`PanelCalibration.scanout` computes exactly (bit for bit, for an identity or integer-translation
warp) the 8-bit values the shader writes to the panel's framebuffer.

For panel pixel ``p = (column, row)`` (rows from the top), with a 16-bit source image ``I``:

1. warp: ``s = H (p + ½)`` (homogeneous), ``I`` sampled bilinearly at ``s - ½`` (zero outside), rounded
   to a 16-bit level ``v``;
2. inverse response: ``v ← LUT_c[v]``, per channel, 65536 entries of 16 bits;
3. dither to the panel's ``b`` bits, ``L = 2^b - 1``, with the 8×8 Bayer index ``t = B[row mod 8, column
   mod 8]`` in 0…63: ``q = min(L, ⌊(64 v L + 65535 t + 32767) / (64 · 65535)⌋)`` (``ordered``; unbiased
   on average over a tile), or ``q = ⌊(2 v L + 65535) / (2 · 65535)⌋`` (``none``: nearest level);
4. the framebuffer (8 bits per channel) receives ``round(255 q / L)``.

A profile is a TOML file with one table per panel name (see ``calibration/README.md``)::

    [front]
    gamma = 2.2                        # panel response T = drive^γ (one value or [r, g, b]); or
    lut = "front-inverse-response.csv" # the inverse response: N rows of r,g,b drive levels in [0, 1]
                                       # for transmittances 0 … 1 evenly spaced (N >= 2)
    homography = [[1, 0, 0], [0, 1, 0], [0, 0, 1]]  # panel pixel -> source pixel
    dither = "ordered"                 # or "none"
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from hwdisplay.errors import InputError
from hwdisplay.io.config import read_csv, read_toml

#: The 8×8 Bayer threshold matrix (indices 0…63), as in ``shaders/panel.frag``.
BAYER8 = np.array(
    [[0, 32, 8, 40, 2, 34, 10, 42], [48, 16, 56, 24, 50, 18, 58, 26], [12, 44, 4, 36, 14, 46, 6, 38],
     [60, 28, 52, 20, 62, 30, 54, 22], [3, 35, 11, 43, 1, 33, 9, 41], [51, 19, 59, 27, 49, 17, 57, 25],
     [15, 47, 7, 39, 13, 45, 5, 37], [63, 31, 55, 23, 61, 29, 53, 21]], dtype=np.uint64)

DITHERS = ("ordered", "none")
_LEVELS16 = 65535


def _identity_lut() -> np.ndarray:
    return np.tile(np.arange(_LEVELS16 + 1, dtype=np.uint16), (3, 1))


@dataclass
class PanelCalibration:
    """How one panel turns a 16-bit subframe into what it scans out.

    Parameters
    ----------
    bits
        The panel's bit depth ``b`` per channel, 1…8.
    lut
        ``(3, 65536)`` uint16: the inverse response per channel (desired transmittance level -> drive
        level); non-decreasing. Identity by default.
    homography
        ``H``, 3×3: panel pixel coordinates -> source image coordinates (pixel corners at integers).
    dither
        ``ordered`` (8×8 Bayer) or ``none`` (nearest level).
    """

    bits: int = 8
    lut: np.ndarray = field(default_factory=_identity_lut)
    homography: np.ndarray = field(default_factory=lambda: np.eye(3))
    dither: str = "ordered"

    def __post_init__(self) -> None:
        if not 1 <= int(self.bits) <= 8:
            raise InputError(f"bit_depth must be 1-8 (the framebuffer has 8 bits per channel), got {self.bits}")
        self.bits = int(self.bits)
        self.lut = np.asarray(self.lut)
        if self.lut.shape != (3, _LEVELS16 + 1) or self.lut.dtype != np.uint16:
            raise InputError(f"calibration LUT must be uint16 of shape (3, 65536), got {self.lut.dtype} "
                             f"{self.lut.shape}")
        if np.any(np.diff(self.lut.astype(np.int64), axis=1) < 0):
            raise InputError("calibration LUT must be non-decreasing (an inverse response)")
        self.homography = np.asarray(self.homography, dtype=np.float64)
        if self.homography.shape != (3, 3) or not np.all(np.isfinite(self.homography)):
            raise InputError(f"homography must be a finite 3x3 matrix, got {self.homography.tolist()}")
        if abs(np.linalg.det(self.homography)) < 1e-12:
            raise InputError("homography is singular")
        if self.dither not in DITHERS:
            raise InputError(f"dither must be one of {', '.join(DITHERS)}, got {self.dither!r}")

    # -- properties the shader needs ----------------------------------------------------------------------
    @property
    def levels(self) -> int:
        """``L = 2^b - 1``, the panel's largest level."""
        return (1 << self.bits) - 1

    @property
    def identity_warp(self) -> bool:
        """Whether ``H`` is the identity (the shader then skips the warp)."""
        return bool(np.array_equal(self.homography, np.eye(3)))

    @property
    def identity_lut(self) -> bool:
        """Whether the LUT is the identity."""
        return bool(np.array_equal(self.lut, _identity_lut()))

    def describe(self) -> str:
        """One line for a report: what this calibration does."""
        parts = [f"{self.bits}-bit", f"dither {self.dither}",
                 "identity LUT" if self.identity_lut else "inverse-response LUT",
                 "no warp" if self.identity_warp else "homography warp"]
        return ", ".join(parts)

    # -- the reference implementation of shaders/panel.frag -------------------------------------------------
    def warp(self, image: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
        """Step 1: the source ``image`` (uint16, H×W×3) warped onto a panel of ``shape = (rows, cols)``."""
        image = np.asarray(image)
        if self.identity_warp:
            if image.shape[:2] != tuple(shape):
                raise InputError(f"image {image.shape[1]}x{image.shape[0]} does not fit the "
                                 f"{shape[1]}x{shape[0]} panel")
            return image.astype(np.uint16, copy=False)
        rows, cols = np.mgrid[0 : shape[0], 0 : shape[1]].astype(np.float32)
        h = self.homography.astype(np.float32)
        hx = h[0, 0] * (cols + 0.5) + h[0, 1] * (rows + 0.5) + h[0, 2]
        hy = h[1, 0] * (cols + 0.5) + h[1, 1] * (rows + 0.5) + h[1, 2]
        hz = h[2, 0] * (cols + 0.5) + h[2, 1] * (rows + 0.5) + h[2, 2]
        sx, sy = hx / hz - 0.5, hy / hz - 0.5
        x0, y0 = np.floor(sx), np.floor(sy)
        fx, fy = (sx - x0)[..., None], (sy - y0)[..., None]
        x0, y0 = x0.astype(np.int64), y0.astype(np.int64)
        padded = np.pad(image.astype(np.float32), ((1, 1), (1, 1), (0, 0)))

        def at(y: np.ndarray, x: np.ndarray) -> np.ndarray:
            inside = (y >= 0) & (y < image.shape[0]) & (x >= 0) & (x < image.shape[1])
            y = np.where(inside, y + 1, 0)
            x = np.where(inside, x + 1, 0)
            return padded[y, x]

        top = at(y0, x0) * (1 - fx) + at(y0, x0 + 1) * fx
        bottom = at(y0 + 1, x0) * (1 - fx) + at(y0 + 1, x0 + 1) * fx
        return np.clip(np.floor(top * (1 - fy) + bottom * fy + 0.5), 0, _LEVELS16).astype(np.uint16)

    def check_warp(self, shape: tuple[int, int], where: str) -> None:
        """Check ``H`` on a panel of ``shape = (rows, cols)`` showing a source of the same size.

        Raises ``InputError`` if ``w = H₃·(x, y, 1)`` is not positive over the whole panel (it is affine in
        the pixel coordinates, so its sign at the four corners decides): such an H folds the image through
        infinity, and the pixels beyond show nothing. Warns if no pixel centre of a coarse grid over the
        panel maps into the source: the panel would show only black.
        """
        if self.identity_warp:
            return
        rows, cols = shape
        corners = np.array([[0, 0, 1], [cols, 0, 1], [0, rows, 1], [cols, rows, 1]], dtype=np.float64)
        if np.any(corners @ self.homography[2] <= 0):
            raise InputError(f"{where}: homography {self.homography.tolist()} maps part of the {cols}x{rows} "
                             "panel through infinity (its w is not positive over the whole panel)")
        y, x = np.meshgrid(np.linspace(0.5, rows - 0.5, 64), np.linspace(0.5, cols - 0.5, 64), indexing="ij")
        mapped = np.stack([x.ravel(), y.ravel(), np.ones(x.size)], axis=1) @ self.homography.T
        sx, sy = mapped[:, 0] / mapped[:, 2], mapped[:, 1] / mapped[:, 2]
        if not np.any((sx >= 0) & (sx <= cols) & (sy >= 0) & (sy <= rows)):
            warnings.warn(f"{where}: homography {self.homography.tolist()} maps the whole {cols}x{rows} panel "
                          "outside the image it shows: the panel will be black", stacklevel=2)

    def quantize(self, levels16: np.ndarray) -> np.ndarray:
        """Steps 2–3: LUT and dithering of a warped 16-bit panel image; panel levels ``q`` in 0…L."""
        v = np.stack([self.lut[c][levels16[..., c]] for c in range(3)], axis=-1).astype(np.uint64)
        big_l = np.uint64(self.levels)
        if self.dither == "ordered":
            rows, cols = levels16.shape[:2]
            t = np.tile(BAYER8, (rows // 8 + 1, cols // 8 + 1))[:rows, :cols, None]
            q = np.minimum(big_l, (v * big_l * 64 + t * _LEVELS16 + 32767) // (_LEVELS16 * 64))
        else:
            q = (2 * v * big_l + _LEVELS16) // (2 * _LEVELS16)
        return q.astype(np.uint8)

    def scanout(self, image: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
        """The 8-bit framebuffer of the panel showing the 16-bit ``image`` (steps 1–4), H×W×3 uint8."""
        q = self.quantize(self.warp(image, shape)).astype(np.float64)
        return np.rint(q * 255.0 / self.levels).astype(np.uint8)

    # -- what the physical panel then shows -------------------------------------------------------------
    def transmittance(self, scanned: np.ndarray, source_shape: tuple[int, int]) -> np.ndarray:
        """The transmittance the panel shows for a scanned-out 8-bit image, in the source image's frame.

        The panel is modelled as exactly the one its calibration was measured on: its response is the
        inverse of the LUT and its misregistration is what the warp corrects, so identity calibration
        gives ``q / L``.

        Returns
        -------
        ndarray of float32, ``source_shape + (3,)``
        """
        q = np.rint(np.asarray(scanned, dtype=np.float64) * self.levels / 255.0)
        drive = q * (_LEVELS16 / self.levels)
        grid = np.arange(_LEVELS16 + 1, dtype=np.float64)
        out = np.empty(q.shape, dtype=np.float32)
        for c in range(3):
            out[..., c] = np.interp(drive[..., c], self.lut[c].astype(np.float64), grid) / _LEVELS16
        if self.identity_warp:
            return out
        # panel pixel centre p+½ shows the source point H(p+½): map source pixels back through H⁻¹
        shift = np.array([[1, 0, 0.5], [0, 1, 0.5], [0, 0, 1]])
        centred = np.linalg.inv(shift) @ self.homography @ shift  # H between pixel-centre coordinates
        return cv2.warpPerspective(out, centred, (source_shape[1], source_shape[0]), flags=cv2.INTER_LINEAR)


GAMMA_RANGE = (0.1, 10.0)  # panels are about 1.8-2.6; outside this a typo (a LUT of nearly two levels)


def lut_from_gamma(gamma: float | list[float]) -> np.ndarray:
    """The inverse-response LUT of a panel with response ``T = drive^γ``: ``drive = T^(1/γ)``; ``gamma`` is
    one number or one per channel (r, g, b), each within :data:`GAMMA_RANGE`."""
    values = gamma if isinstance(gamma, list | tuple) else [gamma]
    low, high = GAMMA_RANGE
    if (len(values) not in (1, 3) or any(isinstance(g, bool) or not isinstance(g, int | float) for g in values)
            or not all(low <= g <= high for g in values)):
        raise InputError(f"gamma must be a number from {low:g} to {high:g}, or three of them (r, g, b), "
                         f"got {gamma!r}")
    gammas = np.broadcast_to(np.asarray(values, dtype=np.float64), (3,))
    t = np.arange(_LEVELS16 + 1, dtype=np.float64) / _LEVELS16
    return np.rint(np.stack([t ** (1.0 / g) for g in gammas]) * _LEVELS16).astype(np.uint16)


def lut_from_table(path: Path) -> np.ndarray:
    """The inverse-response LUT from a CSV of N rows ``r,g,b`` (drive in [0, 1] for transmittance i/(N-1))."""
    table = read_csv(path, "LUT")
    if table.shape[1] == 1:
        table = np.repeat(table, 3, axis=1)
    if table.shape[0] < 2 or table.shape[1] != 3:
        raise InputError(f"{path}: need at least 2 rows of 1 or 3 columns, got shape {table.shape}")
    if not np.all(np.isfinite(table)) or table.min() < 0 or table.max() > 1:
        raise InputError(f"{path}: LUT values must be finite and in [0, 1]")
    if np.any(np.diff(table, axis=0) < 0):
        raise InputError(f"{path}: LUT must be non-decreasing in every column")
    t = np.linspace(0, 1, table.shape[0])
    grid = np.arange(_LEVELS16 + 1, dtype=np.float64) / _LEVELS16
    return np.rint(np.stack([np.interp(grid, t, table[:, c]) for c in range(3)]) * _LEVELS16).astype(np.uint16)


def calibration_from_table(table: dict[str, Any], bits: int, base: Path, where: str) -> PanelCalibration:
    """The calibration of one panel from its table of a profile (keys of the module docstring)."""
    unknown = set(table) - {"gamma", "lut", "homography", "dither"}
    if unknown:
        raise InputError(f"{where}: unknown key(s) {', '.join(sorted(unknown))} "
                         "(have gamma, lut, homography, dither)")
    if "gamma" in table and "lut" in table:
        raise InputError(f"{where}: give gamma or lut, not both")
    kwargs: dict[str, Any] = {"bits": bits}
    try:
        if "gamma" in table:
            kwargs["lut"] = lut_from_gamma(table["gamma"])
        if "lut" in table:
            kwargs["lut"] = lut_from_table(base / str(table["lut"]))
        if "homography" in table:
            kwargs["homography"] = np.asarray(table["homography"], dtype=np.float64)
        if "dither" in table:
            kwargs["dither"] = table["dither"]
        return PanelCalibration(**kwargs)
    except (InputError, ValueError, TypeError) as error:
        raise InputError(f"{where}: {error}") from None


def load_profile(path: Path) -> dict[str, dict[str, Any]]:
    """The tables of a calibration profile, by panel name."""
    profile = read_toml(path, f"{path}: calibration profile not found")
    bad = [k for k, v in profile.items() if not isinstance(v, dict)]
    if bad:
        raise InputError(f"{path}: expected one table per panel, got plain key(s) {', '.join(bad)}")
    return profile
