"""The response step of ``hwdisplay calibrate``: each panel's transmittance per drive level, its inverse as a LUT.

Each panel in turn shows a ramp of drive levels, one patch per level in a grid (the other panels fully
open), and every panel fully open (the flat field) is shown too; each is captured at several exposures. The
geometry step's pose and homographies say where each patch is in the camera image. The camera's own response
is removed by the bracketing (Debevec and Malik's least squares, with the response ``g = log f⁻¹`` as a
piecewise-linear function of the log of the recorded value, smooth, per channel): a patch's log radiance
``x_i`` and ``g`` together satisfy ``g(log v_ij) = x_i + log E_j`` for every unsaturated, lit sample. A
patch's transmittance is its radiance over the flat field's at the same place, and the panel's inverse
response (transmittance → drive, per channel) interpolates the measured ``(T, drive)`` pairs in log-log
(exact for a power law), made monotone; ``T = drive^γ`` fitted over T ≥ 0.02 is reported.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from hwdisplay.calibrate.geometry import GeometryResult, project
from hwdisplay.drivers.cameras.base import ExposureError
from hwdisplay.drivers.cameras.bench import Bench
from hwdisplay.drivers.prototype import PanelSpec, Prototype
from hwdisplay.errors import DeviceError

LEVELS = 16
GRID = (4, 4)
#: The exposures, as factors of the camera's own.
BRACKET = (0.5, 2.0, 8.0, 32.0)
#: Recorded values used: lit above the noise, below saturation.
USABLE = (0.03, 0.95)
KNOTS = 24
#: Transmittances the fitted gamma is fitted over.
GAMMA_FIT = (0.02, 1.0)


@dataclass
class PanelResponse:
    """A panel's measured response: ``drive`` levels and their transmittance ``(levels, 3)``, the fitted gamma
    per channel, and the inverse response LUT ``(rows, 3)`` (drive for transmittance i / (rows - 1))."""

    drive: np.ndarray
    transmittance: np.ndarray
    gamma: np.ndarray
    lut: np.ndarray = field(repr=False)


def drive_levels(bits: int) -> np.ndarray:
    """:data:`LEVELS` drive levels from 0 to 1, each exactly one of the panel's ``2^bits - 1`` levels."""
    top = (1 << bits) - 1
    return np.rint(np.linspace(0, top, LEVELS)) / top


def patch_centres(spec: PanelSpec) -> tuple[np.ndarray, float]:
    """The centres (panel pixels) of the ramp's :data:`GRID` patches, row-major, over the middle 80 % of the
    panel, and the patches' side."""
    cols, rows = GRID
    side = min(0.8 * spec.width / cols, 0.8 * spec.height / rows)
    x0, y0 = (spec.width - cols * side) / 2, (spec.height - rows * side) / 2
    j, i = np.mgrid[0:rows, 0:cols]
    return np.stack([x0 + (i.ravel() + 0.5) * side, y0 + (j.ravel() + 0.5) * side], axis=1), side


def ramp_image(spec: PanelSpec, levels: np.ndarray) -> np.ndarray:
    """The panel's 16-bit ramp: patch k at drive ``levels[k]`` (grey), fully open around them."""
    centres, side = patch_centres(spec)
    image = np.full((spec.height, spec.width, 3), 65535, dtype=np.uint16)
    half = side / 2
    for (x, y), level in zip(centres, levels, strict=True):
        top, left, bottom, right = (int(round(v)) for v in (y - half, x - half, y + half, x + half))
        image[top:bottom, left:right] = np.uint16(round(level * 65535))
    return image


def sample(capture: np.ndarray, at: np.ndarray, radius: int) -> np.ndarray:
    """The mean of ``capture`` over a square of ``2 radius + 1`` pixels around each point ``at`` ``(n, 2)``."""
    h, w = capture.shape[:2]
    out = np.empty((len(at), capture.shape[2]))
    for n, (x, y) in enumerate(np.rint(at).astype(int)):
        if not (radius <= x < w - radius and radius <= y < h - radius):
            raise DeviceError(f"a ramp patch at camera pixel ({x}, {y}) is outside the {w}x{h} image")
        out[n] = capture[y - radius : y + radius + 1, x - radius : x + radius + 1].reshape(-1, capture.shape[2]).mean(0)
    return out


