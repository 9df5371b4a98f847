"""SART on the sampled rays (Eq. 7): the multilayer display's tomography in the log domain.

With the attenuations ``a_n`` of the layers and the log target ``b = -log l``, ``b ≈ Σ_n A_n a_n``, ``A_n``
the gather of layer n's pixels onto the rays (:func:`hwdisplay.operators.gather`). SART projects and
back-projects over the samples only (the paper's modification, Sec. 5.1), in ordered subsets of views, and
clips to the bounds ``0 ≤ a_n ≤ -log t_min``. The numpy reference path composes each sweep from the gathers
and their scatters ``A_nᵀ``; the numba path runs :func:`~hwdisplay.displays.kernels.sart` over bundles of rays
that cross the same pixels.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hwdisplay import operators
from hwdisplay.displays import kernels as fused
from hwdisplay.solvers.base import Solver

#: Sampled rays per layer pixel that a SART subset keeps at least, where the sample set is sparse (about what a
#: subset of a 9 × 9-view lattice's full target holds in 16 subsets).
RAYS_PER_SUBSET = 5


def sampled_subsets(subsets: int, rays: int, total: int, views: int) -> int:
    """SART's ordered subsets on a sample set of ``rays`` of the lattice's ``total`` (``views`` views): at most
    ``subsets``, and few enough that a subset holds :data:`RAYS_PER_SUBSET` sampled rays per layer pixel
    (``views · rays / total`` of them in all), at least 1. A sparse set dealt into all the subsets leaves most
    pixels one ray a subset, which the pixel's normalised step then fits exactly (a Kaczmarz step per ray: the
    solve follows each ray's noise and generalises badly); ``full`` keeps them all, as does a dense lattice."""
    per_pixel = views * rays / max(total, 1)
    return max(1, min(subsets, int(round(per_pixel / RAYS_PER_SUBSET))))


@dataclass
class TomographyDesign:
    """A sample set on the layer stack, ordered by SART subset.

    Attributes
    ----------
    touched : list of ndarray
        Per layer, the flat layer pixels the samples cross (sorted).
    local : ndarray of intp, ``(rays, N)``
        For each ray (in subset order), its pixel's position in ``touched`` of each layer.
    order : ndarray of intp
        The permutation from the caller's ray order to subset order.
    bounds : ndarray of intp
        Subset ``s`` holds rays ``bounds[s]:bounds[s + 1]`` (in subset order).
    weight : ndarray or None
        Each ray's weight in the least-squares objective (in subset order); ``None``: all 1.
    groups : BackProjection or None
        The back-projection structure of the numba path; ``None`` on the numpy path.
    """

    touched: list[np.ndarray]
    local: np.ndarray
    order: np.ndarray
    bounds: np.ndarray
    weight: np.ndarray | None = None
    groups: BackProjection | None = None


@dataclass
class BackProjection:
    """SART's back-projection on the numba path (:func:`~hwdisplay.displays.kernels.sart`), built once per
    sample set: the touched pixels of all layers one after the other; the rays of a subset that cross the
    same pixel of every layer merged into one *bundle* (they have one residual, so SART needs only their
    summed weight and weighted log target: about 5 rays a bundle on planes4d); each subset's bundles grouped
    by the pixel of each layer they cross.

    Attributes
    ----------
    offsets : ndarray of int64
        Layer ``n``'s touched pixels are rows ``offsets[n]:offsets[n + 1]`` of the stacked values.
    of_ray : ndarray of intp
        Each ray's bundle (rays in subset order; bundles ordered by subset).
    local : ndarray of int64 ``(bundles, N)``
        Each bundle's row in the stacked values for each layer.
    subsets : ndarray of int64
        Subset ``s``'s bundles are ``subsets[s]:subsets[s + 1]``.
    bounds : ndarray of int64
        Subset ``s``'s groups are ``bounds[s]:bounds[s + 1]``.
    pixel, start, inverse_hits : ndarray
        Per group: its row in the stacked values, the range of its bundles in ``bundles``, ``1 / Σ w`` of their
        rays (0 where that is 0).
    bundles : ndarray of int64
        The bundles of each group, group by group.
    weight : ndarray of float64
        Each bundle's summed ray weight.
    ray_weight : ndarray of float64 or None
        Each ray's weight (in subset order; ``None``: all 1).
    """

    offsets: np.ndarray
    of_ray: np.ndarray
    local: np.ndarray
    subsets: np.ndarray
    bounds: np.ndarray
    pixel: np.ndarray
    start: np.ndarray
    inverse_hits: np.ndarray
    bundles: np.ndarray
    weight: np.ndarray
    ray_weight: np.ndarray | None


