"""Multiplicative updates of optical pixel sharing's edge image (Eq. 13), after a pre-pass for step 1 (Sec. 5.5).

With step 1 fixed, the edge image ``Ξ^(f,2) · h⊗Ξ^(b,2)`` is fitted to the remainder ``r = l - u⊗Ξ^(f,1)`` on
the sampled pixels: a product of two bounded images in the least-squares sense. ``U`` and ``J``, the gathers
of each target pixel's front pixel (its block, ``u``) and back pixel (the jumbling ``h``) onto the samples
(:func:`hwdisplay.operators.gather`), give the back-projections ``Uᵀ`` and ``Jᵀ`` of each update. The numpy
reference path composes the update from them; the numba path runs
:func:`~hwdisplay.displays.kernels.sharing_step` over the samples grouped by each panel's pixel.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from dataclasses import dataclass

import numpy as np

from hwdisplay import operators
from hwdisplay.displays import kernels as fused
from hwdisplay.solvers.base import Solver
from hwdisplay.solvers.multiplicative import multiplicative_ratio

#: The least transmittance of a panel pixel the samples have reached: 0 is absorbing under multiplicative
#: updates, so a back pixel closed for one block could never open for another sharing it.
FLOOR = 1e-3


def _reach(seen: np.ndarray, pixels: np.ndarray) -> np.ndarray:
    """Mark ``pixels`` as reached by samples in ``seen`` (in place); the mask of those reached just now."""
    fresh = np.zeros_like(seen)
    fresh[pixels] = True
    fresh &= ~seen
    seen |= fresh
    return fresh


@dataclass
class SampleGroups:
    """The samples grouped by the pixel of one panel they see (the numba path's back-projection structure).

    Attributes
    ----------
    pixel : ndarray of int64
        The panel pixels the samples see, sorted.
    start : ndarray of int64
        ``pixel[u]``'s samples are ``order[start[u]:start[u + 1]]``.
    order : ndarray of int32
        The samples, pixel by pixel.
    theirs : ndarray of int64
        For each sample in ``order``, the other panel's pixel it sees.
    """

    pixel: np.ndarray
    start: np.ndarray
    order: np.ndarray
    theirs: np.ndarray

    @classmethod
    def of(cls, mine: np.ndarray, theirs: np.ndarray) -> SampleGroups:
        """The samples seeing panel pixels ``mine`` (and ``theirs`` on the other panel), grouped by ``mine``."""
        pixel, inverse = np.unique(mine, return_inverse=True)
        order, start = fused.group_rays(inverse.ravel(), pixel.size)
        return cls(pixel, start, order, theirs[order])


@dataclass
class SharingDesign:
    """A sample set of target pixels: which front and back panel pixel each one sees, their gathers ``U``, ``J``
    (:func:`hwdisplay.operators.gather`) and, on the numba path, the samples grouped by each panel's pixel."""

    front: np.ndarray
    back: np.ndarray
    block: operators.LinearOperator
    seen: operators.LinearOperator
    groups: tuple[SampleGroups, SampleGroups] | None = None


class SharingUpdates(Solver):
    """The edge image of a :class:`~hwdisplay.displays.pixel_sharing.PixelSharingDisplay` by multiplicative
    updates for a signed target (Eq. 13), step 1 from a pre-pass (:meth:`prepass`)."""

    #: Accepted chain moves only (Algorithm 3, line 10): a rejected proposal lies mostly on a flat block,
    #: which would join the solve whole (measured on ``builtin:edges``: 30.1 dB on 10 % of the pixels,
    #: against 21.9 dB on 31 % when every rendered pixel is kept).
    records_rejected = False

    def prepass(self, chunks: Iterable[np.ndarray], target: Callable[[np.ndarray], np.ndarray]) -> int:
        """Step 1's low-resolution images, the block mean and the block minimum of the target, computed in
        one pass over ``chunks`` of its pixels (Sec. 5.5); the panel shows the mean until samples reach a
        block (see :meth:`set_samples`). Returns the number of target pixels read."""
        d = self.display
        pixels, channels = d.front.shape[1:]
        low = np.full((pixels, channels), np.inf)
        total, squares = np.zeros((pixels, channels)), np.zeros((pixels, channels))
        read = 0
        for index in chunks:
            values = np.asarray(target(index), dtype=np.float64)
            f, _ = d.panel_pixels(index)
            np.minimum.at(low, f, values)
            block = operators.gather(f, pixels, (channels,))
            total += block.adjoint(values)
            squares += block.adjoint(values * values)
            read += index.size
        f, _ = d.panel_pixels(np.arange(d.lattice.size))
        count = operators.gather(f, pixels).adjoint(np.ones(f.size))[:, None]
        shown = d.front[0] = np.clip(total / count, 0.0, 1.0)
        d.block_min = np.clip(low, 0.0, 1.0)
        # each block's squared error while it shows the mean: Σ (l - c)² = Σ l² - 2 c Σ l + n c²
        d.mean_error = np.maximum(squares - 2 * shown * total + count * shown * shown, 0.0).sum(axis=1)
        return read

    def total_error(self, index: np.ndarray, target: np.ndarray) -> float | None:
        """The squared error over the whole image (Eq. 13): a block no sample has reached still shows the
        block mean of :meth:`prepass`, whose error it kept; the reached ones are whole blocks of the sample
        set (:meth:`companions`), summed from ``index`` and its radiance ``target``."""
        d = self.display
        if d.mean_error is None:
            return None
        f, _ = d.panel_pixels(index)
        diff = np.asarray(target, dtype=np.float64) - d.forward(index)
        return float(d.mean_error.sum() - d.mean_error[np.unique(f)].sum() + np.sum(diff * diff))

    def companions(self, index: np.ndarray) -> np.ndarray:
        """Every target pixel of the blocks ``index`` falls in: a block's front pixel and the back pixels
        it gates are pinned down only by all ``factor²`` pixels together, and a pixel left out would show
        whatever light the fit gave its back pixel elsewhere."""
        lat, k = self.display.lattice, self.display.factor
        _, _, _, y, x = lat.coords(np.asarray(index, dtype=np.int64))
        dy, dx = np.divmod(np.arange(k * k), k)
        rows = (y // k * k)[:, None] + dy
        cols = (x // k * k)[:, None] + dx
        inside = (rows < lat.height) & (cols < lat.width)
        return np.unique(rows[inside] * lat.width + cols[inside])

    def prepare(self, index: np.ndarray, weights: np.ndarray | None) -> SharingDesign:
        """The panel pixels of the sample set and their gathers. Pixels the samples reach for the first time
        open half way (0.5), and there step 1 drops from the block mean to the block minimum
        (``low_resolution="min"``); the rest stay closed and show the plain low-resolution display
        (Algorithm 2, line 6)."""
        d = self.display
        if d.block_min is None:
            raise RuntimeError("SharingUpdates.prepass must set step 1 before the edge image is fitted")
        front, back = d.panel_pixels(index)
        fresh = _reach(d.seen_front, front)
        d.front[1, fresh] = 0.5
        if d.low_resolution == "min":
            d.front[0, fresh] = d.block_min[fresh]
        d.back[_reach(d.seen_back, back)] = 0.5
        pixels, channels = d.back.shape
        block, seen = (operators.gather(p, pixels, (channels,)) for p in (front, back))
        groups = None if d.kernels == "numpy" else (SampleGroups.of(front, back), SampleGroups.of(back, front))
        return SharingDesign(front, back, block, seen, groups)

    def run(self, iterations: int) -> None:
        """Fit the edge image to the remainder ``r = l - u⊗Ξ^(f,1)`` on the sample set (Eq. 12's structure),
        each panel kept in ``[FLOOR, 1]`` where reached, by multiplicative updates for a signed target: with
        ``r = r⁺ - r⁻``, ``Ξ ← Ξ · Σ r⁺ ∂f/∂Ξ / Σ (e + r⁻) ∂f/∂Ξ`` for the edge term ``e``, and the sparsity λ in
        the denominator of the edge image's front panel."""
        d, design = self.display, self.design
        remainder = np.asarray(self.target, dtype=np.float64) - design.block.forward(d.front[0])
        above, below = np.maximum(remainder, 0.0), np.maximum(-remainder, 0.0)
        if design.groups is not None:
            # hoisted: the remainder in each panel's sample order; then one kernel pass per panel step
            steps = [(layer, other, g, above[g.order], below[g.order], penalty)
                     for layer, other, g, penalty in ((d.front[1], d.back, design.groups[0], d.sparsity),
                                                      (d.back, d.front[1], design.groups[1], 0.0))]
            for _ in range(iterations):
                for layer, other, g, up, down, penalty in steps:
                    fused.sharing_step(layer, g.pixel, g.start, g.theirs, other, up, down, penalty, FLOOR)
            return
        for _ in range(iterations):
            self._step(d.front[1], d.seen_front, design.block, design.seen.forward(d.back), above, below, d.sparsity)
            self._step(d.back, d.seen_back, design.seen, design.block.forward(d.front[1]), above, below)

    def _step(self, layer: np.ndarray, seen: np.ndarray, gather: operators.LinearOperator, grad: np.ndarray,
              above: np.ndarray, below: np.ndarray, penalty: float = 0.0) -> None:
        """One multiplicative update of ``layer`` (in place) from the samples seeing its pixels (``gather``, its
        scatter the back-projection), with ``∂f/∂Ξ = grad`` per sample, the remainder split into ``above -
        below`` and an L1 ``penalty``."""
        edge = self._edge()
        numerator = gather.adjoint(above * grad)
        denominator = gather.adjoint((edge + below) * grad + penalty)
        ratio = multiplicative_ratio(numerator, denominator)
        layer[seen] = np.clip(layer[seen] * ratio[seen], FLOOR, 1.0)

    def _edge(self) -> np.ndarray:
        """The edge term ``U Ξ^(f,2) ∘ J Ξ^(b,2)`` of the samples."""
        d, design = self.display, self.design
        return design.block.forward(d.front[1]) * design.seen.forward(d.back)

    def objective(self) -> float:
        """``Σ_S ‖l - f‖² + λ Σ_S Ξ^(f,2)`` on the sample set."""
        d, design = self.display, self.design
        emitted = design.block.forward(d.front[0]) + self._edge()
        data = float(np.sum((np.asarray(self.target, dtype=np.float64) - emitted) ** 2))
        return data + d.sparsity * float(np.sum(design.block.forward(d.front[1])))
