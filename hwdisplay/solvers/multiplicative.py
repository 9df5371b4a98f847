"""Weighted multiplicative updates of the dual-layer display's low-rank factorisation (Eq. 9, rows of Eq. 10).

The update of a layer is the ratio of two back-projections, ``F ← clip(F · Aᵀ(W a ∘ A G) / Aᵀ(W f ∘ A G), 0, 1)``
(:func:`multiplicative_ratio`): ``A`` the gather of the layer's pixels onto the rays
(:func:`hwdisplay.operators.gather`), ``a`` the target, ``f`` the estimate, ``W`` the rays' weights. The
numpy reference path composes it from those operators, chunk by chunk; the numba path runs
:func:`~hwdisplay.displays.kernels.dual_layer_step` over the distinct (front, back) pixel pairs of the rays,
and the ``gl`` path the same update as a GLSL compute shader (:mod:`~hwdisplay.displays.gl_kernels`).
Pixel sharing's multiplicative updates (Eq. 13) are :mod:`hwdisplay.solvers.sharing`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hwdisplay import operators
from hwdisplay.displays import kernels as fused
from hwdisplay.errors import InputError
from hwdisplay.solvers.base import Solver
from hwdisplay.solvers.relaxation import Check, KernelObjective, safeguarded

_TINY = 1e-12
#: Rays per chunk of a design: bounds the solver's workspace (about 150 MB at rank 3, RGB).
CHUNK_RAYS = 1 << 20


def multiplicative_ratio(numerator: np.ndarray, denominator: np.ndarray) -> np.ndarray:
    """``numerator / denominator`` where the denominator is above round-off, else 1 (the pixel keeps its
    value): the factor of a multiplicative update (Eq. 9, 13)."""
    return np.divide(numerator, denominator, out=np.ones_like(numerator), where=denominator > _TINY)


@dataclass
class DesignChunk:
    """One chunk of the rays of a sample set on the dual-layer display.

    Attributes
    ----------
    front_of_ray, back_of_ray : ndarray of intp
        For each ray, the position of its pixel in the design's touched ``front`` / ``back`` pixels.
    front, back : LinearOperator
        The gathers ``A_F``, ``A_G`` of those touched pixels ``(touched, M·C)`` onto the chunk's rays.
    weight : ndarray or None
        Each ray's weight ``W`` in the objective; ``None``: all 1.
    """

    front_of_ray: np.ndarray
    back_of_ray: np.ndarray
    front: operators.LinearOperator
    back: operators.LinearOperator
    weight: np.ndarray | None = None


@dataclass
class PairGroups:
    """The ray pairs of a design grouped by the touched pixel of one layer they back-project onto
    (:func:`~hwdisplay.displays.kernels.group_rays`).

    Attributes
    ----------
    order : ndarray of int32
        The pairs, pixel by pixel; pixel ``p`` back-projects ``order[start[p]:start[p + 1]]``.
    start : ndarray of int64
        ``(touched pixels + 1,)`` offsets into ``order``.
    theirs : ndarray of int32
        For each pair in ``order``, its touched pixel of the other layer.
    weight : ndarray of float64
        For each pair in ``order``, the sum of its rays' weights ``W``.
    """

    order: np.ndarray
    start: np.ndarray
    theirs: np.ndarray
    weight: np.ndarray


@dataclass
class RayPairs:
    """The numba path's back-projection structure, built once per sample set: the distinct (front pixel, back
    pixel) pairs the rays cross. Rays of one pair enter both sums of Eq. 9 alike (``F``, ``G`` and the
    estimate are the pair's), so a solve sums their weights and weighted targets once, and each layer step
    touches each pair once; a dense light field has many rays per pair (planes4d: about 30).

    Attributes
    ----------
    of_ray : ndarray of intp
        Each ray's pair.
    ray_weight : ndarray of float64 or None
        Each ray's weight ``W`` (``None``: all 1).
    by_front, by_back : PairGroups
        The pairs grouped by front and by back pixel.
    """

    of_ray: np.ndarray
    ray_weight: np.ndarray | None
    by_front: PairGroups
    by_back: PairGroups


@dataclass
class DualLayerDesign:
    """A sample set on the dual-layer display (Algorithm 2, line 6: the parameters ξ_S it touches).

    Attributes
    ----------
    front, back : ndarray of int64
        The flat layer pixels the sample set touches, sorted.
    chunks : list of DesignChunk
        The rays, in consecutive chunks of at most :data:`CHUNK_RAYS`.
    carry : ndarray or None
        ``(rays, T, channels)``: earlier frames' contribution to each ray at each time (animations).
    pairs : RayPairs or None
        The rays' (front, back) pixel pairs, grouped by each (the numba path); ``None`` on the numpy path.
    """

    front: np.ndarray
    back: np.ndarray
    chunks: list[DesignChunk]
    carry: np.ndarray | None = None
    pairs: RayPairs | None = None

    @property
    def rays(self) -> int:
        """Number of rays in the sample set."""
        return sum(chunk.front_of_ray.size for chunk in self.chunks)


class MultiplicativeUpdates(Solver):
    """Weighted multiplicative updates of Eq. 9 for a :class:`~hwdisplay.displays.dual_layer.DualLayerDisplay`,
    with its temporal rows (Eq. 10), Tikhonov term λ and proximal prior (``set_temporal``, ``set_prior``)."""

    weighted = True

    def __init__(self, display) -> None:
        super().__init__(display)
        #: The exponent ``w`` of the update's factor, ``F ← clip(F · ratio^w, 0, 1)``
        #: (:mod:`hwdisplay.solvers.relaxation`): 1 is Eq. 9 exactly (what ``adaptive`` and ``uniform`` solve with);
        #: ``full`` over-relaxes a still frame on the numba path (w > 1).
        self.relaxation = 1.0
        #: Over-relaxed updates the safeguard took back (:func:`~hwdisplay.solvers.relaxation.safeguarded`).
        self.rejected = 0
        self._safeguard: Check = safeguarded
        #: The GL compute update per target width (:class:`~hwdisplay.displays.gl_kernels.ComputeUpdate`).
        self._compute: dict[int, object] = {}
        #: The layers' smoothness prior on a sparse sample set (:class:`~hwdisplay.priors.LayerSmoothness`, which
        #: the default ``adaptive`` run sets), or ``None``; not on kernels gl.
        self.smoothness = None
        #: :meth:`_pair_aims`' last result and what it was made from.
        self._aims: tuple | None = None

    @property
    def safeguard(self) -> Check:
        """How over-relaxed updates are checked (a :data:`~hwdisplay.solvers.relaxation.Check`): by default
        :func:`~hwdisplay.solvers.relaxation.safeguarded`, the objective measured on the next update's own pass;
        another check (the tests' numpy reference) is given the same updates and objective."""
        return self._safeguard

    @safeguard.setter
    def safeguard(self, check: Check) -> None:
        if not callable(check):
            raise TypeError(f"the safeguard is a check (hwdisplay.solvers.relaxation.Check), not {check!r}")
        self._safeguard = check

    def prepare(self, index: np.ndarray, weights: np.ndarray | None) -> DualLayerDesign:
        """Layer pixels touched by the sample set and the gathers onto them; ``weights`` (one per ray, ≥ 0)
        are the values of the mask ``W`` of Eq. 9 (``None``: 1 for every sampled ray)."""
        d = self.display
        (touched_f, of_ray_f), (touched_b, of_ray_b) = d.stack.touched(index)
        k = (d.rank * d.lattice.channels,)
        chunks = []
        for start in range(0, index.size, CHUNK_RAYS):
            f, b = of_ray_f[start : start + CHUNK_RAYS], of_ray_b[start : start + CHUNK_RAYS]
            weight = None if weights is None else weights[start : start + CHUNK_RAYS].astype(np.float64)
            # float64 gathers: the reference's arithmetic is float64 whatever the layers' dtype (see _step)
            chunks.append(DesignChunk(f, b, operators.gather(f, touched_f.size, k, np.float64),
                                      operators.gather(b, touched_b.size, k, np.float64), weight))
        carry = None if d.carry is None else np.asarray(d.carry(index), dtype=d.dtype)
        numba = d.kernels != "numpy"
        pairs = _pairs(of_ray_f, of_ray_b, touched_f.size, touched_b.size, weights) if numba else None
        return DualLayerDesign(touched_f, touched_b, chunks, carry, pairs)

    def run(self, iterations: int) -> None:
        """Weighted multiplicative updates of Eq. 9 on the touched layer pixels, then write them back.

        Only the rays of the sample set enter (the mask ``W`` of Eq. 9 selects them, each with its weight
        where the design has weights), and only the layer pixels they touch are updated (``F_S``, ``G_S``).
        The Tikhonov term enters the denominator
        (``… / (W∘(FGᵀ)G + λ F / w_m)``, i.e. ``M λ F`` for equal subframe weights; with weights ``w_m`` the
        estimate is ``Σ_m w_m F_m G_m`` and ``w_m`` cancels from the data term's ratio), the form of
        Lee–Seung updates that keeps ξ ≥ 0 and, for λ = 0, never increases the sampled objective; the
        result is clipped to the bounds ``[0, 1]``, which keeps that property because the majoriser of each
        update is separable per pixel.
        """
        d, design = self.display, self.design
        target = np.asarray(self.target, dtype=d.dtype)
        k = d.rank * d.lattice.channels
        front = d.front[design.front].reshape(-1, k)
        back = d.back[design.back].reshape(-1, k)
        ws = _Workspace(0 if design.pairs else min(design.rays, CHUNK_RAYS), d.time_weights, d.row_weights,
                        d.lattice.channels, d.dtype)
        prior_front = prior_back = None
        if d.prior is not None:
            prior_front, prior_back = d.prior[0][design.front].reshape(-1, k), d.prior[1][design.back].reshape(-1, k)
        if design.pairs is not None:
            self._run_fused(front, back, target, ws, iterations, prior_front, prior_back)
        else:
            for _ in range(iterations):
                front = self._step(front, back, target, ws, True, prior_front)
                back = self._step(back, front, target, ws, False, prior_back)
        d.front[design.front] = front.reshape(-1, d.rank, d.lattice.channels)
        d.back[design.back] = back.reshape(-1, d.rank, d.lattice.channels)

    def _run_fused(self, front: np.ndarray, back: np.ndarray, target: np.ndarray, ws: _Workspace, iterations: int,
                   prior_front: np.ndarray | None, prior_back: np.ndarray | None) -> None:
        """:meth:`run`'s iterations on the numba path, in place on the touched pixels ``front`` and ``back``:
        each layer step is one pass of :func:`~hwdisplay.displays.kernels.dual_layer_step` over the ray pairs
        (:class:`RayPairs`); what each subframe aims at, summed per pair with the rays' weights and laid out in
        each layer's pair order, is made once per sample set and target (:meth:`_pair_aims`). With
        :attr:`relaxation` above 1 (``full``), a still frame's updates are over-relaxed and safeguarded
        (:attr:`safeguard`); the GL path runs Eq. 9 as it is."""
        d, design = self.display, self.design
        channels = d.lattice.channels
        still = ws.still and design.carry is None
        pairs = design.pairs
        summed, in_order = self._pair_aims(target, ws, still)
        columns = summed.shape[1]
        tikhonov = (d.regularization * ws.inverse_weight).astype(d.dtype)
        none = np.zeros(front.shape[1], dtype=d.dtype)
        steps = [(layer, other, grouped, aim_in_order, prior)
                 for (layer, other, grouped, prior), aim_in_order in zip(((front, back, pairs.by_front, prior_front),
                                                                          (back, front, pairs.by_back, prior_back)),
                                                                         in_order, strict=True)]
        if d.kernels == "gl":
            if columns not in self._compute:
                from hwdisplay.displays.gl_kernels import ComputeUpdate

                self._compute[columns] = ComputeUpdate(d.rank, channels, columns)
            self._compute[columns].run(front, back, [(g.start, g.theirs, aim, g.weight) for _, _, g, aim, _ in steps],
                                       ws.mixing, ws.inverse_weight, d.regularization, iterations)
            return

        safeguard = self.relaxation != 1.0 and still and prior_front is None
        objective = KernelObjective(pairs.by_front, in_order[0], d.rank * d.regularization) if safeguard else None
        unmeasured = np.zeros(0)

        def update(relaxation: float, before: tuple | None = None, measure: bool = False) -> float | None:
            """One update of Eq. 9, each layer's factor to the power ``relaxation`` (in the kernel); with
            ``measure``, the objective of the layers ``before`` it (the front step measures it on its way)."""
            power = np.array([relaxation], dtype=d.dtype)
            for layer, other, grouped, aim_in_order, prior in steps:
                mu = none if prior is None else self._prior_weight(other, ws).astype(d.dtype)
                if self.smoothness is not None:  # hwdisplay.priors: joined to the proximal prior
                    mu, prior = self.smoothness.join(self, layer, other, grouped is pairs.by_front, ws.prior_scale,
                                                     mu, prior)
                partial = objective.partial if measure and grouped is pairs.by_front else unmeasured
                fused.dual_layer_step(layer, other, grouped.start, grouped.theirs, aim_in_order, grouped.weight,
                                      ws.mixing, channels, still, tikhonov, mu, layer if prior is None else prior,
                                      power, partial)
            return objective.total(*before) if measure else None

        if not safeguard:
            for _ in range(iterations):
                update(1.0)
        else:
            self.rejected += self.safeguard(update, objective, front, back, iterations, self.relaxation)

    def _pair_aims(self, target: np.ndarray, ws: _Workspace, still: bool) -> tuple[np.ndarray, list[np.ndarray]]:
        """What each subframe aims at (``target``, or each subframe's target of :meth:`_Workspace.target`)
        summed per ray pair with the rays' weights, ``(pairs, columns)``, and the same in the front and the back
        layer's pair order: loop-invariant, so made once per sample set, target and time weights and kept for
        the solve's later runs (``full`` runs many on one sample set)."""
        d, design = self.display, self.design
        key = (still, ws.to_subframes.tobytes())
        cached = self._aims
        if cached is None or cached[0] is not design or cached[1] is not self.target or cached[2] != key:
            aim = target if still else ws.target(target, design.carry,
                                                 np.empty((target.shape[0], ws.mixing.shape[0] * d.lattice.channels),
                                                          dtype=d.dtype))
            summed = _pair_targets(design.pairs, aim)
            in_order = [summed[g.order] for g in (design.pairs.by_front, design.pairs.by_back)]
            self._aims = design, self.target, key, summed, in_order
        return self._aims[3], self._aims[4]

    def set_samples(self, index: np.ndarray, target: np.ndarray | None,
                    weights: np.ndarray | None = None) -> MultiplicativeUpdates:
        """:meth:`Solver.set_samples`, and the last sample set's pair targets (:meth:`_pair_aims`) let go."""
        self._aims = None
        return super().set_samples(index, target, weights)

    def gl_problem(self, target: np.ndarray) -> tuple[list, np.ndarray, np.ndarray, int]:
        """What :class:`~hwdisplay.displays.gl_kernels.ComputeUpdate` solves for the design and ``target``
        ``(rays, channels)`` (a still frame: no temporal rows, carry or prior): per layer step ``(start, theirs,
        target, weight)`` in its pair order, the mixing, the inverse weights and the target's width."""
        d, pairs = self.display, self.design.pairs
        ws = _Workspace(0, d.time_weights, d.row_weights, d.lattice.channels, d.dtype)
        if pairs is None or not ws.still or self.design.carry is not None or d.prior is not None:
            raise InputError("the GL problem is a still frame's on kernels gl", field="kernels")
        summed = _pair_targets(pairs, np.asarray(target, dtype=d.dtype))
        steps = [(g.start, g.theirs, summed[g.order], g.weight) for g in (pairs.by_front, pairs.by_back)]
        return steps, ws.mixing, ws.inverse_weight, summed.shape[1]

    def _step(self, layer: np.ndarray, other: np.ndarray, target: np.ndarray, ws: _Workspace, front_layer: bool,
              prior: np.ndarray | None = None) -> np.ndarray:
        """One multiplicative update of one layer (first or second line of Eq. 9), chunk by chunk, composed
        from the gathers ``A`` of the design (``Aᵀ`` their scatters); with a ``prior`` (its touched pixels), the
        proximal term of ``set_prior`` joins both sides. The arithmetic is float64 (the gathers, the products,
        the sums over rays and subframes, the ratio) whatever the layers' dtype, as the kernel's sums and ratio
        are, and only the returned layer is rounded to that dtype: the reference the float32 kernels are held
        to (the weights of the workspace ``ws`` are in the layers' dtype, the kernel's values of them)."""
        d, design = self.display, self.design
        numerator = np.zeros(layer.shape)
        denominator = np.zeros(layer.shape)
        offset = 0
        for chunk in design.chunks:
            mine, theirs = (chunk.front, chunk.back) if front_layer else (chunk.back, chunk.front)
            n = mine.out_shape[0]
            seen = theirs.forward(other)  # A G: the other layer's pixel of each ray
            estimate = (mine.forward(layer) * seen) @ ws.subframe_mean  # f of Eq. 8 (Σ_i W_im P_i), per subframe
            aim = ws.target(target[offset : offset + n],
                            None if design.carry is None else design.carry[offset : offset + n], out=ws.estimate[:n])
            above, below = aim * seen, estimate * seen
            if chunk.weight is not None:  # the mask W of Eq. 9
                above *= chunk.weight[:, None]
                below *= chunk.weight[:, None]
            numerator += mine.adjoint(above)
            denominator += mine.adjoint(below)
            offset += n
        denominator += d.regularization * layer * ws.inverse_weight
        mu = None if prior is None else self._prior_weight(other, ws)
        if self.smoothness is not None:  # hwdisplay.priors: joined to the proximal prior
            mu, prior = self.smoothness.join(self, layer, other, front_layer, ws.prior_scale, mu, prior)
        if prior is not None:
            numerator += mu * prior
            denominator += mu * layer
        ratio = multiplicative_ratio(numerator, denominator)
        return np.clip(layer * ratio, 0.0, 1.0, out=ratio).astype(layer.dtype, copy=False)

    def _prior_weight(self, other: np.ndarray, ws: _Workspace) -> np.ndarray:
        """The proximal prior's weight ``μ`` per subframe and channel for the layer stepped against ``other``:
        ``set_prior``'s strength times the mean of ``G²`` and the rays' relative weight."""
        return self.display.prior[2] * np.mean(other * other, axis=0) * ws.prior_scale

    def objective(self) -> float:
        """Sampled objective of Eq. 5 in float64: ``Σ_S w Σ_i r_i ‖l - P_i‖² + λ M (‖F_S‖² + ‖G_S‖²)`` (one
        time, ``P = f``, for a still frame; ``w`` the rays' weights, 1 unless the design has others)."""
        d, design = self.display, self.design
        front = d.front[design.front].astype(np.float64)
        back = d.back[design.back].astype(np.float64)
        data, offset = 0.0, 0
        for chunk in design.chunks:
            n = chunk.front_of_ray.size
            carry = None if design.carry is None else design.carry[offset : offset + n].astype(np.float64)
            aim = np.asarray(self.target[offset : offset + n], dtype=np.float64)
            weight = np.ones(n) if chunk.weight is None else chunk.weight.astype(np.float64)
            if design.pairs is not None and d.fused_cpu:
                data += fused.dual_layer_data(front, back, chunk.front_of_ray, chunk.back_of_ray, aim,
                                              np.zeros((0, 1, 1)) if carry is None else carry, d.time_weights,
                                              d.row_weights, weight)
            else:
                seen_front = operators.gather(chunk.front_of_ray, front.shape[0], front.shape[1:]).forward(front)
                seen_back = operators.gather(chunk.back_of_ray, back.shape[0], back.shape[1:]).forward(back)
                estimate = np.einsum("nmc,nmc,im->nic", seen_front, seen_back, d.time_weights)
                if carry is not None:
                    estimate += carry
                diff = aim[:, None] - estimate
                data += float(np.einsum("nic,nic,i,n->", diff, diff, d.row_weights, weight))
            offset += n
        return data + d.rank * d.regularization * float(np.sum(front**2) + np.sum(back**2))


def _pair_targets(pairs: RayPairs, aim: np.ndarray) -> np.ndarray:
    """Each pair's target summed over its rays with their weights, ``(pairs, columns)``."""
    weighted = aim if pairs.ray_weight is None else aim * pairs.ray_weight[:, None]
    return operators.gather(pairs.of_ray, pairs.by_front.weight.size, (aim.shape[1],)).adjoint(weighted)


def _pairs(of_ray_f: np.ndarray, of_ray_b: np.ndarray, front: int, back: int, weights: np.ndarray | None) -> RayPairs:
    """The rays' distinct (front, back) touched-pixel pairs, grouped by each layer (:class:`RayPairs`)."""
    pairs, of_ray = np.unique(of_ray_f * back + of_ray_b, return_inverse=True)
    of_ray = of_ray.ravel().astype(np.intp)
    weight = np.bincount(of_ray, weights=weights, minlength=pairs.size).astype(np.float64)
    groups = []
    for mine, theirs, pixels in ((pairs // back, pairs % back, front), (pairs % back, pairs // back, back)):
        order, start = fused.group_rays(mine, pixels)
        groups.append(PairGroups(order, start, theirs[order].astype(np.int32), weight[order]))
    return RayPairs(of_ray, weights, *groups)


class _Workspace:
    """The update's weights, and a preallocated per-chunk float64 buffer of each subframe's target for the numpy
    reference (``rays`` 0 on the numba path, which needs none).

    With ``W`` the ``(T, M)`` time weights (``1/M`` for a still frame) and ``r`` the row weights, the update
    of subframe m compares ``Σ_i r_i W_im a_i`` with ``Σ_i r_i W_im (W I)_i``, where ``a_i = l - C_i``;
    both are scaled by M so that a still frame gives exactly Eq. 9: the mean ``f`` against the target.
    """

    def __init__(self, rays: int, weights: np.ndarray, rows: np.ndarray, channels: int, dtype: np.dtype) -> None:
        rank = weights.shape[1]
        self.estimate = np.empty((rays, rank * channels))  # float64: the reference's arithmetic (_step)
        #: ``(M, M)``: ``M Σ_i r_i W_im W_im'`` (all ``1/M`` for a still frame).
        self.mixing = (rank * weights.T @ (rows[:, None] * weights)).astype(dtype)
        #: ``(k, k)``: :attr:`mixing` per channel (the mean over subframes, repeated, for a still frame).
        self.subframe_mean = np.kron(self.mixing, np.eye(channels, dtype=dtype))
        #: ``(T, M)``: ``M r_i W_im``, what maps the targets at T times to each subframe's target.
        self.to_subframes = (rank * rows[:, None] * weights).astype(dtype)
        #: ``(channels, k)``: repeats a colour for every subframe (a still frame's ``M W`` is all ones).
        self.repeat = np.kron(np.ones((1, rank)), np.eye(channels)).astype(dtype)
        self.still = weights.shape[0] == 1 and np.allclose(weights, 1.0 / rank) and np.allclose(rows, 1.0)
        #: A ray's weight in the data term relative to a still frame's (for the prior's strength in rays).
        self.prior_scale = np.repeat(rank * rank * (rows @ (weights * weights)), channels).astype(dtype)
        #: Scales the Tikhonov term of subframe m (M for a still frame): ``M² Σ_i r_i W_im``.
        self.inverse_weight = np.repeat(rank * rank * (rows @ weights), channels).astype(dtype)

    def target(self, target: np.ndarray, carry: np.ndarray | None, out: np.ndarray) -> np.ndarray:
        """Each subframe's target for a chunk of rays, ``(n, k)``: ``M Σ_i W_im (l - C_i)``, at least 0."""
        if self.still and carry is None:
            return np.matmul(target, self.repeat, out=out)
        a = target[:, None, :] if carry is None else target[:, None, :] - carry
        np.maximum(np.einsum("nic,im->nmc", a, self.to_subframes).reshape(out.shape), 0.0, out=out)
        return out
