"""The LED backlight of an HDR display: LED positions, the PSF h and the blur operator H of Eq. 11–12.

The backlight luminance at pixel x is ``(h ⊗ Ξ^(b))(x) = Σ_j h(x - p_j) ξ_b[j]``: LED j at pixel position
``p_j`` (rounded to the nearest pixel centre) driven at level ``ξ_b[j] ∈ [0, 1]``. In matrix form the
backlight image is ``H ξ_b`` (Eq. 12), H having one row per pixel and one column per LED.

Units: the PSF is normalised so that all LEDs at full drive give at most 1 anywhere, so 1 is the display's
full-white luminance (the prototype's ``peak_nits``). Two ways to apply H, which agree to rounding:

- on the whole image by FFT convolution (:meth:`Backlight.image`, and its adjoint :meth:`Backlight.adjoint`,
  a correlation sampled at the LEDs), O(N log N) for N pixels, what the full solve uses;
- on a sample of pixels as a sparse matrix (:meth:`Backlight.rows`), O(samples × LEDs in reach), what the
  adaptive solve on a fraction of the pixels uses.
"""

from __future__ import annotations

import numpy as np
from scipy import sparse
from scipy.spatial import cKDTree

from hwdisplay.errors import InputError


def grid_positions(rows: int, cols: int, height: int, width: int) -> np.ndarray:
    """Pixel positions ``(K, 2)`` as ``(y, x)`` of a ``rows × cols`` LED grid, one LED at the centre of each
    cell of the image, row-major from the top-left LED (the order on the wire)."""
    if rows < 1 or cols < 1:
        raise InputError(f"the LED grid must be at least 1x1, got {cols}x{rows}")
    if rows > height or cols > width:
        raise InputError(f"an LED grid of {cols}x{rows} is finer than the {width}x{height} image")
    y = (np.arange(rows) + 0.5) * height / rows - 0.5
    x = (np.arange(cols) + 0.5) * width / cols - 0.5
    yy, xx = np.meshgrid(y, x, indexing="ij")
    return np.stack([yy.ravel(), xx.ravel()], axis=1)


def gaussian_psf(sigma: float, radius: int) -> np.ndarray:
    """A Gaussian PSF ``exp(-r² / 2σ²)`` sampled on ``(2 radius + 1)²`` pixels (unnormalised)."""
    if not (np.isfinite(sigma) and sigma > 0):
        raise InputError(f"the PSF's sigma must be a finite number > 0 pixels, got {sigma}")
    d = np.arange(-radius, radius + 1, dtype=np.float64)
    g = np.exp(-0.5 * (d / sigma) ** 2)
    return np.outer(g, g)


