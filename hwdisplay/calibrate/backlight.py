"""The backlight step of ``hwdisplay calibrate`` (HDR prototypes): the LEDs' PSF, centres and gains (Sec. 5.4, Eq. 11).

The LCD is held fully open and the LEDs are lit in sparse groups: LED ``(r, c)`` of the grid is in group
``(r mod s, c mod s)``, ``s = SPACING``, so the LEDs lit together are ``s`` pitches apart; a frame with every
LED off (the dark frame: the camera's black level and the LCD's leakage) is subtracted from each. Each
capture is seen in the LCD's pixel frame (:mod:`hwdisplay.calibrate.warp`, by the geometry step's pose) and
the model of Eq. 11 with the LCD open,

    I_k(x) = Σ_{j ∈ G_k} a_j exp(-|x - p_j|² / 2σ²),

is fitted to all groups at once (``scipy.optimize.least_squares``; σ shared, per LED the amplitude ``a_j`` and
the centre ``p_j`` in LCD pixels, pixel centres at integers). The gains are ``a_j`` over their mean (the
display model's units are set by its own normalisation, :class:`~hwdisplay.displays.backlight.Backlight`), σ
is written in LED pitches (the larger cell side, as the model takes it) as ``psf_sigma``, and the measured
kernel is the mean, over the LEDs, of each LED's light ``/ a_j`` around its centre, the other LEDs of its
group (as fitted) taken away: an EXR of odd size ``2 ⌈3σ⌉ + 1`` at LCD pixel resolution.

The step measures light ratios at one exposure, so the captures must be linear: a RAW camera, or the virtual
rig's camera, whose known response and black level are removed
(:func:`hwdisplay.camera_view.linear_capture`).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np
from scipy import optimize, sparse

from hwdisplay.calibrate.geometry import GeometryResult
from hwdisplay.calibrate.warp import panel_maps, to_panel
from hwdisplay.camera_view import linear_capture
from hwdisplay.drivers.cameras.bench import Bench
from hwdisplay.drivers.prototype import Prototype
from hwdisplay.errors import InputError

#: LEDs lit together are this many grid pitches apart.
SPACING = 3
OPEN = 65535
#: The captures are fitted binned to about this many pixels per LED pitch (the kernel from the full ones).
FIT_PITCH_PX = 12
#: Each LED's light is fitted within this many modelled sigmas of its grid centre.
REACH = 6.0
#: The exposure brings a group's brightest pixel to this fraction of full scale …
FILL = 0.7
#: … changing it by at most this factor.
MAX_GAIN = 16.0


@dataclass
class BacklightFit:
    """What the backlight step found.

    Attributes
    ----------
    sigma_px, psf_sigma
        The PSF's sigma in LCD pixels and in LED pitches.
    positions
        LED centres ``(K, 2)``, LCD pixel ``(x, y)``, wire order.
    gains
        Per-LED gains ``(K,)``, mean 1.
    kernel
        The measured PSF ``(2r + 1, 2r + 1)``, peak 1.
    residual
        RMS of the fit's residual over the peak of the captures' light.
    captures
        The groups' captures in the LCD's frame, dark frame subtracted, by pattern name.
    """

    sigma_px: float
    psf_sigma: float
    positions: np.ndarray
    gains: np.ndarray
    kernel: np.ndarray = field(repr=False)
    residual: float
    captures: dict[str, np.ndarray] = field(default_factory=dict, repr=False)

    def report(self) -> dict[str, object]:
        """JSON-ready: σ, the gains' spread, the residual."""
        return {"psf_sigma": round(self.psf_sigma, 5), "sigma_px": round(self.sigma_px, 4),
                "gain_min": round(float(self.gains.min()), 4), "gain_max": round(float(self.gains.max()), 4),
                "kernel_size": list(self.kernel.shape), "residual": round(self.residual, 5),
                "groups": len(self.captures)}


def led_groups(rows: int, cols: int, spacing: int = SPACING) -> list[np.ndarray]:
    """The LEDs (wire order, row-major) of each sparse group: ``(r mod s, c mod s)``, non-empty ones only."""
    r, c = np.divmod(np.arange(rows * cols), cols)
    key = (r % spacing) * spacing + c % spacing
    return [np.flatnonzero(key == k) for k in range(spacing * spacing) if np.any(key == k)]


def _gaussians(centres: np.ndarray, sigma: float, count: int) -> np.ndarray:
    """``exp(-(i - c)² / 2σ²)`` for i in 0…count-1, per centre: ``(len(centres), count)``."""
    return np.exp(-0.5 * ((np.arange(count)[None, :] - centres[:, None]) / sigma) ** 2)


