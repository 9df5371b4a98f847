"""L-BFGS-B on Eq. 12: the HDR display's LED levels, the LCD eliminated in closed form (Sec. 5.4).

For a given backlight ``B = H ξ_b`` the LCD follows per pixel in closed form and reproduces the target
wherever ``ℓ B ≤ l ≤ B``; what is left is a bounded problem in the K LED levels alone (the module docstring of
:mod:`hwdisplay.displays.hdr` writes it out), solved with L-BFGS-B (bounds ``[0, 1]`` enforced exactly) on a
sample S of the pixels. Its gradient runs through the blur's adjoint: ``Hᵀ`` of
:func:`hwdisplay.operators.blur` on the whole image (by FFT), the rows ``H_S`` and their transpose on a sample.
For animations, :func:`solve_sequence` minimises the frames' objectives jointly with the temporal term of the
spatio-temporal PSF h(x, t).
"""

from __future__ import annotations

import contextlib
import functools
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from scipy import optimize, sparse
from threadpoolctl import ThreadpoolController

from hwdisplay import operators
from hwdisplay.solvers.base import Solver

_LN10 = np.log(10.0)


def minimize_bounded(function: Callable[[np.ndarray], tuple[float, np.ndarray]], start: np.ndarray, iterations: int,
                     scale: float, **options) -> np.ndarray:
    """``iterations`` L-BFGS-B iterations on ``function`` (value and gradient) over ``[0, 1]^n`` from ``start``,
    the value and gradient multiplied by ``scale`` (L-BFGS-B's tolerances are absolute: solve the sum, not the
    mean); ``options`` go to SciPy's L-BFGS-B (e.g. ``maxcor``). Returns the solution."""

    def total(x: np.ndarray) -> tuple[float, np.ndarray]:
        value, grad = function(x)
        return value * scale, grad * scale

    with _one_blas_thread():
        solution = optimize.minimize(total, start, jac=True, method="L-BFGS-B", bounds=[(0.0, 1.0)] * start.size,
                                     options={"maxiter": int(iterations), **options})
    return solution.x


@functools.cache
def _blas_pools() -> ThreadpoolController:
    """The BLAS thread pools loaded (NumPy's and SciPy's OpenBLAS), as a ``threadpoolctl`` controller."""
    return ThreadpoolController().select(user_api="blas")


def _one_blas_thread() -> contextlib.AbstractContextManager:
    """One BLAS thread while L-BFGS-B runs: its vectors are of K LED levels and its products small, and BLAS's
    threads only spin against each other (``hdr synth`` of three 36 x 64 frames on two cores: the solve 6.7 s
    with OpenBLAS's default two threads, 0.9 s with one). The result is the one-thread result whatever the
    machine's thread count (a threaded dot product sums in another order)."""
    return _blas_pools().limit(limits=1)


def _sparse_operator(rows: sparse.csr_matrix, rows_t: sparse.csr_matrix, name: str) -> operators.LinearOperator:
    """A sparse matrix and its transpose as a :class:`~hwdisplay.operators.LinearOperator`."""
    return operators.LinearOperator((rows.shape[1],), (rows.shape[0],), lambda x: rows @ x, lambda y: rows_t @ y,
                                    name=name)


@dataclass
class HDRDesign:
    """A sample set of pixels: their indices, target luminance Y and ``log10(Y + δ)``, the weights
    ``c / (Y + δ)²`` of the LCD's rounding error, and ``P H``, the blur onto them (on the whole image: the
    backlight image by FFT, its round-off below 0 cut, and ``Hᵀ`` by FFT; on a sample: the rows ``H_S``)."""

    pixels: np.ndarray
    target_y: np.ndarray
    log_target: np.ndarray
    rounding: np.ndarray
    blur: operators.LinearOperator