class SART(Solver):
    """Ordered-subset SART on Eq. 7 for a :class:`~hwdisplay.displays.multilayer.MultilayerDisplay`, on the
    sampled rays, with per-ray weights (SART on the weighted least-squares problem)."""

    weighted = True

    def __init__(self, display) -> None:
        super().__init__(display)
        #: :meth:`_bundle_targets`' last result and what it was made from.
        self._summed: tuple | None = None
        #: Whether a sparse sample set is dealt into :func:`sampled_subsets` (the synthesis loop's sampled
        #: methods set it) or always into the display's ``subsets`` (a layer placement's early solves, ``full``).
        self.sparse_subsets = False

    def set_samples(self, index: np.ndarray, target: np.ndarray | None, weights: np.ndarray | None = None) -> SART:
        """:meth:`Solver.set_samples`, and the last sample set's bundle targets (:meth:`_bundle_targets`) let go."""
        self._summed = None
        return super().set_samples(index, target, weights)

    def prepare(self, index: np.ndarray, weights: np.ndarray | None) -> TomographyDesign:
        """Group the samples into SART subsets (views round-robin, :func:`sampled_subsets` of them) and find
        the layer pixels they touch; ``weights`` (one per ray, ≥ 0) weight the rays' squared errors (``None``:
        1 each)."""
        d = self.display
        _, vy, vx, _, _ = d.lattice.coords(index)
        count = sampled_subsets(d.subsets, index.size, d.lattice.size, d.lattice.views) if self.sparse_subsets \
            else d.subsets
        subset = (vy * d.lattice.views_x + vx) % count
        order = np.argsort(subset, kind="stable")
        bounds = np.searchsorted(subset[order], np.arange(count + 1))
        found = d.stack.touched(index[order])
        touched, local = [pixels for pixels, _ in found], np.stack([of_ray for _, of_ray in found], axis=1)
        weight = None if weights is None else weights[order]
        groups = None if d.kernels == "numpy" else _back_projection(touched, local, bounds, weight, count)
        return TomographyDesign(touched, local, order, bounds, weight, groups)

    def run(self, iterations: int) -> None:
        """SART sweeps on Eq. 7 over the subsets (the samples only: the modified SART of Sec. 5.1, Algorithm
        2, line 8), then write the touched pixels back.

        For each subset, the residual ``e = b - Σ_n A_n a_n`` of its rays is spread back evenly over the N
        layers they cross and averaged per pixel over the subset's rays through it:
        ``a_n ← clip(a_n + λ A_nᵀ(e / N) / A_nᵀ 1, 0, -log t_min)``; with ray weights ``w_r``, the weighted mean
        ``A_nᵀ(w e / N) / A_nᵀ w`` (SART on the weighted least-squares problem ``Σ_S w_r e_r²``).
        """
        d, design = self.display, self.design
        count = d.layer_count
        values = [d.attenuation[n, design.touched[n]] for n in range(count)]
        if design.groups is not None:
            g = design.groups
            stacked = np.concatenate(values)
            summed = self._bundle_targets()
            fused.sart(stacked, g.local, summed, g.weight, g.subsets, g.bounds, g.pixel, g.start, g.bundles,
                       g.inverse_hits, d.relaxation / count, d.max_attenuation, iterations, np.empty_like(summed))
            values = np.split(stacked, g.offsets[1:-1])
        else:
            b = d.log_target(np.asarray(self.target)[design.order])
            subsets = [self._subset(s, values) for s in range(design.bounds.size - 1)]
            for _ in range(iterations):
                for rays, gathers, hits in filter(None, subsets):
                    weight = None if design.weight is None else design.weight[rays]
                    residual = b[rays] - sum(a.forward(v) for a, v in zip(gathers, values, strict=True))
                    share = (d.relaxation / count) * (residual if weight is None else residual * weight[:, None])
                    for n, (a, hit) in enumerate(zip(gathers, hits, strict=True)):
                        step = a.adjoint(share)  # Aᵀ, Eq. 7
                        np.divide(step, hit[:, None], out=step, where=hit[:, None] > 0)
                        values[n] = np.clip(values[n] + step, 0.0, d.max_attenuation)
        for n in range(count):
            d.attenuation[n, design.touched[n]] = values[n]

    def _bundle_targets(self) -> np.ndarray:
        """Each bundle's weighted log target, ``Σ w b`` over its rays ``(bundles, C)`` (the numba path):
        loop-invariant, so made once per sample set and target and kept for the solve's later runs."""
        d, design, cached = self.display, self.design, self._summed
        if cached is None or cached[0] is not design or cached[1] is not self.target:
            g = design.groups
            b = d.log_target(np.asarray(self.target)[design.order])
            weighted = b if g.ray_weight is None else b * g.ray_weight[:, None]
            summed = operators.gather(g.of_ray, g.weight.size, (d.lattice.channels,)).adjoint(weighted)
            self._summed = design, self.target, summed
        return self._summed[2]

    def _subset(self, s: int, values: list[np.ndarray]) -> tuple[slice, list, list] | None:
        """Subset ``s``'s rays, the gathers ``A_n`` of each layer's touched pixels onto them, and ``A_nᵀ w`` (the
        weight of the subset's rays through each pixel); ``None`` for an empty subset."""
        design, channels = self.design, self.display.lattice.channels
        rays = slice(design.bounds[s], design.bounds[s + 1])
        local = design.local[rays]
        if local.shape[0] == 0:
            return None
        gathers = [operators.gather(local[:, n], v.shape[0], (channels,)) for n, v in enumerate(values)]
        weight = np.ones(local.shape[0]) if design.weight is None else design.weight[rays]
        return rays, gathers, [operators.gather(local[:, n], v.shape[0]).adjoint(weight) for n, v in enumerate(values)]

    def objective(self) -> float:
        """``Σ_S w_r ‖b - Σ_n A_n a_n‖²``: the least-squares objective of Eq. 7 on the sample set (``w_r`` the
        rays' weights, 1 unless the design has others)."""
        d, design = self.display, self.design
        b = d.log_target(np.asarray(self.target)[design.order])
        channels = (d.lattice.channels,)
        estimate = sum(operators.gather(design.local[:, n], t.size, channels).forward(d.attenuation[n, t])
                       for n, t in enumerate(design.touched))
        error = np.sum((b - estimate) ** 2, axis=1)
        return float(np.sum(error if design.weight is None else error * design.weight))