def solve_radiance(values: np.ndarray, exposures: np.ndarray, smooth: float = 1.0) -> np.ndarray:
    """Log radiances ``(patches,)`` of one channel from its recorded ``values`` ``(patches, exposures)``
    (Debevec and Malik: ``g(log v) = x + log E``, ``g`` piecewise linear over :data:`KNOTS` knots of log v,
    smoothness-weighted; ``g`` is 0 at the brightest knot). ``NaN`` for a patch with no usable sample."""
    low, high = USABLE
    usable = (values > low) & (values < high)
    knots = np.linspace(np.log(low), np.log(high), KNOTS)
    rows_i, rows_j = np.nonzero(usable)
    u = np.log(values[rows_i, rows_j])
    k = np.clip(np.searchsorted(knots, u) - 1, 0, KNOTS - 2)
    f = (u - knots[k]) / (knots[k + 1] - knots[k])
    patches = values.shape[0]
    a = np.zeros((len(u) + KNOTS - 2 + 1, KNOTS + patches))
    n = np.arange(len(u))
    a[n, k], a[n, k + 1], a[n, KNOTS + rows_i] = 1 - f, f, -1.0
    b = np.zeros(a.shape[0])
    b[: len(u)] = np.log(exposures[rows_j])
    m = np.arange(KNOTS - 2)
    a[len(u) + m, m], a[len(u) + m, m + 1], a[len(u) + m, m + 2] = smooth, -2 * smooth, smooth
    a[-1, KNOTS - 1] = 1.0
    x = np.linalg.lstsq(a, b, rcond=None)[0][KNOTS:]
    x[~usable.any(axis=1)] = np.nan
    return x


def inverse_lut(drive: np.ndarray, transmittance: np.ndarray, rows: int = 256) -> tuple[np.ndarray, float]:
    """One channel's inverse response: drive for ``rows`` transmittances 0…1 (log-log interpolation of the
    measured pairs, monotone; below the darkest one, the fitted power law), and the fitted gamma."""
    keep = (drive > 0) & np.isfinite(transmittance) & (transmittance > 0)
    d, t = drive[keep], np.maximum.accumulate(np.minimum(transmittance[keep], 1.0))
    fit = (t >= GAMMA_FIT[0]) & (t <= GAMMA_FIT[1])
    gamma = float(np.sum(np.log(d[fit]) * np.log(t[fit])) / np.sum(np.log(d[fit]) ** 2))
    grid = np.linspace(0.0, 1.0, rows)
    out = np.zeros(rows)
    inside = grid >= t[0]
    out[inside] = np.exp(np.interp(np.log(grid[inside]), np.log(t), np.log(d)))
    out[~inside & (grid > 0)] = grid[~inside & (grid > 0)] ** (1.0 / gamma) * d[0] / t[0] ** (1.0 / gamma)
    return np.clip(np.maximum.accumulate(out), 0.0, 1.0), gamma


def calibrate_response(bench: Bench, prototype: Prototype, geometry: GeometryResult) -> dict[str, PanelResponse]:
    """The response step on an open ``bench`` (see the module docstring), the patches placed by ``geometry``.

    Raises
    ------
    DeviceError
        If the camera cannot change its exposure (a ``folder:`` camera), or a patch falls outside its image.
    """
    camera = bench.camera
    if not hasattr(camera, "exposure") or camera.exposure is None:
        raise DeviceError(f"camera {camera.spec}: the response step brackets exposures, and this camera's "
                          "exposure cannot be set")
    base = float(camera.exposure)
    exposures = base * np.asarray(BRACKET)
    open_all = {p.name: np.full((p.height, p.width, 3), 65535, np.uint16) for p in prototype.panels}
    out: dict[str, PanelResponse] = {}
    try:
        flats = []
        for j, e in enumerate(exposures):
            camera.exposure = e
            flats.append(bench.capture(f"response-flat-{j}", open_all, check=False))
        for spec in prototype.panels:
            levels = drive_levels(spec.bit_depth)
            centres, side = patch_centres(spec)
            at = project(spec, geometry, centres)
            reach = project(spec, geometry, centres + [side / 4, 0.0])
            radius = max(1, int(np.min(np.linalg.norm(reach - at, axis=1))))
            ramp = {**open_all, spec.name: ramp_image(spec, levels)}
            values = np.empty((2 * len(at), len(exposures), 3))
            for j, e in enumerate(exposures):
                camera.exposure = e
                values[: len(at), j] = sample(bench.capture(f"response-{spec.name}-{j}", ramp, check=False), at, radius)
                values[len(at) :, j] = sample(flats[j], at, radius)
            x = np.stack([solve_radiance(values[..., c], exposures) for c in range(3)], axis=1)
            t = np.exp(x[: len(at)] - x[len(at) :])
            measured = np.sum(np.isfinite(t) & (t >= GAMMA_FIT[0]), axis=0)
            if measured.min() < 4:
                raise ExposureError(f"camera {camera.spec}: only {measured.min()} of panel {spec.name!r}'s ramp "
                                    f"patches measurable at exposures {exposures.round(4).tolist()}: "
                                    f"{'increase' if np.nanmax(values) < USABLE[1] else 'decrease'} the exposure")
            luts, gammas = zip(*(inverse_lut(levels, t[:, c]) for c in range(3)), strict=True)
            out[spec.name] = PanelResponse(levels, t, np.array(gammas), np.stack(luts, axis=1))
    finally:
        camera.exposure = base
    return out