class Backlight:
    """LEDs behind an LCD: positions, PSF and the operator H of Eq. 12.

    Parameters
    ----------
    height, width
        The LCD's resolution in pixels.
    positions
        LED positions ``(K, 2)`` as pixel ``(y, x)``; rounded to pixel centres, and inside the image.
    psf
        The PSF h at pixel resolution, odd-sized and centred (a Gaussian from :func:`gaussian_psf` or a
        measured kernel); scaled here so that all LEDs at 1 give at most 1.
    grid
        ``(rows, cols)`` when the LEDs form a regular grid (for smoothness and reports), else ``None``.
    gains
        Measured per-LED gains ``(K,)`` (``hwdisplay calibrate --steps backlight``): LED j at level ξ_j emits
        ``g_j ξ_j``, so H's column j is scaled by ``g_j``; ``None``: all 1.
    """

    def __init__(self, height: int, width: int, positions: np.ndarray, psf: np.ndarray,
                 grid: tuple[int, int] | None = None, gains: np.ndarray | None = None) -> None:
        psf = np.asarray(psf, dtype=np.float64)
        if psf.ndim != 2 or psf.shape[0] % 2 == 0 or psf.shape[1] % 2 == 0:
            raise InputError(f"the PSF must be a 2D kernel of odd size, got shape {psf.shape}")
        if not np.all(np.isfinite(psf)) or psf.min() < 0 or psf.max() <= 0:
            raise InputError("the PSF must be finite, non-negative and not all zero")
        positions = np.rint(np.asarray(positions, dtype=np.float64)).astype(np.int64)
        if positions.ndim != 2 or positions.shape[1] != 2 or positions.shape[0] < 1:
            raise InputError(f"LED positions must be a (K, 2) array of (y, x), got shape {positions.shape}")
        inside = (positions[:, 0] >= 0) & (positions[:, 0] < height) & (positions[:, 1] >= 0) & (
            positions[:, 1] < width)
        if not inside.all():
            raise InputError(f"{np.count_nonzero(~inside)} LED positions lie outside the {width}x{height} image")
        self.height, self.width = int(height), int(width)
        self.positions = positions
        self.grid = grid
        self.gains = np.ones(len(positions)) if gains is None else np.asarray(gains, dtype=np.float64).reshape(-1)
        if self.gains.shape != (len(positions),) or not np.all(np.isfinite(self.gains)) or self.gains.min() <= 0:
            raise InputError(f"LED gains must be {len(positions)} positive numbers, got shape {self.gains.shape}")
        self.radius = (psf.shape[0] // 2, psf.shape[1] // 2)
        self.psf = psf
        self.psf = psf / float(self.image(np.ones(self.count)).max())

    @classmethod
    def gaussian(cls, height: int, width: int, rows: int, cols: int, sigma: float = 1.0,
                 positions: np.ndarray | None = None) -> Backlight:
        """A ``rows × cols`` grid (LEDs at the cell centres, or at ``positions`` ``(K, 2)`` as ``(y, x)``) with
        a Gaussian PSF of ``sigma`` LED pitches, cut at 3σ (at most the image size, which is all a 1×1 grid
        needs)."""
        if rows < 1 or cols < 1:
            raise InputError(f"the LED grid must be at least 1x1, got {cols}x{rows}")
        if not (np.isfinite(sigma) and sigma > 0):
            raise InputError(f"psf_sigma must be a finite number > 0 of LED pitches, got {sigma}", field="psf_sigma")
        pitch = max(height / rows, width / cols)
        sigma_px = sigma * pitch
        radius = int(min(np.ceil(3 * sigma_px), max(height, width)))
        where = grid_positions(rows, cols, height, width) if positions is None else positions
        return cls(height, width, where, gaussian_psf(sigma_px, radius), (rows, cols))

    @property
    def count(self) -> int:
        """Number of LEDs, K."""
        return int(self.positions.shape[0])

    @property
    def pixels(self) -> int:
        """Number of LCD pixels, N."""
        return self.height * self.width

    def _impulses(self, levels: np.ndarray) -> np.ndarray:
        flat = self.positions[:, 0] * self.width + self.positions[:, 1]
        return np.bincount(flat, weights=levels * self.gains, minlength=self.pixels).reshape(self.height, self.width)

    def convolve(self, levels: np.ndarray) -> np.ndarray:
        """``H ξ_b`` over the whole image, ``(height, width)`` (Eq. 11, by FFT), for any real levels: the linear
        operator itself (:func:`hwdisplay.operators.blur`), FFT round-off included."""
        levels = np.asarray(levels, dtype=np.float64)
        if levels.shape != (self.count,):
            raise ValueError(f"expected {self.count} LED levels, got shape {levels.shape}")
        from scipy import signal  # here: its import (~1 s) is not paid by every process that loads H

        return signal.fftconvolve(self._impulses(levels), self.psf, mode="same")

    def image(self, levels: np.ndarray) -> np.ndarray:
        """The backlight ``H ξ_b`` over the whole image, ``(height, width)`` (Eq. 11, by FFT; :meth:`convolve`
        with its round-off below 0 cut)."""
        return np.maximum(self.convolve(levels), 0.0)

    def adjoint(self, image: np.ndarray) -> np.ndarray:
        """``Hᵀ g`` for a per-pixel image g ``(height, width)``: the correlation of g with h at each LED (for
        the gradient of Eq. 12 in ξ_b)."""
        from scipy import signal

        correlated = signal.fftconvolve(np.asarray(image, dtype=np.float64), self.psf[::-1, ::-1], mode="same")
        return correlated[self.positions[:, 0], self.positions[:, 1]] * self.gains

    def rows(self, pixels: np.ndarray) -> sparse.csr_matrix:
        """The rows of H (Eq. 12) for flat pixel indices ``pixels``: a sparse ``(n, K)`` matrix (the LEDs within the
        PSF's reach of each pixel)."""
        pixels = np.asarray(pixels, dtype=np.int64)
        yx = np.stack(np.divmod(pixels, self.width), axis=1)
        scale = np.maximum(np.array(self.radius, dtype=np.float64), 0.5)
        pairs = cKDTree(yx / scale).sparse_distance_matrix(cKDTree(self.positions / scale), 1.0 + 1e-9,
                                                           p=np.inf, output_type="ndarray")
        i, j = pairs["i"], pairs["j"]
        dy = yx[i, 0] - self.positions[j, 0] + self.radius[0]
        dx = yx[i, 1] - self.positions[j, 1] + self.radius[1]
        keep = (dy >= 0) & (dy < self.psf.shape[0]) & (dx >= 0) & (dx < self.psf.shape[1])
        i, j, dy, dx = i[keep], j[keep], dy[keep], dx[keep]
        values = self.psf[dy, dx] * self.gains[j]
        return sparse.csr_matrix((values, (i, j)), shape=(pixels.size, self.count))

    def neighbours(self) -> np.ndarray:
        """Pairs ``(P, 2)`` of adjacent LEDs on the grid (right and down neighbours), for smoothness; empty
        when the LEDs are not a grid."""
        if self.grid is None:
            return np.zeros((0, 2), dtype=np.int64)
        rows, cols = self.grid
        ids = np.arange(rows * cols).reshape(rows, cols)
        right = np.stack([ids[:, :-1].ravel(), ids[:, 1:].ravel()], axis=1)
        down = np.stack([ids[:-1, :].ravel(), ids[1:, :].ravel()], axis=1)
        return np.concatenate([right, down])