def _back_projection(touched: list[np.ndarray], local: np.ndarray, bounds: np.ndarray, weight: np.ndarray | None,
                     subsets: int) -> BackProjection:
    """Bundle each subset's rays by the pixels they cross and group the bundles by the pixel of each layer
    (:class:`BackProjection`)."""
    rays, count = local.shape
    offsets = np.zeros(count + 1, dtype=np.int64)
    np.cumsum([t.size for t in touched], out=offsets[1:])
    subset = np.repeat(np.arange(subsets), np.diff(bounds))
    # bundle ids in (subset, pixel of layer 0, of layer 1, …) order, one layer at a time (no overflow)
    of_ray = subset.astype(np.int64)
    for n in range(count):
        of_ray = np.unique(of_ray * (offsets[n + 1] - offsets[n]) + local[:, n], return_inverse=True)[1].ravel()
    bundles = int(of_ray.max()) + 1 if rays else 0
    first = np.zeros(bundles, dtype=np.intp)
    first[of_ray] = np.arange(rays)
    stacked, in_subset = local[first] + offsets[:-1], subset[first]
    summed = np.bincount(of_ray, weights=weight, minlength=bundles).astype(np.float64)
    # one group per (subset, stacked pixel); the key orders groups by subset, then by layer and pixel
    key = (in_subset[:, None] * offsets[-1] + stacked).ravel()
    order = np.argsort(key, kind="stable")
    groups, start = np.unique(key[order], return_index=True)
    hits = np.add.reduceat(np.repeat(summed, count)[order], start) if groups.size else np.zeros(0)
    inverse = np.divide(1.0, hits, out=np.zeros_like(hits), where=hits > 0)
    every = np.arange(subsets + 1)
    return BackProjection(offsets, of_ray.astype(np.intp), stacked, np.searchsorted(in_subset, every),
                          np.searchsorted(groups // offsets[-1], every), groups % offsets[-1],
                          np.append(start, order.size).astype(np.int64), inverse,
                          (order // count).astype(np.int64), summed, weight)
