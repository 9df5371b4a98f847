"""Optical pixel sharing (Sec. 5.5, Eq. 13): two low-resolution panels show a higher-resolution image.

Two time steps whose light the eye adds up (Eq. 13; the projector runs them at twice the frame rate):

    f(x) = u⊗Ξ^(f,1)(x)  +  u⊗Ξ^(f,2)(x) · h⊗Ξ^(b,2)(x)

The target is scaled into ``[0, 1]``, what step 1 alone reaches, like the plain low-resolution display
it is compared with; step 2 adds the edges.

Step 1 shows a low-resolution image on the front panel alone (the back panel open). Step 2 shows an
edge image: the front panel, semi-transparent (relaxed from the binary blocker of Sajadi et al. 2012),
times the back panel replicated over it by the jumbling function h. ``u`` upsamples by ``factor`` (each
front pixel covers a ``factor × factor`` block). ξ → ``front`` ``(2, …)`` and ``back`` ``(1, …)``.

The first term is handled as Sec. 5.5 says: a low-resolution version of the image is computed in one pass
over the target (:meth:`~hwdisplay.solvers.sharing.SharingUpdates.prepass`) and subtracted, and the edge image
is fitted to the
remainder ``r = l - u⊗Ξ^(f,1)`` on the sampled pixels only. Where no sample has been, step 1 is the block
mean (the plain low-resolution display) and the edge image is closed. Where the edge image is fitted,
step 1 is the block minimum by default (``low_resolution="min"``): then ``r ≥ 0``, which the
non-negative edge term can add, and ``r = 0`` on flat blocks. With the block mean there too (``"mean"``)
the remainder is signed and the edge term cannot show its negative half (measured on ``builtin:edges``
256 × 192, factor 2, ``hwdisplay synth --display pixel-sharing --scene builtin:edges --method full --evaluate
final``, all pixels, 30 iterations: 30.08 dB with the minimum, 23.06 dB with ``--low-resolution mean``, 20.39 dB
for the plain display). A sample brings its whole block into the solve
(:meth:`~hwdisplay.solvers.sharing.SharingUpdates.companions`).

The jumbling function h maps each target pixel to the back pixel it sees (:func:`jumble_pixels`; the
virtual observer shows the same map, :func:`back_pixel_map`). ``H_b × W_b`` is the panel size, and
``ty = y // H_b``, ``ly = y mod H_b`` the tile and the row within it (``x`` likewise with ``W_b``).

``jumble="tile"`` images the back panel, at the target's pixel pitch, ``factor × factor`` times side by
side over the front panel, so target pixel ``(y, x)`` sees back pixel ``(y mod H_b, x mod W_b)``. h is a
convolution with ``factor²`` deltas (shifts by multiples of ``(H_b, W_b)``), as in the paper.

``jumble="mirror"`` images it ``factor × factor`` times too, but every odd tile (in y, and independently in
x) mirrored, as folding optics or a kaleidoscope would: row ``ly`` if ``ty`` is even, else ``H_b - 1 - ly``.
Neighbouring tiles then meet at a fold, not at a seam. h is no longer shift-invariant: it is the same sum of
``factor²`` deltas applied to the back panel's even (mirror) extension of period ``2 H_b × 2 W_b``, i.e. a
linear map sending each back pixel to ``factor²`` places, one per tile, reflected in the odd ones.

For factor 2 and a 4×4 target (``W_b = 2``), along x::

    target pixel x:   0 1 2 3          front pixel (u):  0 0 1 1
                      │ │ │ │                            └┬┘ └┬┘
                                                     one block each

    back pixel (h), tile:    0 1 0 1          back pixel (h), mirror:  0 1 1 0
                             a b a b                                   a b│b a
                      a, b each seen twice                       folded at the tile border

Every back pixel appears in ``factor²`` places, one per tile (where the image is ``factor`` times the
panel size), and every front block holds ``factor²`` different back pixels where ``factor`` divides the
panel size (for ``tile`` it suffices that ``H_b, W_b ≥ factor``; with ``mirror`` a block straddling a fold
sees the fold's row or column twice); the front pixel of a block gates which of its back pixels' light
passes. With the first term fixed the problem has the structure of the HDR display's (Eq. 12): a product
of two bounded images fitted in the least-squares sense, here with multiplicative updates on the sampled
pixels.
"""

from __future__ import annotations

import numpy as np
from scipy import ndimage

from hwdisplay import operators
from hwdisplay.displays import kernels as fused
from hwdisplay.displays.base import DisplayModel
from hwdisplay.displays.jumbles import JUMBLES
from hwdisplay.errors import InputError
from hwdisplay.footprint import PIXEL_SHARING_BYTES
from hwdisplay.memory import check_allocation
from hwdisplay.metrics import psnr
from hwdisplay.rays import RayLattice
from hwdisplay.solvers.sharing import SharingUpdates

#: How the low-resolution image of step 1 is made from each ``factor × factor`` block of the target.
LOW_RESOLUTION = ("min", "mean")
def check_jumble(jumble: str) -> None:
    """Refuse a jumbling function that is not one of :data:`JUMBLES`, naming the field ``jumble``."""
    if jumble not in JUMBLES:
        raise InputError(f"jumble must be one of {', '.join(JUMBLES)}, got {jumble!r}", field="jumble")