def _model(params: np.ndarray, groups: list[np.ndarray], shape: tuple[int, int],
           windows: tuple[np.ndarray, np.ndarray] | None = None) -> list[np.ndarray]:
    """Each group's image of Eq. 11 (LCD open): ``Σ_j a_j g(x - x_j) g(y - y_j)``, separably; with ``windows``
    (``(K, w)`` and ``(K, h)`` masks) each LED's Gaussian cut outside its window."""
    k = (params.size - 1) // 3
    sigma, a, x, y = np.exp(params[0]), params[1 : 1 + k], params[1 + k : 1 + 2 * k], params[1 + 2 * k :]
    gx, gy = _gaussians(x, sigma, shape[1]), _gaussians(y, sigma, shape[0])
    if windows is not None:
        gx, gy = gx * windows[0], gy * windows[1]
    return [(gy[g].T * a[g]) @ gx[g] for g in groups]


def _windows(centres: np.ndarray, reach: float, shape: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    """Each LED's window: the columns ``(K, w)`` and rows ``(K, h)`` within ``reach`` of its centre."""
    return (np.abs(np.arange(shape[1])[None, :] - centres[:, :1]) <= reach,
            np.abs(np.arange(shape[0])[None, :] - centres[:, 1:]) <= reach)


def _sparsity(groups: list[np.ndarray], windows: tuple[np.ndarray, np.ndarray]) -> sparse.csr_matrix:
    """Which residuals each parameter moves: σ all, LED j's three those of its window in its group's image."""
    (k, w), h = windows[0].shape, windows[1].shape[1]
    pixels = h * w
    rows, cols = [np.arange(len(groups) * pixels)], [np.zeros(len(groups) * pixels, dtype=np.int64)]
    for n, g in enumerate(groups):
        for j in g:
            inside = (np.flatnonzero(windows[1][j])[:, None] * w + np.flatnonzero(windows[0][j])[None, :]).ravel()
            for col in (1 + j, 1 + k + j, 1 + 2 * k + j):
                rows.append(n * pixels + inside)
                cols.append(np.full(inside.size, col))
    r, c = np.concatenate(rows), np.concatenate(cols)
    return sparse.csr_matrix((np.ones(r.size, dtype=np.int8), (r, c)), shape=(len(groups) * pixels, 1 + 3 * k))


def fit_leds(images: list[np.ndarray], groups: list[np.ndarray], centres: np.ndarray, sigma0: float
             ) -> tuple[np.ndarray, float]:
    """Least-squares fit of the module's model to the groups' ``images`` (each ``(h, w)``, linear light),
    from the grid's ``centres`` ``(K, 2)`` (x, y) and ``sigma0`` pixels: the parameters ``[log σ, a, x, y]``
    and the RMS residual over the brightest light. Each LED's light is cut :data:`REACH` ``σ0`` from its
    grid centre (where a Gaussian up to 1.5 σ0 wide is below 2e-4 of its peak), so its parameters move only
    the residuals there (a sparse Jacobian)."""
    shape, k = images[0].shape, len(centres)
    data = np.concatenate([i.ravel() for i in images])
    seen = np.isfinite(data)
    data = np.where(seen, data, 0.0)
    peak = float(np.max(data))
    a0 = np.empty(k)
    for g, image in zip(groups, images, strict=True):
        yx = np.clip(np.rint(centres[g][:, ::-1]).astype(int), 0, np.array(shape) - 1)
        a0[g] = np.maximum(np.nan_to_num(image[yx[:, 0], yx[:, 1]]), 1e-3 * peak)
    start = np.concatenate([[np.log(sigma0)], a0, centres[:, 0], centres[:, 1]])
    windows = _windows(centres, REACH * sigma0, shape)

    def residual(p: np.ndarray) -> np.ndarray:
        model = np.concatenate([m.ravel() for m in _model(p, groups, shape, windows)])
        return np.where(seen, model - data, 0.0) / peak

    fit = optimize.least_squares(residual, start, jac_sparsity=_sparsity(groups, windows), x_scale="jac",
                                 method="trf")
    return fit.x, float(np.sqrt(np.mean(fit.fun[seen] ** 2)))


def measured_kernel(images: list[np.ndarray], groups: list[np.ndarray], params: np.ndarray) -> np.ndarray:
    """The mean PSF around the fitted centres (see the module docstring), ``(2r + 1)²``, ``r = ⌈3σ⌉``, peak 1."""
    k = (params.size - 1) // 3
    sigma, a, x, y = np.exp(params[0]), params[1 : 1 + k], params[1 + k : 1 + 2 * k], params[1 + 2 * k :]
    r = int(np.ceil(3 * sigma))
    d = np.arange(-r, r + 1, dtype=np.float32)
    total, weight = np.zeros((2 * r + 1, 2 * r + 1)), np.zeros((2 * r + 1, 2 * r + 1))
    models = _model(params, groups, images[0].shape)
    for g, image, model in zip(groups, images, models, strict=True):
        for j in g:
            own = a[j] * np.outer(_gaussians(y[j : j + 1], sigma, image.shape[0])[0],
                                  _gaussians(x[j : j + 1], sigma, image.shape[1])[0])
            alone = (image - model + own).astype(np.float32)
            crop = cv2.remap(alone, (x[j] + d)[None, :].repeat(d.size, 0).astype(np.float32),
                             (y[j] + d)[:, None].repeat(d.size, 1).astype(np.float32), cv2.INTER_LINEAR,
                             borderMode=cv2.BORDER_CONSTANT, borderValue=np.nan) / a[j]
            seen = np.isfinite(crop)
            total[seen] += crop[seen]
            weight[seen] += 1
    kernel = np.maximum(np.where(weight > 0, total / np.maximum(weight, 1), 0.0), 0.0)
    return kernel / kernel.max()


def _group_captures(bench: Bench, prototype: Prototype, geometry: GeometryResult, groups: list[np.ndarray]
                    ) -> dict[str, np.ndarray]:
    """Each group's light in the LCD's frame (its grey mean, the dark frame subtracted; the LCD's outermost
    pixels, which the camera sees half on the bezel, NaN). A camera whose exposure can be set is brought to
    :data:`FILL` of full scale on the first group's brightest pixel (at most ×:data:`MAX_GAIN`) first."""
    spec, camera = prototype.backlight, bench.camera
    maps = panel_maps(prototype.lcd, geometry)
    open_all = {p.name: np.full((p.height, p.width, 3), OPEN, np.uint16) for p in prototype.panels}

    def seen(name: str, lit: np.ndarray, check: bool = True) -> np.ndarray:
        levels = np.zeros(spec.led_count)
        levels[lit] = 1.0
        image = linear_capture(camera, bench.capture(name, open_all, check=check, leds=levels))
        image = to_panel(image, maps).mean(axis=2)
        image[[0, -1], :], image[:, [0, -1]] = np.nan, np.nan
        return image

    base = getattr(camera, "exposure", None)
    try:
        if base is not None:
            probe = seen("backlight-probe", groups[0])
            camera.exposure = base * float(np.clip(FILL / np.nanmax(probe), 1.0 / MAX_GAIN, MAX_GAIN))
        dark = seen("backlight-dark", np.zeros(0, dtype=int), check=False)
        return {f"backlight-group-{n}": seen(f"backlight-group-{n}", g) - dark for n, g in enumerate(groups)}
    finally:
        if base is not None:
            camera.exposure = base


def binned_image(image: np.ndarray, step: int) -> np.ndarray:
    """``image`` averaged over ``step × step`` blocks (the last partial row and column of blocks dropped)."""
    h, w = (image.shape[0] // step) * step, (image.shape[1] // step) * step
    return image[:h, :w].reshape(h // step, step, w // step, step).mean(axis=(1, 3))


def unbinned(params: np.ndarray, step: int) -> np.ndarray:
    """Parameters ``[log σ, a, x, y]`` fitted on a :func:`binned_image` in the full image's pixels: block i's
    centre is pixel ``i step + (step - 1) / 2``, and the blocks' box (variance ``(step² - 1) / 12``) is taken
    out of σ²; the amplitudes scale alike for every LED (the gains are relative)."""
    if step == 1:
        return params
    k = (params.size - 1) // 3
    out = params.copy()
    out[0] = 0.5 * np.log(np.exp(2 * params[0]) * step ** 2 - (step ** 2 - 1) / 12.0)
    out[1 + k :] = params[1 + k :] * step + (step - 1) / 2
    return out


def calibrate_backlight(bench: Bench, prototype: Prototype, geometry: GeometryResult) -> BacklightFit:
    """The backlight step on an open ``bench`` (see the module docstring), the LCD seen through ``geometry``.

    Raises
    ------
    InputError
        If the prototype has no ``[backlight]`` table.
    """
    from hwdisplay.displays.backlight import grid_positions

    if prototype.backlight is None:
        raise InputError(f"{prototype.source or 'prototype'}: steps backlight needs a [backlight] table", field="steps")
    spec, lcd = prototype.backlight, prototype.lcd
    groups = led_groups(spec.rows, spec.columns)
    captures = _group_captures(bench, prototype, geometry, groups)
    pitch = max(lcd.height / spec.rows, lcd.width / spec.columns)
    centres = grid_positions(spec.rows, spec.columns, lcd.height, lcd.width)[:, ::-1]
    images = list(captures.values())
    step = max(1, int(pitch // FIT_PITCH_PX))
    binned = [binned_image(i, step) for i in images]
    fitted, residual = fit_leds(binned, groups, (centres - (step - 1) / 2) / step, spec.psf_sigma * pitch / step)
    params = unbinned(fitted, step)
    k = spec.led_count
    sigma = float(np.exp(params[0]))
    a = params[1 : 1 + k]
    positions = np.stack([params[1 + k : 1 + 2 * k], params[1 + 2 * k :]], axis=1)
    return BacklightFit(sigma, sigma / pitch, positions, a / a.mean(), measured_kernel(images, groups, params),
                        residual, captures)
