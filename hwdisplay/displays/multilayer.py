"""Tomographic multilayer light-field display (Sec. 5.1, Eq. 6–7), solved with SART on the sampled rays.

N attenuating layers ``Ξ^(n)`` at disparities ``d_n`` (printed transparencies or LCDs, no time
multiplexing); a ray's transmittance is the product of the layers it crosses (Eq. 6). In the log domain
the problem is linear (Eq. 7): with the attenuation ``a_n = -log Ξ^(n)`` (ξ → ``attenuation``) and the
target ``b = -log l``, ``b ≈ Σ_n a_n(x + d_n ν)``, a tomography problem solved by SART with the
constraints ``0 ≤ a_n ≤ -log t_min``. The paper's modification: projection and back-projection only over
the samples in the set (here grouped into ordered subsets of views). The penalty ρ is the squared log
difference; targets are floored at the minimum transmittance ``t_min`` so the logarithm stays finite.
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
from hwdisplay.solvers.sart import SART


class MultilayerDisplay(DisplayModel):
    """N attenuation layers solved in the log domain with SART (Eq. 7, :class:`~hwdisplay.solvers.sart.SART`).

    Parameters
    ----------
    lattice
        The target's ray lattice (one frame).
    depths
        ``d_n``, front first, in target pixels per view step (N = len(depths), 1…8).
    layer_scale
        Layer pixels per target pixel.
    min_transmittance
        ``t_min``: the darkest a layer gets (and the floor of the target), so ``-log`` stays finite.
    relaxation
        λ of SART, in (0, 2).
    subsets
        SART's ordered subsets: the views are dealt round-robin into this many groups, each projected and
        back-projected in turn (at most the number of views).
    kernels
        The solver path (:data:`~hwdisplay.displays.kernels.KERNELS`): ``numpy``, the reference, or ``numba``,
        the fused kernels; ``None``: numba where it is installed.
    """

    name = "multilayer"
    solver = SART

    def __init__(self, lattice: RayLattice, depths: tuple[float, ...], layer_scale: float = 1.0,
                 min_transmittance: float = 1e-3, relaxation: float = 1.0, subsets: int = 16,
                 kernels: str | None = None) -> None:
        super().__init__(lattice)
        self.kernels = fused.resolve(kernels, self.name)
        if lattice.frames != 1:
            raise InputError(f"multilayer synthesis takes one frame, the target has {lattice.frames}")
        if not 2 <= len(depths) <= 8:
            raise InputError(f"layers must be 2-8, got {len(depths)} layer depths", field="layers")
        if not 0 < min_transmittance < 1:
            raise InputError(f"min_transmittance must be in (0, 1), got {min_transmittance}", field="min_transmittance")
        if not 0 < relaxation < 2:
            raise InputError(f"relaxation must be in (0, 2), got {relaxation}", field="relaxation")
        if subsets < 1:
            raise InputError(f"subsets must be at least 1, got {subsets}", field="subsets")
        self.stack = LayerStack(lattice, depths, layer_scale)
        self.min_transmittance, self.relaxation = float(min_transmittance), float(relaxation)
        self.subsets = min(int(subsets), lattice.views)
        #: ``-log t_min``: the largest attenuation of one layer.
        self.max_attenuation = -np.log(self.min_transmittance)
        check_allocation(f"a multilayer display of {len(depths)} layers of {self.stack.shape[1]} x "
                         f"{self.stack.shape[0]} pixels x {lattice.channels} channels",
                         layer_bytes(self.name, self.stack.pixels, len(depths), lattice.channels, 8))
        #: ``a_n``, ``(N, pixels, channels)``: attenuation per layer pixel, half-open to start (all layers
        #: together transmit 1/2).
        self.attenuation = np.full((len(depths), self.stack.pixels, lattice.channels), np.log(2.0) / len(depths))

    @classmethod
    def for_scene(cls, scene, layers: int = 4, depths: tuple[float, ...] | None = None, **kwargs) -> MultilayerDisplay:
        """A display for ``scene`` with ``layers`` layers spread evenly over its depth range (if known,
        else ±0.5 px per view), or at ``depths``."""
        if depths is None:
            near, far = scene.depth_range() or (0.5, -0.5)
            depths = tuple(np.linspace(near, far, layers))
        return cls(scene.lattice, tuple(depths), **kwargs)

    @property
    def layer_count(self) -> int:
        """N, the number of layers."""
        return len(self.stack.depths)

    # -- image formation ----------------------------------------------------------------------------------
    def _log_attenuation(self, index: np.ndarray) -> np.ndarray:
        """``Σ_n a_n(x + d_n ν)`` per ray and channel (Eq. 7)."""
        total = np.zeros((index.size, self.lattice.channels))
        crossings = self.stack.crossings(index)
        if self.kernels == "numba":
            fused.layer_sum(self.attenuation, np.stack(crossings), total)
            return total
        for layer, pixels in zip(self.attenuation, crossings, strict=True):
            total += operators.gather(pixels, self.stack.pixels, (self.lattice.channels,)).forward(layer)
        return total

    def forward(self, index: np.ndarray) -> np.ndarray:
        """Emitted radiance ``Π_n Ξ^(n)(x + d_n ν)`` of rays (Eq. 6), ``(n, channels)``."""
        return np.exp(-self._log_attenuation(index)).astype(np.float32)

    def linearize(self, index: np.ndarray) -> operators.LinearOperator:
        """The Jacobian of Eq. 6 in the attenuations at the current ξ, in float64: with ``A_n`` the gather of
        the rays' pixels of layer n (:func:`hwdisplay.operators.gather`) and ``f = exp(-Σ_n A_n a_n)``,
        ``δf = -f ∘ Σ_n A_n δa_n`` (Eq. 7's projection, seen through the exponential); ``δξ`` is shaped like
        ``attenuation``, ``(N, pixels, channels)``, and the adjoint back-projects ``-f ∘ δℓ`` onto every layer."""
        channels = (self.lattice.channels,)
        gathers = [operators.gather(p, self.stack.pixels, channels) for p in self.stack.crossings(index)]
        emitted = np.exp(-self._log_attenuation(index))

        def forward(x: np.ndarray) -> np.ndarray:
            return -emitted * sum(a.forward(layer) for a, layer in zip(gathers, x, strict=True))

        def adjoint(y: np.ndarray) -> np.ndarray:
            return np.stack([a.adjoint(-emitted * y) for a in gathers])

        return operators.LinearOperator(self.attenuation.shape, emitted.shape, forward, adjoint,
                                        name="multilayer Jacobian")

    @property
    def bounds(self) -> tuple[float, float]:
        """The layers' transmittances lie in ``[t_min, 1]`` (the attenuations in ``[0, -log t_min]``)."""
        return self.min_transmittance, 1.0

    def log_target(self, target: np.ndarray) -> np.ndarray:
        """``b = -log max(l, t_min)``: the target in the log domain of Eq. 7, floored."""
        return -np.log(np.maximum(np.asarray(target, dtype=np.float64), self.min_transmittance))

    def penalty(self, target: np.ndarray, emitted: np.ndarray) -> np.ndarray:
        """ρ: the squared log difference, summed over channels (Sec. 5.1)."""
        diff = self.log_target(target) - self.log_target(emitted)
        return np.einsum("ij,ij->i", diff, diff)

    def allocation_penalty(self, target: np.ndarray, emitted: np.ndarray) -> np.ndarray:
        """What the stratified sampler allocates rays by (:class:`~hwdisplay.sampling.StratifiedSampler`), per ray
        summed over channels: the squared error in linear radiance (Eq. 2's, the error ``psnr_db`` measures), not
        ρ's log difference, which weights a dark ray's error by ``1 / l²`` and so draws rays to where the PSNR
        gains least. The solve stays in the log domain (Eq. 7), the sampler's weights undo the allocation's bias.
        Measured on the rendered Cornell box of ``benchmarks.real_content`` (9 × 9 views of 128², 4 layers, 15 %,
        seeds 0-2): 36.05 → 36.71 dB, full 36.75."""
        return DisplayModel.penalty(self, target, emitted)

    # -- parameters -------------------------------------------------------------------------------------------
    def layers(self) -> dict[str, np.ndarray]:
        """Each layer's transmittance as an image ``(1, height, width, channels)``, ``layer_0`` in front."""
        h, w = self.stack.shape
        return {f"layer_{n}": np.exp(-self.attenuation[n]).reshape(1, h, w, -1) for n in range(self.layer_count)}

    def parameters(self) -> dict[str, np.ndarray]:
        """ξ: the layers (see :meth:`layers`)."""
        return self.layers()

    def jacobian_state(self) -> tuple[Callable[[], np.ndarray], Callable[[np.ndarray], None], tuple[float, float]]:
        """ξ as :meth:`linearize` takes it: the attenuations ``(N, pixels, channels)`` in ``[0, -log t_min]``."""
        def put(x: np.ndarray) -> None:
            self.attenuation[:] = x

        top = -float(np.log(self.min_transmittance))
        return lambda: np.array(self.attenuation, dtype=np.float64), put, (0.0, top)

    def config(self) -> dict[str, object]:
        """The display's configuration, for ``result.json``."""
        return {"rank": 1, "layers": self.layer_count, **self.stack.config(),
                "min_transmittance": self.min_transmittance, "relaxation": self.relaxation, "subsets": self.subsets}
