"""The display-model protocol: parameters ξ, their bounds, image formation f_ξ, penalty ρ, and a default solver.

A display is what Eq. 1–2 need and no more:

- its parameters ξ (:meth:`DisplayModel.parameters`, arrays in the display's own layout, each within
  :attr:`DisplayModel.bounds`; the constraints ``c(ξ) = 0`` of Eq. 2 are kept by construction);
- its image formation ``f_ξ`` (:meth:`DisplayModel.forward`, a function of ξ alone), composed from the
  operators of :mod:`hwdisplay.operators` (gather/scatter of layer pixels onto rays, backlight blur, temporal
  filter), and its Jacobian at ξ with the adjoint (:meth:`DisplayModel.linearize`);
- ξ as the one array the Jacobian takes, to read and to set, where a caller updates ξ by the adjoint itself
  (camera-in-the-loop refinement, :mod:`hwdisplay.refine`): :meth:`DisplayModel.jacobian_state`;
- its penalty ρ (:meth:`DisplayModel.penalty`) and the error its PSNR is measured in;
- the solver it uses by default: the class attribute :attr:`DisplayModel.solver`, a
  :class:`hwdisplay.solvers.base.Solver` subclass, made over the display by
  :meth:`DisplayModel.default_solver`. Everything the synthesis loop does on a sample set (the design of
  Algorithm 2 line 6, the update of line 8, the sampled objective, a pre-pass over the whole target, whole
  groups of rays, per-ray weights) is the solver's (:mod:`hwdisplay.solvers`).
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Callable
from typing import ClassVar

import numpy as np

from hwdisplay.metrics import squared_difference
from hwdisplay.operators import LinearOperator
from hwdisplay.rays import RayLattice
from hwdisplay.solvers.base import Solver


class DisplayModel(ABC):
    """A compressive display: parameters ξ and the image formation ``f_ξ`` of Eq. 1.

    Attributes
    ----------
    lattice : RayLattice
        The target's ray lattice.
    name : str
        The display family, as given on the command line.
    reach : float
        The largest radiance the display emits; the synthesis scales the target into ``[0, reach]``.
    bounds : tuple of float
        ``(low, high)``: every array of :meth:`parameters` lies within them (``[0, 1]``: transmittances).
    solver : type of Solver
        The solver the display uses by default (:meth:`default_solver`).
    """

    name: str = ""
    reach: float = 1.0
    bounds: tuple[float, float] = (0.0, 1.0)
    solver: ClassVar[type[Solver]]

    def __init__(self, lattice: RayLattice) -> None:
        self.lattice = lattice

    @abstractmethod
    def forward(self, index: np.ndarray) -> np.ndarray:
        """Emitted radiance ``f_ξ`` of rays, shape ``(n, channels)`` (Eq. 1)."""

    @abstractmethod
    def linearize(self, index: np.ndarray) -> LinearOperator:
        """The Jacobian ``J`` of :meth:`forward` for the rays ``index`` at the current ξ (of the linearised
        model where the model is multiplicative), an :class:`~hwdisplay.operators.LinearOperator` with
        ``J.forward(δξ)`` and ``J.adjoint(δℓ)`` (the contract of ``tests/test_operators.py``)."""

    def target_scale(self, peak: float) -> float:
        """The factor that takes the target into ``[0, reach]`` given its largest radiance ``peak``."""
        return min(1.0, self.reach / peak) if peak > 0 else 1.0

    def squared_error(self, emitted: np.ndarray, target: np.ndarray) -> np.ndarray:
        """Squared error in the domain ``psnr_db`` is measured in (linear radiance), per ray and channel."""
        return squared_difference(emitted, target)

    @property
    def psnr_peak(self) -> float:
        """The peak value of the PSNR: the display's reach."""
        return self.reach

    def penalty(self, target: np.ndarray, emitted: np.ndarray) -> np.ndarray:
        """Penalty ρ per ray, summed over channels: the squared error ``(l - f_ξ)²`` (Eq. 2)."""
        diff = np.asarray(target, dtype=np.float64) - emitted
        return np.einsum("ij,ij->i", diff, diff)

    def jacobian_state(self) -> tuple[Callable[[], np.ndarray], Callable[[np.ndarray], None],
                                      tuple[float, float]] | None:
        """ξ in the layout :meth:`linearize`'s operator takes: ``(get, put, bounds)``, ``get()`` a float64 copy,
        ``put(x)`` setting ξ from one, ``bounds`` the interval each element keeps; ``None`` (the default) where
        the display does not expose ξ as one array (:mod:`hwdisplay.refine` refuses its results)."""
        return None

    def default_solver(self) -> Solver:
        """A new :attr:`solver` over this display (without a sample set yet: ``set_samples``)."""
        return self.solver(self)

    def initial_samples(self) -> np.ndarray:
        """Rays the display knows matter before any residual exists (rendered and solved on in the first
        iteration of Algorithm 2, and counted like every other sample); none by default."""
        return np.zeros(0, dtype=np.int64)

    def coverage_rays(self, keys: np.ndarray, least: int, rng: np.random.Generator,
                      exclude: Callable[[np.ndarray], np.ndarray] | None = None) -> np.ndarray:
        """Rays not in the sample set ``keys`` (sorted) nor ``exclude``-d for the display's sparsely reached
        parameters that fewer than ``least`` sampled rays cross (and some ray of the lattice does): one new ray
        through each such parameter per call, so repeated calls bring each up to ``least``, drawn with ``rng``
        (the sampled design of Eq. 5 pins a parameter down only through the samples that reach it). None by
        default; a display with a layer ``stack`` (dual-layer, multilayer) takes its
        :meth:`hwdisplay.displays.layers.LayerStack.coverage_rays` (every sparsely reached layer pixel: reach below
        :data:`~hwdisplay.displays.layers.SPARSE_REACH` x the layer's median)."""
        stack = getattr(self, "stack", None)
        return np.zeros(0, dtype=np.int64) if stack is None else stack.coverage_rays(keys, least, rng, exclude)

    @abstractmethod
    def config(self) -> dict[str, object]:
        """The display's configuration (JSON-ready), recorded in ``result.json``."""

    def evaluation(self, target) -> dict[str, float]:
        """Display-specific measures against the whole target ``target(ray indices) -> radiance`` (in the
        display's units), for ``result.json`` when a run is evaluated; none by default."""
        return {}

    @abstractmethod
    def parameters(self) -> dict[str, np.ndarray]:
        """The display parameters ξ, by name, as float arrays in the display's own layout."""