def jumble_pixels(jumble: str, y: np.ndarray, x: np.ndarray,
                  panel_shape: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    """The back pixel that target pixel ``(y, x)`` sees through the jumbling function h (Eq. 13).

    Parameters
    ----------
    jumble
        The jumbling function: one of :data:`JUMBLES` (``tile``, ``mirror``; see the module docstring).
    y, x
        Target pixel rows and columns (integer arrays of one shape).
    panel_shape
        ``(H_b, W_b)``, rows and columns of the back panel.

    Returns
    -------
    tuple of numpy.ndarray
        ``(by, bx)``, the back pixel's row and column, each of the shape of ``y``.
    """
    check_jumble(jumble)
    return JUMBLES[jumble](np.asarray(y, dtype=np.int64), np.asarray(x, dtype=np.int64),
                           (int(panel_shape[0]), int(panel_shape[1])))


def back_pixel_map(jumble: str, height: int, width: int, panel_shape: tuple[int, int]) -> np.ndarray:
    """h of Eq. 13 as an image: the flat back pixel ``by · W_b + bx`` every target pixel sees, ``(height,
    width)`` int32 (what :class:`hwdisplay.drivers.observer.SharingObserver` shows through)."""
    y, x = np.mgrid[0:height, 0:width]
    by, bx = jumble_pixels(jumble, y, x, panel_shape)
    return (by * int(panel_shape[1]) + bx).astype(np.int32)


class PixelSharingDisplay(DisplayModel):
    """A ``factor ×`` super-resolution projector by optical pixel sharing (Eq. 13).

    Parameters
    ----------
    lattice
        The target image (one view, one frame).
    factor
        Super-resolution per axis (2: 2×2, the default).
    jumble
        The jumbling function h (``tile`` or ``mirror``; see the module docstring).
    low_resolution
        Step 1's image from each block of the target: ``min`` or ``mean`` (see the module docstring).
    sparsity
        λ of the L1 term ``Γ = λ ‖Ξ^(f,2)‖₁`` on the edge image's front panel (per sampled pixel).
    kernels
        The solver path (:data:`~hwdisplay.displays.kernels.KERNELS`): ``numpy``, the reference, or ``numba``,
        the fused kernels; ``None``: numba where it is installed.
    """

    name = "pixel-sharing"
    solver = SharingUpdates

    def __init__(self, lattice: RayLattice, factor: int = 2, jumble: str = "tile", low_resolution: str = "min",
                 sparsity: float = 0.0, kernels: str | None = None) -> None:
        super().__init__(lattice)
        self.kernels = fused.resolve(kernels, self.name)
        if lattice.views != 1 or lattice.frames != 1:
            raise InputError(f"pixel sharing shows an image: the target has {lattice.views_y}x{lattice.views_x} "
                             f"views and {lattice.frames} frames")
        if not 2 <= int(factor) <= 8:
            raise InputError(f"factor must be 2-8, got {factor}", field="factor")
        if lattice.height < int(factor) or lattice.width < int(factor):
            raise InputError(f"factor {int(factor)} needs an image of at least {int(factor)}x{int(factor)} pixels, "
                             f"got {lattice.height}x{lattice.width}", field="factor")
        check_jumble(jumble)
        if low_resolution not in LOW_RESOLUTION:
            raise InputError(f"low_resolution must be one of {', '.join(LOW_RESOLUTION)}, got {low_resolution!r}",
                             field="low_resolution")
        if not (np.isfinite(sparsity) and sparsity >= 0):
            raise InputError(f"sparsity must be finite and >= 0, got {sparsity}", field="sparsity")
        self.factor, self.jumble, self.low_resolution = int(factor), jumble, low_resolution
        self.sparsity = float(sparsity)
        check_allocation(f"a pixel-sharing display of an image of {lattice.width} x {lattice.height} pixels x "
                         f"{lattice.channels} channels", lattice.size * lattice.channels * PIXEL_SHARING_BYTES)
        #: ``(rows, columns)`` of both panels.
        self.panel_shape = (-(-lattice.height // self.factor), -(-lattice.width // self.factor))
        pixels, channels = self.panel_shape[0] * self.panel_shape[1], lattice.channels
        #: ``Ξ^(f,1)``, ``Ξ^(f,2)``: the front panel in the two steps, ``(2, pixels, channels)``. Step 1 is
        #: set by the solver's pre-pass; step 2 stays closed (0) where no sample has been, so it adds nothing there.
        self.front = np.zeros((2, pixels, channels))
        #: ``Ξ^(b,2)``: the back panel in step 2, ``(pixels, channels)``, closed where no sample has been.
        self.back = np.zeros((pixels, channels))
        #: The front and back panel pixels the samples have reached (opened by the solver).
        self.seen_front = np.zeros(pixels, dtype=bool)
        self.seen_back = np.zeros(pixels, dtype=bool)
        #: What the solver's pre-pass (:meth:`~hwdisplay.solvers.sharing.SharingUpdates.prepass`) kept: the
        #: block minimum of the target, ``(pixels, channels)``, and each block's squared error (over its pixels
        #: and channels) while it shows the mean; ``None`` before it.
        self.block_min: np.ndarray | None = None
        self.mean_error: np.ndarray | None = None

    # -- geometry ---------------------------------------------------------------------------------------
    def panel_pixels(self, index: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Flat front pixel (``u``: the block) and back pixel (``h``: :func:`jumble_pixels`) each target
        pixel sees."""
        _, _, _, y, x = self.lattice.coords(index)
        wb = self.panel_shape[1]
        by, bx = jumble_pixels(self.jumble, y, x, self.panel_shape)
        return (y // self.factor) * wb + x // self.factor, by * wb + bx

    def back_pixel_map(self) -> np.ndarray:
        """The flat back pixel every target pixel sees, ``(height, width)`` (:func:`back_pixel_map`)."""
        return back_pixel_map(self.jumble, self.lattice.height, self.lattice.width, self.panel_shape)

    # -- image formation --------------------------------------------------------------------------------
    def forward(self, index: np.ndarray) -> np.ndarray:
        """Perceived radiance of target pixels (Eq. 13: the sum of the two steps), ``(n, channels)``."""
        block, seen = self._gathers(index)
        return block.forward(self.front[0]) + block.forward(self.front[1]) * seen.forward(self.back)

    def _gathers(self, index: np.ndarray) -> tuple[operators.LinearOperator, operators.LinearOperator]:
        """``U`` and ``J``: the gathers of the front pixel (the block, ``u``) and of the back pixel (the jumbling
        ``h``) each target pixel of ``index`` sees (:func:`hwdisplay.operators.gather`)."""
        pixels, channels = self.back.shape
        return tuple(operators.gather(p, pixels, (channels,)) for p in self.panel_pixels(index))

    def linearize(self, index: np.ndarray) -> operators.LinearOperator:
        """The Jacobian of Eq. 13 at the current ξ: with ``U`` and ``J`` the gathers of the front pixel (the
        block, ``u``) and of the back pixel (the jumbling ``h``) each target pixel sees
        (:func:`hwdisplay.operators.gather`), ``δf = U δΞ^(f,1) + U δΞ^(f,2) ∘ J Ξ^(b,2) + U Ξ^(f,2) ∘ J δΞ^(b,2)``;
        ``δξ`` is ``(3, pixels, channels)``: ``front[0]``, ``front[1]``, ``back``."""
        block, seen = self._gathers(index)
        edge_front, edge_back = block.forward(self.front[1]), seen.forward(self.back)

        def forward(x: np.ndarray) -> np.ndarray:
            return block.forward(x[0]) + block.forward(x[1]) * edge_back + edge_front * seen.forward(x[2])

        def adjoint(y: np.ndarray) -> np.ndarray:
            return np.stack([block.adjoint(y), block.adjoint(y * edge_back), seen.adjoint(y * edge_front)])

        return operators.LinearOperator((3, *self.back.shape), (index.size, self.lattice.channels), forward, adjoint,
                                        name="pixel-sharing Jacobian")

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
        return {"rank": 2, "factor": self.factor, "jumble": self.jumble, "layer_shape": list(self.panel_shape),
                "low_resolution": self.low_resolution, "sparsity": self.sparsity}

    def baseline(self, image: np.ndarray) -> np.ndarray:
        """The plain low-resolution display of ``image`` ``(height, width, channels)``: each block's mean over
        its existing pixels (a ragged block at the border has fewer than ``factor²``), upsampled by ``u``;
        what step 1 shows before any sample (the solver's pre-pass), unclipped."""
        lat = self.lattice
        values = np.asarray(image, dtype=np.float64).reshape(lat.height * lat.width, -1)
        f, _ = self.panel_pixels(np.arange(lat.size))
        block = operators.gather(f, self.front.shape[1], values.shape[1:])
        means = block.adjoint(values) / np.bincount(f, minlength=self.front.shape[1])[:, None]
        return means[f].reshape(np.shape(image))

    def evaluation(self, target) -> dict[str, float]:
        """``baseline_psnr_db`` (the plain low-resolution display, :meth:`baseline`), and PSNR in the
        edge regions (target gradient over 0.1, dilated by a pixel) of both, against the whole target."""
        lat = self.lattice
        index = np.arange(lat.size)
        image = np.asarray(target(index), dtype=np.float64).reshape(lat.height, lat.width, -1)
        shown = self.forward(index).reshape(image.shape)
        baseline = self.baseline(image)
        gradient = np.hypot(*np.gradient(image.mean(axis=2)))
        edges = ndimage.binary_dilation(gradient > 0.1)
        out = {"baseline_psnr_db": psnr(baseline, image), "edge_fraction": float(edges.mean())}
        if edges.any():
            out["edge_psnr_db"] = psnr(shown[edges], image[edges])
            out["baseline_edge_psnr_db"] = psnr(baseline[edges], image[edges])
        return out
