"""A toy display, added the way every display is: this one module and one registry entry (:data:`ENTRY`).

One attenuating layer at the display plane (disparity 0), one subframe: a ray through target pixel ``(y, x)``
of any view is the layer's transmittance there, ``f_ξ = A ξ`` with ``A`` the gather of
:func:`hwdisplay.operators.gather` (the N = 1, M = 1 case of Eq. 6 and 8). Its solver is the multiplicative
update of least squares, ``ξ ← clip(ξ · Aᵀa / AᵀAξ, 0, 1)`` (the one-layer case of Eq. 9). It reuses the
stacked layers' record check and virtual observer (``shaders/observer.frag`` with one layer).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hwdisplay import operators
from hwdisplay.displays.base import DisplayModel
from hwdisplay.displays.layers import LayerStack
from hwdisplay.io.schema import layer_geometry
from hwdisplay.registry import DisplayEntry, DisplayOptions, option
from hwdisplay.solvers.base import Solver
from hwdisplay.solvers.multiplicative import multiplicative_ratio

NAME = "toy-layer"


class ToyUpdates(Solver):
    """Multiplicative updates of the one layer on a sample set (the design: each ray's layer pixel)."""

    def prepare(self, index: np.ndarray, weights: np.ndarray | None) -> operators.LinearOperator:
        return self.display.gather(index)

    def run(self, iterations: int) -> None:
        display, gather = self.display, self.design
        numerator = gather.adjoint(np.asarray(self.target, dtype=np.float64))
        for _ in range(iterations):
            denominator = gather.adjoint(gather.forward(display.layer))
            display.layer = np.clip(display.layer * multiplicative_ratio(numerator, denominator), 0.0, 1.0)

    def objective(self) -> float:
        diff = self.design.forward(self.display.layer) - self.target
        return float(np.sum(diff * diff))


class ToyDisplay(DisplayModel):
    """One attenuating layer at disparity 0 over ``lattice``, starting at transmittance ``start``."""

    name = NAME
    solver = ToyUpdates

    def __init__(self, lattice, start: float = 0.5) -> None:
        super().__init__(lattice)
        self.stack = LayerStack(lattice, (0.0,))
        self.layer = np.full((self.stack.pixels, lattice.channels), float(start))

    def gather(self, index: np.ndarray) -> operators.LinearOperator:
        """``A``: the layer's pixels onto the rays ``index``."""
        return operators.gather(self.stack.crossings(index)[0], self.stack.pixels, (self.lattice.channels,))

    def forward(self, index: np.ndarray) -> np.ndarray:
        return self.gather(index).forward(self.layer)

    def linearize(self, index: np.ndarray) -> operators.LinearOperator:
        return self.gather(index)  # f_ξ is linear in ξ

    def config(self) -> dict[str, object]:
        return {"rank": 1, **self.stack.config()}

    def parameters(self) -> dict[str, np.ndarray]:
        return {"front": self.layer.reshape(1, *self.stack.shape, self.lattice.channels)}


@dataclass
class ToyOptions(DisplayOptions):
    """The toy's one option."""

    toy_start: float = option(0.5, "the toy layer's transmittance before the solve (default 0.5)", metavar="T")

    def make(self, scene, seed: int = 0) -> ToyDisplay:
        return ToyDisplay(scene.lattice, self.toy_start)


def toy_for_scene(scene, **options) -> ToyDisplay:
    return ToyDisplay(scene.lattice, **options)


def toy_geometry(config: dict, lattice, path) -> dict:
    return layer_geometry(config, lattice, path, 1)


def toy_layer_names(config: dict) -> list[str]:
    return ["front"]


#: The toy's registry entry (:func:`hwdisplay.registry.register` adds it).
ENTRY = DisplayEntry(NAME, ToyDisplay, ToyOptions, summary="one layer, a toy", title="display (toy, one layer)",
                     construct=toy_for_scene, geometry=toy_geometry, rank=1, layer_names=toy_layer_names,
                     observer="hwdisplay.drivers.observer:stack_observer", shader="observer.frag")
