"""HDR dual modulation (Sec. 5.4, Eq. 11–12): a full-resolution LCD in front of a blurred LED backlight.

Image formation (Eq. 11), per pixel x and colour channel c::

    f_c(x) = t_c(x) · B(x),   B = H ξ_b,   t_c = ℓ + (1 - ℓ) q(ξ_f,c)

with ``ξ_b ∈ [0, 1]^K`` the LED levels (``leds``), H the PSF blur (:mod:`hwdisplay.displays.backlight`),
``ξ_f ∈ [0, 1]`` the LCD (``lcd``), ℓ the LCD's leakage (``leakage``: its transmittance when closed, e.g.
1/1000) and q the quantisation to the LCD's bit depth. Luminance 1 is the display's full white.

The optimisation (Eq. 12). The LCD is not a free variable: for a given backlight it follows per pixel in
closed form, ``ξ_f = clip((l / B - ℓ) / (1 - ℓ), 0, 1)``, and then reproduces the target exactly wherever
``ℓ B ≤ l ≤ B``. What is left is a bounded problem in the K LED levels alone::

    min_{0 ≤ ξ_b ≤ 1}  1/N Σ_{x ∈ S} (log10(clip(Y(x), ℓB(x), B(x)) + δ) - log10(Y(x) + δ))²  + Γ(ξ_b)

on a sample S of the pixels (all pixels for ``full``), Y being the target's luminance and N the image's
pixel count. Every term, the temporal one of animations included, is divided by N, so the data term on a
sample weighs |S|/N of the whole image's against Γ. The paper writes
the data term as ``‖1 - ξ_f ∘ H ξ_b‖²``, the target normalised to 1 per pixel: the relative error, which
to first order is this log-luminance error; the log form treats too dark and too bright alike and is what
``psnr_db`` measures. Γ (weights ``power`` and ``smooth``, documented in :class:`HDRDisplay`) biases towards lower LED
levels (power) and smooth LED patterns. The LCD's rounding to its bit depth enters as its expected error
where the LCD is not saturated. For animations a temporal term (the spatio-temporal PSF h(x, t) of Eq. 12)
ties each frame's backlight to its neighbours' where the target is static: jointly over the sequence
(:func:`~hwdisplay.solvers.lbfgsb.sequence_objective`) or causally to the previous frame
(:meth:`HDRDisplay.set_previous`). The problem is solved with L-BFGS-B (bounds enforced exactly;
:class:`~hwdisplay.solvers.lbfgsb.LBFGSB`, the display's solver).

ξ = (ξ_b, ξ_f): :meth:`HDRDisplay.forward` reads the LEDs and the LCD and nothing else; the LCD follows the
LEDs in closed form over the target (:attr:`HDRDisplay.lcd`) whenever they are set.

The greedy heuristic (Seetzen et al. 2004), the baseline and the solvers' starting point: each LED is set
from the target's maximum luminance over its cell (or the square root of it), then the LCD divides.
"""

from __future__ import annotations

import numpy as np
from scipy import ndimage
from scipy.spatial import cKDTree

from hwdisplay import operators
from hwdisplay.displays.backlight import Backlight
from hwdisplay.displays.base import DisplayModel
from hwdisplay.errors import InputError
from hwdisplay.metrics import psnr_from_mse
from hwdisplay.rays import RayLattice
from hwdisplay.solvers.lbfgsb import LBFGSB

#: Brightest and darkest pixels per LED cell in the first sample set (:meth:`HDRDisplay.initial_samples`).
ENVELOPE = 4
#: Rec. 709 luminance weights of linear RGB.
LUMINANCE = np.array([0.2126, 0.7152, 0.0722])
GREEDY = ("max", "sqrt")
_LN10 = np.log(10.0)


def luminance(rgb: np.ndarray) -> np.ndarray:
    """Luminance ``Y`` of linear values ``(…, C)``: Rec. 709 for RGB, the value itself for one channel."""
    rgb = np.asarray(rgb, dtype=np.float64)
    return rgb[..., 0] if rgb.shape[-1] == 1 else rgb @ LUMINANCE


def log_error(emitted_y: np.ndarray, target_y: np.ndarray, floor: float) -> np.ndarray:
    """Squared log-luminance error ``(log10(f + δ) - log10(l + δ))²`` per pixel, δ = ``floor``."""
    return (np.log10(emitted_y + floor) - np.log10(target_y + floor)) ** 2


def led_cells(backlight: Backlight) -> np.ndarray:
    """The LED nearest each pixel, ``(N,)``: the pixel's cell."""
    yy, xx = np.divmod(np.arange(backlight.pixels), backlight.width)
    return cKDTree(backlight.positions).query(np.stack([yy, xx], axis=1))[1]


