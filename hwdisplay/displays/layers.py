"""The geometry of stacked layers over a target light field (Eq. 6, 8): where a ray crosses each layer.

A ray at view offset ν through target pixel ``(y, x)`` crosses the layer of disparity ``d`` at
``(y + d ν_y, x + d ν_x)`` target pixels. Layers extend beyond the target's view by a margin of
``max_n |d_n| · max |ν|`` target pixels on each side, so that every ray of every view crosses every layer;
``layer_scale`` layer pixels span one target pixel, and a crossing point is rounded to the nearest layer
pixel (half to even, as ``roundEven`` in ``shaders/observer.frag``).
"""

from __future__ import annotations

import numpy as np

from hwdisplay.errors import InputError
from hwdisplay.rays import RayLattice

#: The most pixels a layer may have (a 16k × 8k panel): larger means depths given in the wrong unit.
MAX_LAYER_PIXELS = 1 << 27


class LayerStack:
    """Layers at disparities ``depths`` (front first) over ``lattice``, each ``layer_shape`` pixels.

    Parameters
    ----------
    lattice
        The target's ray lattice.
    depths
        ``d_n`` per layer, in target pixels per view step.
    layer_scale
        Layer pixels per target pixel.
    """

    def __init__(self, lattice: RayLattice, depths: tuple[float, ...], layer_scale: float = 1.0) -> None:
        depths = tuple(float(d) for d in depths)
        if not depths or not np.all(np.isfinite(depths)):
            raise InputError(f"layer_depths must be finite numbers, got {depths}", field="layer_depths")
        if not 0 < layer_scale <= 16:
            raise InputError(f"layer_scale must be in (0, 16], got {layer_scale}", field="layer_scale")
        self.lattice, self.depths, self.layer_scale = lattice, depths, float(layer_scale)
        reach = max(abs(d) for d in depths)
        # in floats first: a depth such as 1e308 gives an infinite margin, refused before any int is made of it
        with np.errstate(over="ignore", invalid="ignore"):
            margin = (np.ceil(reach * ((lattice.views_y - 1) / 2)), np.ceil(reach * ((lattice.views_x - 1) / 2)))
            shape = (max(1.0, np.ceil((lattice.height + 2 * margin[0]) * self.layer_scale)),
                     max(1.0, np.ceil((lattice.width + 2 * margin[1]) * self.layer_scale)))
            pixels = shape[0] * shape[1]
        if not pixels <= MAX_LAYER_PIXELS:
            raise InputError(f"layer_depths {','.join(f'{d:g}' for d in depths)} with layer_scale {layer_scale:g} "
                             f"make each layer {shape[0]:.4g} x {shape[1]:.4g} pixels (a margin of "
                             f"{max(margin):.4g} target pixels), more than {MAX_LAYER_PIXELS}; depths are disparities "
                             "in target pixels per view step", field=("layer_depths", "layer_scale"))
        #: Target pixels of margin beyond the view, ``(y, x)``, so every ray crosses every layer.
        self.margin = (int(margin[0]), int(margin[1]))
        #: ``(height, width)`` of each layer in layer pixels.
        self.shape = (int(shape[0]), int(shape[1]))

    @property
    def pixels(self) -> int:
        """Pixels per layer."""
        return self.shape[0] * self.shape[1]

    def crossings(self, index: np.ndarray) -> list[np.ndarray]:
        """Flat layer pixel crossed by each ray, one array per layer (Eq. 6, 8: ``x + d_n ν``)."""
        lat = self.lattice
        _, vy, vx, y, x = lat.coords(index)
        nu_y, nu_x = lat.view_offsets(vy, vx)
        hl, wl = self.shape
        my, mx = self.margin
        out = []
        for depth in self.depths:
            col = np.clip(np.rint((x + mx + depth * nu_x + 0.5) * self.layer_scale - 0.5), 0, wl - 1).astype(np.int64)
            row = np.clip(np.rint((y + my + depth * nu_y + 0.5) * self.layer_scale - 0.5), 0, hl - 1).astype(np.int64)
            out.append(row * wl + col)
        return out

    def config(self) -> dict[str, object]:
        """The geometry for ``result.json`` (what the observer and the player read)."""
        return {"layer_depths": list(self.depths), "layer_shape": list(self.shape), "layer_scale": self.layer_scale,
                "margin": list(self.margin)}
