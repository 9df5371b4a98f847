"""The backlight of an HDR display made from its settings: an LED grid or measured LED positions, a Gaussian PSF
or a measured one (the blur H of Eq. 11, :class:`~hwdisplay.displays.backlight.Backlight`)."""

from __future__ import annotations

import numpy as np

from hwdisplay.displays.backlight import Backlight, grid_positions


def make_backlight(height: int, width: int, leds: tuple[int, int], psf_sigma: float = 1.0,
                   psf: np.ndarray | None = None, positions: np.ndarray | None = None,
                   gains: np.ndarray | None = None) -> Backlight:
    """The backlight for an LCD of ``height × width``: a ``leds = (columns, rows)`` grid, its LEDs at the cell
    centres or at measured ``positions`` ``(K, 2)`` (LCD pixel ``(x, y)``, wire order), with a Gaussian PSF of
    ``psf_sigma`` LED pitches or the measured kernel ``psf`` (at LCD pixel resolution), and the measured LED
    ``gains`` ``(K,)`` (``None``: all 1)."""
    cols, rows = leds
    yx = None if positions is None else np.asarray(positions, dtype=np.float64)[:, ::-1]
    if psf is None:
        gaussian = Backlight.gaussian(height, width, rows, cols, psf_sigma, yx)
        if gains is None:
            return gaussian
        psf = gaussian.psf
    return Backlight(height, width, grid_positions(rows, cols, height, width) if yx is None else yx, psf,
                     (rows, cols), gains)