def greedy_leds(target_y: np.ndarray, backlight: Backlight, mode: str = "max",
                cells: np.ndarray | None = None) -> np.ndarray:
    """LED levels of the greedy heuristic (Seetzen et al. 2004): the target's largest luminance over the
    pixels nearest each LED (``max``), or its square root (``sqrt``), clipped to [0, 1]."""
    if mode not in GREEDY:
        raise InputError(f"greedy mode must be one of {', '.join(GREEDY)}, got {mode!r}")
    cells = led_cells(backlight) if cells is None else cells
    peak = ndimage.maximum(np.asarray(target_y).ravel(), labels=cells, index=np.arange(backlight.count))
    levels = np.clip(np.nan_to_num(np.asarray(peak, dtype=np.float64)), 0.0, 1.0)
    return np.sqrt(levels) if mode == "sqrt" else levels


class HDRDisplay(DisplayModel):
    """An LCD over an LED backlight, optimised by Eq. 12.

    Parameters
    ----------
    target
        The target in display units (1 = full white), ``(height, width, channels)``: the LCD follows it in
        closed form (the problem the display's ξ is fitted to, not part of its image formation), so the whole
        image is needed (Sec. 5.4: the HDR image is available up front; only the
        LED subproblem is solved on a sample of pixels).
    backlight
        The LEDs and their PSF.
    leakage
        ℓ, the LCD's transmittance when closed (1/1000 by default).
    lcd_bits
        Bit depth of the LCD (0: continuous).
    power
        Weight of the power-saving term of Γ, ``power · mean(ξ_b)`` (0 by default). A small weight keeps
        LEDs low where the LCD can open instead.
    smooth
        Weight of the smoothness term of Γ, ``smooth · mean((ξ_i - ξ_j)²)`` over neighbouring LEDs.
    temporal
        Weight of the temporal term (animations; see :meth:`set_previous`).
    floor
        δ of the log error: luminance below it counts as black (1e-5 of full white: 5 decades).
    exposure
        The factor that took the target file into display units (recorded; :meth:`target_scale`).
    greedy
        The greedy mode of the starting LED levels (``max`` or ``sqrt``).
    """

    name = "hdr"
    solver = LBFGSB

    def __init__(self, target: np.ndarray, backlight: Backlight, leakage: float = 1e-3, lcd_bits: int = 8,
                 power: float = 0.0, smooth: float = 0.0, temporal: float = 0.0, floor: float = 1e-5,
                 exposure: float = 1.0, greedy: str = "max") -> None:
        target = np.asarray(target, dtype=np.float64)
        if target.ndim != 3 or target.shape[:2] != (backlight.height, backlight.width):
            raise InputError(f"the HDR target is {target.shape[:2]} pixels but the backlight is made for "
                             f"{(backlight.height, backlight.width)}")
        if not 0 <= leakage < 1:
            raise InputError(f"leakage must be in [0, 1), got {leakage}")
        if not 0 <= int(lcd_bits) <= 16:
            raise InputError(f"LCD bit depth must be 0-16, got {lcd_bits}")
        for name, value in (("power", power), ("smooth", smooth), ("temporal", temporal)):
            if not value >= 0:
                raise InputError(f"the {name} weight must be >= 0, got {value}")
        if not floor > 0:
            raise InputError(f"the log floor must be > 0, got {floor}")
        height, width, channels = target.shape
        super().__init__(RayLattice(1, 1, height, width, frames=1, channels=channels))
        self.target = target
        self.target_y = luminance(target).ravel()
        self.backlight = backlight
        self.leakage, self.lcd_bits = float(leakage), int(lcd_bits)
        self.power, self.smooth, self.temporal = float(power), float(smooth), float(temporal)
        self.floor, self.exposure, self.greedy = float(floor), float(exposure), greedy
        self.pairs = backlight.neighbours()
        self.previous: np.ndarray | None = None
        self.static: np.ndarray | None = None
        step = 1.0 / ((1 << self.lcd_bits) - 1) if self.lcd_bits else 0.0
        #: The LCD's expected rounding error in log10 units where it is not saturated, times ``(Y + δ)²``.
        self.rounding = (step * (1.0 - self.leakage)) ** 2 / (12.0 * _LN10 ** 2)
        self._cells = led_cells(backlight)
        self.leds = greedy_leds(self.target_y, backlight, greedy, self._cells)

    # --- display model protocol ------------------------------------------------------------------------

    @property
    def leds(self) -> np.ndarray:
        """ξ_b, the LED levels ``(K,)`` in [0, 1]."""
        return self._leds

    @leds.setter
    def leds(self, levels: np.ndarray) -> None:
        levels = np.asarray(levels, dtype=np.float64)
        if levels.shape != (self.backlight.count,) or not np.all(np.isfinite(levels)):
            raise ValueError(f"expected {self.backlight.count} finite LED levels, got shape {levels.shape}")
        self._leds = np.clip(levels, 0.0, 1.0)
        # B = H ξ_b (the blur of hwdisplay.operators), its FFT round-off below 0 cut as in Backlight.image
        self._image = np.maximum(operators.blur(self.backlight).forward(self._leds), 0.0).ravel()
        self._lcd: np.ndarray | None = None  # follows the new backlight (:attr:`lcd`)

    @property
    def lcd(self) -> np.ndarray:
        """ξ_f, the LCD ``(pixels, C)`` in [0, 1]: unless set, what Eq. 11 solved per pixel gives over the current
        backlight (:meth:`lcd_for` of the target; Sec. 5.4: the LCD follows the LEDs in closed form, so setting
        :attr:`leds` resets it to that)."""
        if self._lcd is None:
            self._lcd = self.lcd_for(self.target.reshape(-1, self.lattice.channels), self._image)
        return self._lcd

    @lcd.setter
    def lcd(self, values: np.ndarray) -> None:
        self._lcd = np.clip(np.asarray(values, dtype=np.float64).reshape(-1, self.lattice.channels), 0.0, 1.0)

    @property
    def backlight_image(self) -> np.ndarray:
        """B = H ξ_b over the image, ``(height, width)``."""
        return self._image.reshape(self.backlight.height, self.backlight.width)

    def target_scale(self, peak: float) -> float:
        """The target is given in display units already (scaled by ``exposure`` when it was read)."""
        return 1.0

    def lcd_for(self, target: np.ndarray, backlight: np.ndarray) -> np.ndarray:
        """ξ_f in closed form (Eq. 11 solved per pixel, Sec. 5.4) for target values ``(n, C)`` over the
        backlight ``(n,)``, quantised."""
        with np.errstate(divide="ignore", invalid="ignore"):
            ratio = np.where(backlight[:, None] > 0, target / backlight[:, None], 1.0)
        lcd = np.clip((ratio - self.leakage) / (1.0 - self.leakage), 0.0, 1.0)
        if self.lcd_bits:
            top = (1 << self.lcd_bits) - 1
            lcd = np.rint(lcd * top) / top
        return lcd

    def transmittance(self, index: np.ndarray) -> np.ndarray:
        """The LCD's transmittance ``t_c = ℓ + (1 - ℓ) q(ξ_f,c)`` at pixels ``index``, ``(n, C)`` (Eq. 11), from
        :attr:`lcd` (quantised where it follows the backlight)."""
        pick = operators.gather(index, self.backlight.pixels, (self.lattice.channels,))
        return self.leakage + (1.0 - self.leakage) * pick.forward(self.lcd)

    def forward(self, index: np.ndarray) -> np.ndarray:
        """Emitted ``f_c = t_c B`` at pixels ``index`` (Eq. 11): ``t`` from the LCD :attr:`lcd`, ``B = H ξ_b``
        from the LEDs :attr:`leds` (a function of ξ = (ξ_b, ξ_f) alone)."""
        return self.transmittance(index) * operators.gather(index, self.backlight.pixels).forward(self._image)[:, None]

    def linearize(self, index: np.ndarray) -> operators.LinearOperator:
        """The Jacobian of Eq. 11 in the LED levels at the current ξ, the LCD held at its transmittance ``t``:
        ``δf = t ∘ P H δξ_b`` (``P`` the gather of pixels ``index``, :mod:`hwdisplay.operators`), ``(K,) → (n, C)``;
        the adjoint is ``Hᵀ Pᵀ Σ_c t_c δℓ_c``."""
        index = np.asarray(index, dtype=np.int64)
        b = self.backlight
        leds, pick, t = operators.blur(b), operators.gather(index, b.pixels), self.transmittance(index)

        def adjoint(y: np.ndarray) -> np.ndarray:
            return leds.adjoint(pick.adjoint(np.einsum("nc,nc->n", t, y)).reshape(b.height, b.width))

        return operators.LinearOperator(leds.in_shape, t.shape,
                                        lambda x: t * pick.forward(leds.forward(x).ravel())[:, None], adjoint,
                                        name="HDR Jacobian")

    def penalty(self, target: np.ndarray, emitted: np.ndarray) -> np.ndarray:
        """ρ per pixel: the squared log-luminance error (the data term of Eq. 12, see the module)."""
        return log_error(luminance(emitted), luminance(target), self.floor)

    def squared_error(self, emitted: np.ndarray, target: np.ndarray) -> np.ndarray:
        """The error ``psnr_db`` is measured in: log-luminance, per pixel."""
        return self.penalty(target, emitted)

    @property
    def psnr_peak(self) -> float:
        """The log-luminance range the PSNR refers to: ``log10((1 + δ) / δ)`` decades."""
        return float(np.log10((1.0 + self.floor) / self.floor))

    def initial_samples(self) -> np.ndarray:
        """The pixels whose bounds bind first: in each LED's cell (the pixels nearest it), the
        ``ENVELOPE`` brightest and darkest (LCD fully open / closed). The target is known up front, so they
        are found without rendering; a sample set without them lets unsampled highlights clip."""
        order = np.lexsort((self.target_y, self._cells))
        cells = self._cells[order]
        starts = np.flatnonzero(np.r_[True, cells[1:] != cells[:-1]])
        ends = np.r_[starts[1:], cells.size]
        rank = np.arange(cells.size) - np.repeat(starts, ends - starts)
        from_end = np.repeat(ends, ends - starts) - 1 - np.arange(cells.size)
        return np.sort(order[(rank < ENVELOPE) | (from_end < ENVELOPE)])

    def set_previous(self, backlight_image: np.ndarray | None, static: np.ndarray | None = None) -> None:
        """The previous frame's backlight ``(height, width)``, or ``None``, and where the target did not
        change since that frame (``static``, boolean ``(height, width)``; everywhere if ``None``).

        The temporal term ``temporal · Σ_{x ∈ S, static} (log10(B + δ) - log10(B_prev + δ))² / N`` is the
        spatio-temporal PSF h(x, t) of Eq. 12 with a causal two-tap temporal kernel (this frame against
        the last), seen through the spatial PSF, in log units because the eye sees relative change. It acts
        where the target is static, so the backlight under a moving object may follow it while the halo
        around it may not flicker (the "walking LED" artefact)."""
        if backlight_image is None:
            self.previous = self.static = None
            return
        self.previous = np.asarray(backlight_image, np.float64).ravel()
        self.static = (np.ones(self.backlight.pixels, bool) if static is None
                       else np.asarray(static, bool).ravel())

    def config(self) -> dict[str, object]:
        """LED grid, PSF, leakage, LCD depth, the weights of Γ and the exposure, for ``result.json``."""
        b = self.backlight
        return {"leds": b.count, "led_grid": None if b.grid is None else [b.grid[1], b.grid[0]],
                "psf_size": list(b.psf.shape), "leakage": self.leakage, "lcd_bits": self.lcd_bits,
                "power_weight": self.power, "smooth_weight": self.smooth, "temporal_weight": self.temporal,
                "log_floor": self.floor, "exposure": self.exposure, "greedy": self.greedy}

    def parameters(self) -> dict[str, np.ndarray]:
        """ξ: ``leds`` ``(K,)`` and the full-resolution ``lcd`` ``(height, width, channels)``."""
        return {"leds": self._leds.copy(), "lcd": self.lcd_image()}

    # --- reports -----------------------------------------------------------------------------------------

    def lcd_image(self) -> np.ndarray:
        """ξ_f over the whole image, ``(height, width, channels)``, quantised."""
        return self.lcd.reshape(self.target.shape)

    def emitted_image(self) -> np.ndarray:
        """f over the whole image, ``(height, width, channels)``."""
        return self.forward(np.arange(self.backlight.pixels)).reshape(self.target.shape)

    def measures(self) -> dict[str, float]:
        """Log-luminance PSNR, relative error ``‖f - l‖ / ‖l‖`` of the luminance and backlight power (the
        mean LED level: 1 is every LED at full drive) of the current parameters over the whole image."""
        emitted = luminance(self.emitted_image()).ravel()
        err = float(np.mean(log_error(emitted, self.target_y, self.floor)))
        norm = float(np.linalg.norm(self.target_y))
        relative = float(np.linalg.norm(emitted - self.target_y) / norm) if norm > 0 else float(np.linalg.norm(emitted))
        psnr = psnr_from_mse(err, self.psnr_peak)
        return {"psnr_db": psnr, "relative_error": relative, "backlight_power": float(self._leds.mean())}

    def evaluation(self, target) -> dict[str, float]:
        """This solution's measures and the greedy baseline's, for ``result.json``."""
        mine = self.measures()
        saved = self._leds
        self.leds = greedy_leds(self.target_y, self.backlight, self.greedy, self._cells)
        greedy = self.measures()
        self.leds = saved
        return {"relative_error": mine["relative_error"], "backlight_power": mine["backlight_power"],
                "psnr_greedy_db": greedy["psnr_db"], "relative_error_greedy": greedy["relative_error"],
                "backlight_power_greedy": greedy["backlight_power"]}
