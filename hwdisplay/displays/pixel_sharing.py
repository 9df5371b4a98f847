"""Optical pixel sharing (Sec. 5.5, Eq. 13): two low-resolution panels show a higher-resolution image.

Two time steps whose light the eye adds up (Eq. 13; the projector runs them at twice the frame rate):

    f(x) = u⊗Ξ^(f,1)(x)  +  u⊗Ξ^(f,2)(x) · h⊗Ξ^(b,2)(x)

The target is scaled into ``[0, 1]``, what step 1 alone reaches, like the plain low-resolution display
it is compared with; step 2 adds the edges.

Step 1 shows a low-resolution image on the front panel alone (the back panel open). Step 2 shows an
edge image: the front panel, semi-transparent (relaxed from the binary blocker of Sajadi et al. 2012),
times the back panel replicated over it by the jumbling function h. ``u`` upsamples by ``factor`` (each
front pixel covers a ``factor × factor`` block). ξ → ``front`` ``(2, …)`` and ``back`` ``(1, …)``.

The jumbling function implemented (``jumble="tile"``) images the back panel, at the target's pixel pitch,
``factor × factor`` times side by side over the front panel, so target pixel ``(y, x)`` sees back pixel
``(y mod H_b, x mod W_b)``, ``H_b × W_b`` being the panel size. For factor 2 and a 4×4 target::

    target pixel x:   0 1 2 3          front pixel (u):  0 0 1 1          back pixel (h):  0 1 0 1
                      │ │ │ │                            └┬┘ └┬┘                           a b a b
                                                     one block each                 a, b each seen twice

Every back pixel appears in ``factor²`` places, one per tile, and every front block holds ``factor²``
different back pixels; the front pixel of a block gates which of its back pixels' light passes. h is a
convolution with ``factor²`` deltas, as in the paper. The structure of the problem is that of the HDR
display (Eq. 12): bounded least squares in ``[0, 1]``, solved here with multiplicative updates on the
sampled pixels (the first term is fitted with them, not subtracted from a separately rendered
low-resolution image, which would cost ``1 / factor²`` of the pixels up front).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from hwdisplay.displays.base import DisplayModel
from hwdisplay.errors import InputError
from hwdisplay.metrics import psnr
from hwdisplay.rays import RayLattice

JUMBLES = ("tile",)
_TINY = 1e-12


@dataclass
class SharingDesign:
    """A sample set of target pixels: which front and back panel pixel each one sees."""

    front: np.ndarray
    back: np.ndarray


class PixelSharingDisplay(DisplayModel):
    """A ``factor ×`` super-resolution projector by optical pixel sharing (Eq. 13).

    Parameters
    ----------
    lattice
        The target image (one view, one frame).
    factor
        Super-resolution per axis (2: 2×2, the default).
    jumble
        The jumbling function h (``tile``; see the module docstring).
    seed
        Seed of the initial panels (0.5 plus N(0, 0.01)).
    """

    name = "pixel-sharing"

    def __init__(self, lattice: RayLattice, factor: int = 2, jumble: str = "tile", sparsity: float = 0.05,
                 seed: int = 0) -> None:
        super().__init__(lattice)
        if lattice.views != 1 or lattice.frames != 1:
            raise InputError(f"pixel sharing shows an image: the target has {lattice.views_y}x{lattice.views_x} "
                             f"views and {lattice.frames} frames")
        if not 2 <= int(factor) <= 8:
            raise InputError(f"--factor must be 2-8, got {factor}")
        if jumble not in JUMBLES:
            raise InputError(f"--jumble must be one of {', '.join(JUMBLES)}, got {jumble!r}")
        if not sparsity >= 0:
            raise InputError(f"--sparsity must be >= 0, got {sparsity}")
        self.factor, self.jumble, self.sparsity = int(factor), jumble, float(sparsity)
        #: ``(rows, columns)`` of both panels.
        self.panel_shape = (-(-lattice.height // self.factor), -(-lattice.width // self.factor))
        rng = np.random.default_rng(seed)
        pixels, channels = self.panel_shape[0] * self.panel_shape[1], lattice.channels
        #: ``Ξ^(f,1)``, ``Ξ^(f,2)``: the front panel in the two steps, ``(2, pixels, channels)``; step 2
        #: starts nearly closed, so only edges the samples find open it.
        self.front = np.clip(np.stack([np.full((pixels, channels), 0.5), np.full((pixels, channels), 0.05)])
                             + 0.01 * rng.standard_normal((2, pixels, channels)), 1e-3, 1)
        #: ``Ξ^(b,2)``: the back panel in step 2, ``(pixels, channels)``.
        self.back = np.clip(0.5 + 0.01 * rng.standard_normal((pixels, channels)), 0, 1)

    # -- geometry ---------------------------------------------------------------------------------------
    def panel_pixels(self, index: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Flat front pixel (``u``: the block) and back pixel (``h``: the tile) each target pixel sees."""
        _, _, _, y, x = self.lattice.coords(index)
        hb, wb = self.panel_shape
        return (y // self.factor) * wb + x // self.factor, (y % hb) * wb + x % wb

    # -- image formation --------------------------------------------------------------------------------
    def forward(self, index: np.ndarray) -> np.ndarray:
        """Perceived radiance of target pixels (Eq. 13: the sum of the two steps), ``(n, channels)``."""
        f, b = self.panel_pixels(index)
        return self.front[0, f] + self.front[1, f] * self.back[b]

    # -- solver -----------------------------------------------------------------------------------------
    def prepare(self, index: np.ndarray) -> SharingDesign:
        """The panel pixels of the sample set."""
        return SharingDesign(*self.panel_pixels(index))

    def _sum(self, pixels: np.ndarray, values: np.ndarray) -> np.ndarray:
        """``Σ`` of per-sample ``values (n, channels)`` into panel ``pixels``."""
        channels = values.shape[1]
        size = self.panel_shape[0] * self.panel_shape[1]
        flat = (pixels[:, None] * channels + np.arange(channels)).ravel()
        return np.bincount(flat, weights=values.ravel(), minlength=size * channels).reshape(size, channels)

    def update(self, design: SharingDesign, target: np.ndarray, iterations: int) -> None:
        """Multiplicative updates of the three panel images on the sample set, each kept in ``[0, 1]``:
        ``Ξ ← Ξ · Σ l ∂f/∂Ξ / Σ f ∂f/∂Ξ`` (Lee–Seung for a sum of non-negative terms), with the sparsity
        term ``λ`` in the denominator of the edge image's front panel."""
        target = np.asarray(target, dtype=np.float64)
        f, b = design.front, design.back
        for _ in range(iterations):
            self._step(self.front[0], f, 1.0, design, target)  # step 1: ∂f/∂Ξ^(f,1) = 1
            self._step(self.front[1], f, self.back[b], design, target, self.sparsity)  # Γ = λ ‖Ξ^(f,2)‖₁
            self._step(self.back, b, self.front[1, f], design, target)
        self._fill_low_resolution(f)

    def _step(self, layer: np.ndarray, pixels: np.ndarray, grad: np.ndarray | float, design: SharingDesign,
              target: np.ndarray, penalty: float = 0.0) -> None:
        """One multiplicative update of ``layer`` (in place) from the samples seeing its ``pixels``, with
        ``∂f/∂Ξ = grad`` per sample and an L1 ``penalty`` in the denominator."""
        estimate = self.forward_design(design)
        grad = np.broadcast_to(grad, target.shape)
        numerator, denominator = self._sum(pixels, target * grad), self._sum(pixels, estimate * grad) + penalty
        ratio = np.divide(numerator, denominator, out=np.ones_like(numerator), where=denominator > _TINY)
        np.clip(layer * ratio, 0.0, 1.0, out=layer)

    def _fill_low_resolution(self, sampled: np.ndarray) -> None:
        """Fill the step-1 image where no sample fell from the sampled pixels around it (normalised
        Gaussian interpolation, σ = 1.5 panel pixels): the "remaining parameters filled in using only the
        regularisation term" of Sec. 4 (Algorithm 2, line 6)."""
        h, w = self.panel_shape
        seen = np.zeros(h * w, dtype=bool)
        seen[sampled] = True
        if seen.all() or not seen.any():
            return
        weight = ndimage.gaussian_filter(seen.reshape(h, w).astype(np.float64), 1.5, mode="nearest")
        image = self.front[0].reshape(h, w, -1) * seen.reshape(h, w, 1)
        smooth = np.stack([ndimage.gaussian_filter(image[..., c], 1.5, mode="nearest")
                           for c in range(image.shape[2])], axis=-1)
        filled = np.divide(smooth, weight[..., None], out=np.full_like(smooth, 0.5), where=weight[..., None] > 1e-6)
        self.front[0, ~seen] = np.clip(filled.reshape(h * w, -1)[~seen], 0.0, 1.0)

    def forward_design(self, design: SharingDesign) -> np.ndarray:
        """:meth:`forward` for a prepared sample set."""
        return self.front[0, design.front] + self.front[1, design.front] * self.back[design.back]

    def objective(self, design: SharingDesign, target: np.ndarray) -> float:
        """``Σ_S ‖l - f‖²`` on the sample set."""
        return float(np.sum((np.asarray(target, dtype=np.float64) - self.forward_design(design)) ** 2))

    # -- parameters and evaluation --------------------------------------------------------------------------
    def layers(self) -> dict[str, np.ndarray]:
        """The two time steps of both panels: ``front`` ``(2, h, w, c)``; ``back`` ``(2, h, w, c)``, open in
        step 1."""
        h, w = self.panel_shape
        back = np.stack([np.ones_like(self.back), self.back])
        return {"front": self.front.reshape(2, h, w, -1), "back": back.reshape(2, h, w, -1)}

    def parameters(self) -> dict[str, np.ndarray]:
        """ξ: the panels' time steps (see :meth:`layers`)."""
        return self.layers()

    def config(self) -> dict[str, object]:
        """The display's configuration, for ``result.json``."""
        return {"rank": 2, "factor": self.factor, "jumble": self.jumble, "layer_shape": list(self.panel_shape)}

    def evaluation(self, target) -> dict[str, float]:
        """``baseline_psnr_db`` (the plain low-resolution display: block means, upsampled), and PSNR in the
        edge regions (target gradient over 0.1, dilated by a pixel) of both, against the whole target."""
        lat = self.lattice
        index = np.arange(lat.size)
        image = np.asarray(target(index), dtype=np.float64).reshape(lat.height, lat.width, -1)
        shown = self.forward(index).reshape(image.shape)
        k, (hb, wb) = self.factor, self.panel_shape
        padded = np.pad(image, ((0, hb * k - lat.height), (0, wb * k - lat.width), (0, 0)), mode="edge")
        means = padded.reshape(hb, k, wb, k, -1).mean(axis=(1, 3))
        baseline = np.repeat(np.repeat(means, k, axis=0), k, axis=1)[: lat.height, : lat.width]
        gradient = np.hypot(*np.gradient(image.mean(axis=2)))
        edges = ndimage.binary_dilation(gradient > 0.1)
        out = {"baseline_psnr_db": psnr(baseline, image), "edge_fraction": float(edges.mean())}
        if edges.any():
            out["edge_psnr_db"] = psnr(shown[edges], image[edges])
            out["baseline_edge_psnr_db"] = psnr(baseline[edges], image[edges])
        return out
