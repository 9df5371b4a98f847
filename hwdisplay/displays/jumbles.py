"""The jumbling functions h of optical pixel sharing (Eq. 13), by name: which back-panel pixel each target pixel
sees (the diagrams are in :mod:`hwdisplay.displays.pixel_sharing`).

A module of its own, NumPy alone, so that the command line lists ``--jumble``'s choices without loading the
display and its solver (SciPy, the numba kernels).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np


def _tile(y: np.ndarray, x: np.ndarray, panel_shape: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    """``jumble="tile"``: the back panel repeated side by side."""
    return y % panel_shape[0], x % panel_shape[1]


def _fold(t: np.ndarray, size: int) -> np.ndarray:
    """Position within the tile along one axis, reversed in every odd tile."""
    tile, local = np.divmod(t, size)
    return np.where(tile % 2 == 0, local, size - 1 - local)


def _mirror(y: np.ndarray, x: np.ndarray, panel_shape: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    """``jumble="mirror"``: the back panel repeated, every odd tile (per axis) mirrored."""
    return _fold(y, panel_shape[0]), _fold(x, panel_shape[1])


#: The built-in jumbling functions h (Eq. 13): ``(y, x, panel_shape) -> (back row, back column)``.
JUMBLES: dict[str, Callable[[np.ndarray, np.ndarray, tuple[int, int]], tuple[np.ndarray, np.ndarray]]] = {
    "tile": _tile, "mirror": _mirror}