class LBFGSB(Solver):
    """L-BFGS-B on Eq. 12 for an :class:`~hwdisplay.displays.hdr.HDRDisplay`: the LED levels on a sample of
    pixels, from the current levels; the LCD follows them in closed form. The target is the display's (the
    HDR image is available up front, Sec. 5.4); :meth:`set_samples` takes ``None`` for it."""

    def __init__(self, display) -> None:
        super().__init__(display)
        b = display.backlight
        self._row_cache = (np.zeros(0, np.int64), sparse.csr_matrix((0, b.count)))
        h = operators.blur(b)  # on the whole image, by FFT: its round-off below 0 cut (Backlight.image)
        self._whole = operators.LinearOperator((b.count,), (b.pixels,), lambda x: np.maximum(h.forward(x), 0.0).ravel(),
                                               lambda y: h.adjoint(y.reshape(b.height, b.width)), name="blur")

    def prepare(self, index: np.ndarray, weights: np.ndarray | None) -> HDRDesign:
        """The pixels of a sample set and the blur onto them (Algorithm 2, line 6)."""
        d = self.display
        index = np.asarray(index, dtype=np.int64)
        if index.size == d.backlight.pixels:
            blur = self._whole
        else:
            rows = self._rows(index)
            blur = _sparse_operator(rows, rows.T.tocsr(), "sampled blur")
        y = d.target_y[index]
        return HDRDesign(index, y, np.log10(y + d.floor), d.rounding / (y + d.floor) ** 2, blur)

    def _rows(self, index: np.ndarray) -> sparse.csr_matrix:
        """Rows of H for ``index``, computed once per pixel: the sample set only grows between iterations."""
        known, rows = self._row_cache
        if known.size:
            pos = np.minimum(np.searchsorted(known, index), known.size - 1)
            new = np.unique(index[known[pos] != index])
        else:
            new = np.unique(index)
        if new.size:
            merged = np.concatenate([known, new])
            order = np.argsort(merged, kind="stable")
            known, rows = merged[order], sparse.vstack([rows, self.display.backlight.rows(new)]).tocsr()[order]
            self._row_cache = (known, rows)
        return rows[np.searchsorted(known, index)]

    def value_and_gradient(self, levels: np.ndarray) -> tuple[float, np.ndarray]:
        """Eq. 12 on the design's pixels (LCD eliminated) and its gradient in ξ_b."""
        d, design = self.display, self.design
        image = design.blur.forward(levels)
        y, floor, leak, n = design.target_y, d.floor, d.leakage, d.backlight.pixels
        dark, bright = image < y, leak * image > y  # LCD fully open / fully closed
        emitted = np.where(dark, image, np.where(bright, leak * image, y))
        slope = np.where(dark, 1.0, np.where(bright, leak, 0.0))
        u = np.log10(emitted + floor) - design.log_target
        value = float(u @ u) / n
        grad_b = (2.0 / (_LN10 * n)) * u * slope / (emitted + floor)
        if d.lcd_bits:  # expected rounding error of the LCD where it is not saturated
            wi = np.where(dark | bright, 0.0, design.rounding) * image
            value += float(wi @ image) / n
            grad_b += (2.0 / n) * wi
        if d.temporal and d.previous is not None:
            v = np.log10(image + floor) - np.log10(d.previous[design.pixels] + floor)
            v *= d.static[design.pixels]
            value += d.temporal * float(v @ v) / n
            grad_b += d.temporal * 2.0 * v / ((image + floor) * _LN10 * n)
        grad = design.blur.adjoint(grad_b)
        value += d.power * float(levels.mean())
        grad += d.power / levels.size
        if d.smooth and d.pairs.size:
            diff = levels[d.pairs[:, 0]] - levels[d.pairs[:, 1]]
            value += d.smooth * float(diff @ diff) / len(diff)
            g = 2.0 * d.smooth * diff / len(diff)
            grad += np.bincount(d.pairs[:, 0], g, levels.size) - np.bincount(d.pairs[:, 1], g, levels.size)
        return value, grad

    def run(self, iterations: int) -> None:
        """``iterations`` L-BFGS-B iterations on Eq. 12 over the design's pixels, from the current LED levels."""
        d = self.display
        d.leds = minimize_bounded(self.value_and_gradient, d.leds, iterations, float(d.backlight.pixels))

    def objective(self) -> float:
        """Eq. 12 (data term plus Γ) on the design's pixels at the current LED levels."""
        return self.value_and_gradient(self.display.leds)[0]


