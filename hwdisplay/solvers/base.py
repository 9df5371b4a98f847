"""The solver protocol: the small problem of Eq. 5 on a sample set, improved one :meth:`Solver.step` at a time.

A solver is made over one display (``display.default_solver()``, the class the display names in its
``solver`` attribute) and owns what the synthesis loop needs beyond the image formation: the pre-pass over
the whole target, the groups of rays the display's parameters are pinned down by, the design of a sample set
(Algorithm 2, line 6: the geometry of those rays on the display and the parameters they touch, made by
:meth:`Solver.set_samples`), the iterations on it (line 8: :meth:`Solver.step`, one iteration, as scico's
``Optimizer.step``; :meth:`Solver.run`, several, which a fused path may execute in one pass) and the sampled
objective (:meth:`Solver.objective`). The display keeps ξ; the solver reads and writes it in place.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Callable, Iterable
from typing import Any, ClassVar

import numpy as np

from hwdisplay.errors import InputError


def check_weights(weights: np.ndarray | None, rays: int) -> np.ndarray | None:
    """Per-ray weights of a sample set as float64, checked: one per ray, finite and ≥ 0."""
    if weights is None:
        return None
    weights = np.asarray(weights, dtype=np.float64)
    if weights.shape != (rays,) or not np.all(np.isfinite(weights)) or np.any(weights < 0):
        raise InputError(f"sample weights must be {rays} finite numbers >= 0, got shape {weights.shape}")
    return weights


class Solver(ABC):
    """A solver of Eq. 5 for ``display`` on a sample set.

    Parameters
    ----------
    display
        The display whose parameters ξ the solver improves in place.

    Attributes
    ----------
    weighted : bool
        Whether :meth:`set_samples` takes per-ray weights (the values of the mask ``W`` of Eq. 9).
    records_rejected : bool
        The default of ``SynthesisOptions.record_rejected``: whether the adaptive sampler solves on every
        rendered ray (``True``) or on accepted chain moves only (Algorithm 3, line 10).
    design
        What :meth:`step` needs about the sample set (``None`` until :meth:`set_samples`).
    target : numpy.ndarray or None
        The sample set's target radiance, ``(rays, channels)``.
    """

    weighted: ClassVar[bool] = False
    records_rejected: ClassVar[bool] = True

    def __init__(self, display) -> None:
        self.display = display
        self.design: Any = None
        self.target: np.ndarray | None = None

    def prepass(self, chunks: Iterable[np.ndarray], target: Callable[[np.ndarray], np.ndarray]) -> int:
        """Set parameters that a pass over the whole target determines outright, before any sampling (e.g.
        pixel sharing's low-resolution image, Sec. 5.5); ``target`` gives the radiance of each chunk of
        rays. Returns the number of rays read (0: no pre-pass, the default)."""
        return 0

    def total_error(self, index: np.ndarray, target: np.ndarray) -> float | None:
        """The squared error summed over every ray of the whole target (and its channels) at the current ξ,
        from what :meth:`prepass` kept and the sample set ``index`` with its radiance ``target`` (the rays
        whose output the solve changed): an exact PSNR without reading the target again. ``None`` (the
        default) where the solver cannot tell."""
        return None

    def companions(self, index: np.ndarray) -> np.ndarray | None:
        """For a display whose parameters only whole groups of rays pin down: the groups of the rays
        ``index``, all rendered and solved on together (validation rays in them too). ``None`` (the
        default): each ray stands alone, and the validation rays stay out of the solve."""
        return None

    def set_samples(self, index: np.ndarray, target: np.ndarray | None,
                    weights: np.ndarray | None = None) -> Solver:
        """Solve from now on the sample set ``index`` with target radiance ``target`` ``(rays, channels)``,
        each ray counted with its weight in ``weights`` where the solver is :attr:`weighted` (``None``: each
        once). Returns the solver itself (``display.default_solver().set_samples(…).run(n)``)."""
        if weights is not None and not self.weighted:
            raise InputError(f"the {self.display.name} display does not weight its samples; sampler stratified "
                             "needs a weighted display (dual-layer, multilayer)", field="sampler")
        index = np.asarray(index)
        self.design = self.prepare(index, check_weights(weights, index.size))
        self.target = target
        return self

    @abstractmethod
    def prepare(self, index: np.ndarray, weights: np.ndarray | None) -> Any:
        """The design of the sample set ``index`` (checked weights, or ``None``)."""

    @abstractmethod
    def run(self, iterations: int) -> None:
        """``iterations`` iterations on the sample set (Eq. 5; Algorithm 2, line 8)."""

    def step(self) -> None:
        """One iteration on the sample set."""
        self.run(1)

    @abstractmethod
    def objective(self) -> float:
        """The sampled objective of Eq. 5, data term plus regulariser Γ(ξ), at the current ξ."""
