"""The virtual rig's true LED backlight: what lights the LCD the virtual camera sees (Sec. 5.4, Eq. 11).

The levels are what the virtual LED driver latched (:meth:`~hwdisplay.drivers.cameras.virtual.VirtualCamera.lit`);
the light behind LCD pixel x is ``B(x) = Σ_j g_j ξ_j k(x - p_j)`` with the rig's *true* PSF ``k`` (a Gaussian of
``psf_sigma`` LED pitches, the pitch as the display model takes it: the larger of the grid's cell sides),
per-LED gains ``g_j = 1 + gain_spread N(0, 1)`` and centres ``p_j`` = the grid's cell centres
(:func:`~hwdisplay.displays.backlight.grid_positions`) ``+ position_spread_px N(0, 1)``, at sub-pixel
positions, drawn from ``[seed, 20]`` of the rig camera's seed. Units as the model's: all LEDs of gain 1 at the
cell centres, at 1, give at most 1.
"""

from __future__ import annotations

import numpy as np
from hwdisplay.drivers.prototype import Prototype

from hwdisplay.displays.backlight import grid_positions
from hwdisplay.rig import Rig

#: The stream of the rig's seed the gains and positions are drawn from.
STREAM = 20


class RigBacklight:
    """The true backlight of an HDR prototype's LCD on a virtual rig (see the module docstring).

    Attributes
    ----------
    positions
        True LED centres ``(K, 2)`` as LCD pixel ``(x, y)``, wire order.
    gains
        True gains ``(K,)``.
    sigma_px
        The true PSF's sigma in LCD pixels.
    """

    def __init__(self, rig: Rig, prototype: Prototype) -> None:
        spec, lcd = prototype.backlight, prototype.lcd
        self.shape = (lcd.height, lcd.width)
        rng = np.random.default_rng([rig.camera.seed, STREAM])
        centres = grid_positions(spec.rows, spec.columns, *self.shape)[:, ::-1]
        self.gains = 1.0 + rig.gain_spread * rng.standard_normal(spec.led_count)
        self.positions = centres + rig.position_spread_px * rng.standard_normal(centres.shape)
        self.sigma_px = rig.psf_sigma * max(lcd.height / spec.rows, lcd.width / spec.columns)
        self._scale = 1.0
        self._scale = 1.0 / float(self._sum(np.ones(spec.led_count), centres).max())

    def _sum(self, weights: np.ndarray, positions: np.ndarray) -> np.ndarray:
        """``Σ_j w_j k(x - p_j)`` over the LCD, separably: ``Gyᵀ diag(w) Gx``."""
        h, w = self.shape
        gx = np.exp(-0.5 * ((np.arange(w)[None, :] - positions[:, :1]) / self.sigma_px) ** 2)
        gy = np.exp(-0.5 * ((np.arange(h)[None, :] - positions[:, 1:]) / self.sigma_px) ** 2)
        return self._scale * (gy.T * weights[None, :]) @ gx

    def image(self, levels: np.ndarray) -> np.ndarray:
        """The light behind the LCD, ``(height, width)`` float32, for LED levels ``(K,)`` in [0, 1]."""
        levels = np.clip(np.asarray(levels, dtype=np.float64).ravel(), 0.0, 1.0)
        if levels.shape != self.gains.shape:
            raise ValueError(f"expected {self.gains.size} LED levels, got {levels.size}")
        return self._sum(self.gains * levels, self.positions).astype(np.float32)
