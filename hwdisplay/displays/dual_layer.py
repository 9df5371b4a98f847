"""Low-rank dual-layer light-field display (Sec. 5.2, Eq. 8–9).

Two attenuating layers, front (``F``) and back (``G``), at disparities ``d_1`` and ``d_2`` show ``M``
time-multiplexed subframes that the eye averages. A ray ``(x, ν)`` crosses the front layer at
``x + d_1 ν`` and the back layer at ``x + d_2 ν`` (in target pixels), and is seen with radiance

    f(x, ν) = 1/M Σ_m F_m(x + d_1 ν) · G_m(x + d_2 ν)                                           (Eq. 8)

per colour channel. ξ = (F, G) with transmittances in ``[0, 1]``, so the display reaches radiance 1.

Layer geometry (margin, scale, rounding): :mod:`hwdisplay.displays.layers`.

The layers are stored pixel-major, ``(pixels, M, channels)``, so that the rows a batch of rays reads
are contiguous; :meth:`DualLayerDisplay.layers` gives them as images ``(M, height, width, channels)``.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from hwdisplay import operators
from hwdisplay.displays import kernels as fused
from hwdisplay.displays.base import DisplayModel
from hwdisplay.displays.layers import LayerStack
from hwdisplay.errors import InputError
from hwdisplay.footprint import layer_bytes
from hwdisplay.memory import check_allocation
from hwdisplay.rays import RayLattice
from hwdisplay.solvers.multiplicative import MultiplicativeUpdates


class DualLayerDisplay(DisplayModel):
    """A dual-layer low-rank display solved with weighted multiplicative updates (Eq. 9,
    :class:`~hwdisplay.solvers.multiplicative.MultiplicativeUpdates`).

    Parameters
    ----------
    lattice
        The target's ray lattice (one frame).
    rank
        ``M``, the number of time-multiplexed subframes.
    depths
        ``(d_1, d_2)``: disparities of the front and back layer, in target pixels per view step.
    layer_scale
        Layer pixels per target pixel (the layers' resolution relative to the target's).
    regularization
        λ of the Tikhonov regulariser ``Γ = λ M (‖F_S‖² + ‖G_S‖²)`` on the layer pixels the sample set
        touches (see :meth:`~hwdisplay.solvers.multiplicative.MultiplicativeUpdates.objective`).
    dtype
        Floating type of the layers and of the arithmetic (float32 or float64).
    seed
        Seed of the random initial layers (Sec. 5.2: "initializing all pixel states with random values";
        here 0.5 plus N(0, 0.01) noise).
    kernels
        The solver path (:data:`~hwdisplay.displays.kernels.KERNELS`): ``numpy``, the reference, ``numba``,
        the fused kernels, or ``gl``, the update as a GLSL compute shader (:mod:`~hwdisplay.displays.gl_kernels`;
        float32, no prior; the forward model and objective then run on numba where it is installed);
        ``None``: numba where it is installed.
    """

    name = "dual-layer"
    solver = MultiplicativeUpdates

    def __init__(
        self,
        lattice: RayLattice,
        rank: int = 3,
        depths: tuple[float, float] = (0.5, -0.5),
        layer_scale: float = 1.0,
        regularization: float = 1e-4,
        dtype: type = np.float32,
        seed: int = 0,
        kernels: str | None = None,
    ) -> None:
        super().__init__(lattice)
        if lattice.frames != 1:
            raise InputError(f"dual-layer synthesis takes one frame, the target has {lattice.frames}")
        if not 1 <= int(rank) <= 64:
            raise InputError(f"rank must be between 1 and 64, got {rank}", field="rank")
        if len(depths) != 2:
            raise InputError(f"layer_depths must be two numbers for the dual-layer display, got {depths}",
                             field="layer_depths")
        if regularization < 0 or not np.isfinite(regularization):
            raise InputError(f"regularization must be finite and >= 0, got {regularization}", field="regularization")
        self.rank = int(rank)
        self.kernels = fused.resolve(kernels, self.name, gl=True)
        if self.kernels == "gl" and np.dtype(dtype) != np.float32:
            raise InputError(f"kernels gl computes in float32, not dtype {np.dtype(dtype).name}",
                             field=("kernels", "dtype"))
        #: Whether the forward model and the objective run on the numba kernels.
        self.fused_cpu = self.kernels == "numba" or (self.kernels == "gl" and fused.numba is not None)
        #: ``W``, ``(T, M)``: the eye sees ``P_i = C_i + Σ_m W_im F_m G_m`` at T times. A still frame has
        #: one time and ``W = 1/M`` (Eq. 8); an animation frame under a temporal filter has its M subframe
        #: times (Eq. 10, :meth:`set_temporal`).
        self.time_weights = np.full((1, self.rank), 1.0 / self.rank)
        #: ``C``: ``ray indices -> (n, T, channels)``, what earlier frames add at each time; ``None``: nothing.
        self.carry: Callable[[np.ndarray], np.ndarray] | None = None
        #: ``r``, ``(T,)``: the weight of each time in the objective.
        self.row_weights = np.ones(1)
        #: A proximal prior ``(F⁰, G⁰, κ)`` (see :meth:`set_prior`), or ``None``.
        self.prior: tuple[np.ndarray, np.ndarray, float] | None = None
        #: The two layers' geometry (:class:`~hwdisplay.displays.layers.LayerStack`).
        self.stack = LayerStack(lattice, depths, layer_scale)
        self.depths, self.layer_scale = self.stack.depths, self.stack.layer_scale
        self.margin, self.layer_shape = self.stack.margin, self.stack.shape
        self.regularization = float(regularization)
        self.dtype = np.dtype(dtype)
        pixels = self.layer_shape[0] * self.layer_shape[1]
        check_allocation(f"a dual-layer display of rank {self.rank}: two layers of {self.layer_shape[1]} x "
                         f"{self.layer_shape[0]} pixels x {lattice.channels} channels",
                         layer_bytes(self.name, pixels, self.rank, lattice.channels, self.dtype.itemsize))
        rng = np.random.default_rng(seed)
        shape = (pixels, self.rank, lattice.channels)
        # half-open layers with a little noise to break the symmetry between subframes: pixels that no
        # sample touches yet show mid grey instead of noise
        self.front = np.clip(0.5 + 0.01 * rng.standard_normal(shape), 0, 1).astype(self.dtype)
        self.back = np.clip(0.5 + 0.01 * rng.standard_normal(shape), 0, 1).astype(self.dtype)

    def set_temporal(self, weights: np.ndarray, carry: Callable[[np.ndarray], np.ndarray],
                     row_weights: np.ndarray | None = None) -> None:
        """Solve an animation frame for what the eye sees at each of its subframe times (Eq. 10).

        Parameters
        ----------
        weights
            ``W``, ``(T, M)``: the weight of this frame's subframe m at time i.
        carry
            ``C``: ray indices -> ``(n, T, channels)``, the earlier frames' contribution at each time.
        row_weights
            ``r``, ``(T,)``: how much each time counts in the objective ``Σ_i r_i ‖l - P_i‖²`` (default 1).
        """
        weights = np.asarray(weights, dtype=np.float64)
        if weights.ndim != 2 or weights.shape[1] != self.rank or np.any(weights < 0) or not weights.any():
            raise InputError(f"temporal weights must be non-negative (T, {self.rank}), got {weights.shape}")
        rows = np.ones(weights.shape[0]) if row_weights is None else np.asarray(row_weights, dtype=np.float64)
        if rows.shape != (weights.shape[0],) or np.any(rows < 0):
            raise InputError(f"row weights must be {weights.shape[0]} non-negative numbers, got {rows}")
        self.time_weights, self.carry, self.row_weights = weights, carry, rows

    def set_prior(self, front: np.ndarray, back: np.ndarray, strength: float) -> None:
        """Start from layers ``(F⁰, G⁰)`` and keep pixels near them until samples say otherwise.

        The regulariser ``Γ`` gains ``μ ‖ξ - ξ⁰‖²`` with ``μ`` worth ``strength`` rays per layer pixel (for each
        subframe, ``κ`` times the mean square of the other layer over the touched pixels), so a pixel that
        a warm-started solve sees through only a few new rays is not bent to fit them alone. For frames of
        an animation, warm-started from the previous frame (the stored layers, pixel-major).
        """
        if not strength >= 0:
            raise InputError(f"prior strength must be >= 0, got {strength}")
        if self.kernels == "gl":
            raise InputError("kernels gl solves without a prior: an animation's warm-started frames need "
                             "kernels numba or numpy", field=("kernels", "kernels"))
        self.front[:], self.back[:] = front, back
        # in the layers' dtype: the kernels compile once per dtype, not per mix of dtypes
        self.prior = (self.front.copy(), self.back.copy(), float(strength))

    @classmethod
    def for_scene(cls, scene, depths: tuple[float, float] | None = None, **kwargs) -> DualLayerDisplay:
        """A display for ``scene``'s lattice with layers at ``depths``, by default at the nearest and
        farthest depth of the scene's content where the scene knows it (else ±0.5 px per view)."""
        return cls(scene.lattice, depths=depths or scene.depth_range() or (0.5, -0.5), **kwargs)

    # -- geometry ---------------------------------------------------------------------------------------
    def layer_pixels(self, index: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Flat front and back layer pixels crossed by rays (Eq. 8: ``x + d_n ν``)."""
        front, back = self.stack.crossings(index)
        return front, back

    # -- image formation --------------------------------------------------------------------------------
    def forward(self, index: np.ndarray) -> np.ndarray:
        """Perceived radiance of rays, Eq. 8 (with a temporal model: the mean of the T rows of Eq. 10
        weighted as in the objective, earlier frames' contribution included), shape ``(n, channels)``."""
        front, back = self.layer_pixels(index)
        rows = self.row_weights / self.row_weights.sum()
        mean = (rows @ self.time_weights).astype(self.dtype)
        if self.fused_cpu:
            out = np.empty((index.size, self.lattice.channels), dtype=self.dtype)
            fused.dual_layer_forward(self.front, self.back, front, back, mean, out)
        else:
            out = np.einsum("nmc,nmc,m->nc", *self._seen(front, back), mean)
        if self.carry is None:
            return out
        return out + np.einsum("nic,i->nc", self.carry(index), rows).astype(self.dtype)

    def linearize(self, index: np.ndarray) -> operators.LinearOperator:
        """The Jacobian of :meth:`forward` (Eq. 8, or Eq. 10's weighted rows) at the current ξ = (F, G), in float64.

        With ``A_F``, ``A_G`` the gathers of the rays' front and back pixels (:func:`hwdisplay.operators.gather`)
        and ``w_m`` the subframe weights of :meth:`forward`: ``δf = Σ_m w_m (A_F δF_m ∘ A_G G_m + A_F F_m ∘ A_G
        δG_m)`` (the carry of earlier frames is constant); ``δξ`` is ``(2, pixels, M, channels)``, front then
        back, in the stored layout; the adjoint scatters ``w_m δℓ ∘ A_G G_m`` and ``w_m δℓ ∘ A_F F_m``.
        """
        trailing = (self.rank, self.lattice.channels)
        front, back = (operators.gather(p, self.stack.pixels, trailing) for p in self.layer_pixels(index))
        rows = self.row_weights / self.row_weights.sum()
        mean = rows @ self.time_weights
        seen_front = front.forward(self.front.astype(np.float64))
        seen_back = back.forward(self.back.astype(np.float64))

        def forward(x: np.ndarray) -> np.ndarray:
            both = front.forward(x[0]) * seen_back + seen_front * back.forward(x[1])
            return np.einsum("nmc,m->nc", both, mean)

        def adjoint(y: np.ndarray) -> np.ndarray:
            spread = y[:, None, :] * mean[:, None]
            return np.stack([front.adjoint(spread * seen_back), back.adjoint(spread * seen_front)])

        return operators.LinearOperator((2, *front.in_shape), (index.size, self.lattice.channels), forward, adjoint,
                                        name="dual-layer Jacobian")

    def _seen(self, front: np.ndarray, back: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``A_F F`` and ``A_G G``: the layers' values at the rays' front and back pixels, each ``(n, M, channels)``
        (the gathers of :func:`hwdisplay.operators.gather`)."""
        trailing = (self.rank, self.lattice.channels)
        return tuple(operators.gather(p, self.stack.pixels, trailing, self.dtype).forward(layer)
                     for p, layer in ((front, self.front), (back, self.back)))

    def subframes(self, index: np.ndarray) -> np.ndarray:
        """Radiance of rays in each subframe, ``F_m · G_m``, shape ``(n, M, channels)``."""
        seen_front, seen_back = self._seen(*self.layer_pixels(index))
        return seen_front * seen_back

    # -- parameters -------------------------------------------------------------------------------------
    def layers(self) -> dict[str, np.ndarray]:
        """Front and back subframes as images, each ``(M, height, width, channels)``."""
        hl, wl = self.layer_shape
        return {
            name: np.moveaxis(layer, 1, 0).reshape(self.rank, hl, wl, -1)
            for name, layer in (("front", self.front), ("back", self.back))
        }

    def parameters(self) -> dict[str, np.ndarray]:
        """ξ: the layer subframes (see :meth:`layers`)."""
        return self.layers()

    def jacobian_state(self) -> tuple[Callable[[], np.ndarray], Callable[[np.ndarray], None], tuple[float, float]]:
        """ξ as :meth:`linearize` takes it: front and back ``(2, pixels, M, channels)`` in ``[0, 1]``."""
        def put(x: np.ndarray) -> None:
            self.front[:], self.back[:] = x[0], x[1]

        return lambda: np.stack([self.front, self.back]).astype(np.float64), put, (0.0, 1.0)

    def config(self) -> dict[str, object]:
        """The display's configuration, for ``result.json``."""
        return {"rank": self.rank, **self.stack.config(), "regularization": self.regularization,
                "dtype": self.dtype.name}