@dataclass
class SequenceDesign:
    """Where the temporal term of an animation is measured: pixels on a grid of ``stride`` (the backlight is
    smooth on the scale of an LED pitch, so a coarse grid sees its change), their rows of H (and transpose),
    whether each is static between consecutive frames ``(F - 1, n)``, and the pixels each one stands for."""

    pixels: np.ndarray
    rows: sparse.csr_matrix
    rows_t: sparse.csr_matrix
    static: np.ndarray
    weight_per_pixel: float


def sequence_design(backlight, static: list[np.ndarray]) -> SequenceDesign:
    """The temporal term's grid: every ``stride``-th pixel in both directions, ``stride`` a quarter of the
    LED pitch (at least 1); ``static`` are the per-transition masks ``(H, W)``."""
    rows, cols = backlight.grid or (1, 1)
    stride = max(1, int(min(backlight.height / rows, backlight.width / cols) // 4))
    yy, xx = np.meshgrid(np.arange(0, backlight.height, stride), np.arange(0, backlight.width, stride),
                         indexing="ij")
    pixels = (yy * backlight.width + xx).ravel()
    h = backlight.rows(pixels)
    masks = np.array([np.asarray(m, bool).ravel()[pixels] for m in static]).reshape(len(static), pixels.size)
    return SequenceDesign(pixels, h, h.T.tocsr(), masks, backlight.pixels / pixels.size)


def sequence_objective(levels: np.ndarray, solvers: list[LBFGSB], sequence: SequenceDesign,
                       weight: float) -> tuple[float, np.ndarray]:
    """Eq. 12 over a whole animation, with the spatio-temporal PSF h(x, t), and its gradient.

    ``levels`` ``(F·K,)`` stacks the LED levels of the F frames. The value is ``Σ_t E_t(ξ_t)`` (each
    frame's data term and Γ on its own sample, :meth:`LBFGSB.value_and_gradient` of its solver) plus the
    temporal term ``weight · Σ_{t ≥ 1} Σ_{x static_t} (log10(B_t(x) + δ) - log10(B_{t-1}(x) + δ))² / N``: the
    backlight seen through the spatial PSF and a two-tap temporal kernel, where the target did not change between
    the frames, over the image (on the grid of ``sequence``, each grid pixel standing for its cell). It is
    non-causal: frame t is pulled towards t - 1 and t + 1 alike, so LEDs ramp before a bright object
    arrives and fade after it leaves, instead of switching (the "walking LED").
    """
    first = solvers[0].display
    x = levels.reshape(len(solvers), first.backlight.count)
    floor, pixels = first.floor, first.backlight.pixels
    value, grad = 0.0, np.zeros_like(x)
    images = sequence.rows @ x.T  # (grid pixels, F): the backlight of every frame on the grid
    logs = np.log10(images + floor)
    for t, solver in enumerate(solvers):
        v, g = solver.value_and_gradient(x[t])
        value += v
        grad[t] += g
    scale = weight * sequence.weight_per_pixel / pixels
    u = (logs[:, 1:] - logs[:, :-1]) * sequence.static.T  # (grid pixels, F - 1)
    value += scale * float(np.sum(u * u))
    g = 2.0 * scale * u / _LN10
    grad[1:] += (sequence.rows_t @ (g / (images[:, 1:] + floor))).T
    grad[:-1] -= (sequence.rows_t @ (g / (images[:, :-1] + floor))).T
    return value, grad.ravel()


def solve_sequence(solvers: list[LBFGSB], static: list[np.ndarray], weight: float, iterations: int) -> None:
    """Minimise :func:`sequence_objective` jointly over the frames' LED levels with L-BFGS-B (bounds
    ``[0, 1]``), from the displays' current levels; the result is set on the displays. ``solvers`` hold each
    frame's display and sample set; ``static`` are the per-transition masks ``(H, W)`` of where the target did
    not change."""
    displays = [solver.display for solver in solvers]
    sequence = sequence_design(displays[0].backlight, static)
    start = np.concatenate([d.leds for d in displays])
    solution = minimize_bounded(lambda levels: sequence_objective(levels, solvers, sequence, weight), start,
                                iterations, float(displays[0].backlight.pixels), maxcor=20)
    for display, levels in zip(displays, solution.reshape(len(displays), -1), strict=True):
        display.leds = levels
