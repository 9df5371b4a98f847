"""The geometry of stacked layers over a target light field (Eq. 6, 8): where a ray crosses each layer.

A ray at view offset ν through target pixel ``(y, x)`` crosses the layer of disparity ``d`` at
``(y + d ν_y, x + d ν_x)`` target pixels. Layers extend beyond the target's view by a margin of
``max_n |d_n| · max |ν|`` target pixels on each side, so that every ray of every view crosses every layer;
``layer_scale`` layer pixels span one target pixel, and a crossing point is rounded to the nearest layer
pixel (half to even, as ``roundEven`` in ``shaders/observer.frag``).

The map is inverted per view and axis (:meth:`LayerStack.reach`, :meth:`LayerStack.coverage_rays`): the rays
through a layer pixel, and a sample set's coverage of each pixel, without crossing the whole lattice.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from hwdisplay.displays import kernels as fused
from hwdisplay.errors import InputError
from hwdisplay.rays import RayLattice

#: The most pixels a layer may have (a 16k × 8k panel): larger means depths given in the wrong unit.
MAX_LAYER_PIXELS = 1 << 27
#: :meth:`LayerStack.coverage_rays`: pixel x view entries (or rays enumerated) held at once.
COVERAGE_CHUNK = 1 << 22
#: :meth:`LayerStack.coverage_rays`: uniform draws through a pixel before its rays are enumerated.
COVERAGE_DRAWS = 4
#: :meth:`LayerStack.coverage_rays` gives rays only to the sparsely reached layer pixels: those whose reach (rays of
#: the whole lattice through them, :meth:`LayerStack.reach`) is below this share of the median reach of the layer's
#: reached pixels -- the margins only the outer views reach; the sampler covers the interior as the set grows.
#: Measured on the default no-budget adaptive runs' trajectories (benchmarks.stops cases, seeds 0-2) at a fixed 25 %
#: budget: the same PSNR as covering every pixel (±0.3 29.08/29.02/29.11 against 29.07/28.99/29.11 dB, ±0.8
#: 24.32/24.36/24.39 against 24.34/24.36/24.35, ±1.6 21.02/21.00/21.00 against 21.01/21.01/21.00), and far fewer
#: rays early (every pixel: 1339 rays added to a 500-ray first batch on a 7 x 7-view 32 x 24 lattice), which moved the
#: no-budget runs' stops (replayed: 2 of 21 missing 25 % / 0.5 dB against 6). The cost: at 10 % of the rays of a
#: 9 x 9-view 32 x 24 field (±0.8, seeds 0-2) the sparse pixels' rays gain 0.24-0.42 dB, every pixel's 0.57-0.77.
SPARSE_REACH = 0.5

#: ``(first, count, through)`` of :meth:`LayerStack._spans` along one axis; a pair of them is a layer's rows and
#: columns.
Span = tuple[np.ndarray, np.ndarray, np.ndarray]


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
        """Flat layer pixel crossed by each ray, one array per layer (Eq. 6, 8: ``x + d_n ν``): in one pass over
        the rays (:func:`~hwdisplay.displays.kernels.layer_crossings`) where numba is installed, else in numpy."""
        lat = self.lattice
        if fused.numba is not None:
            index = lat.check(index)  # as np.unravel_index, refusing rays off the lattice; a 0-d index stays 0-d
            out = np.empty((len(self.depths), index.size), dtype=np.int64)
            fused.layer_crossings(index.ravel(), lat.views_y, lat.views_x, lat.height, lat.width,
                                  np.asarray(self.depths, dtype=np.float64), *self.margin, *self.shape,
                                  self.layer_scale, out)
            return list(out.reshape(len(self.depths), *index.shape))
        _, vy, vx, y, x = lat.coords(index)
        nu_y, nu_x = lat.view_offsets(vy, vx)
        hl, wl = self.shape
        my, mx = self.margin
        return [self._layer_line(y, my, depth, nu_y, hl) * wl + self._layer_line(x, mx, depth, nu_x, wl)
                for depth in self.depths]

    def touched(self, index: np.ndarray) -> list[tuple[np.ndarray, np.ndarray]]:
        """The layer pixels the rays ``index`` cross, one ``(touched, of_ray)`` per layer: the distinct flat
        pixels in increasing order and each ray's position among them (``np.unique(crossed,
        return_inverse=True)`` of :meth:`crossings`, by marking the layer's pixels: ``O(rays + pixels)``, no sort;
        5 bytes a layer pixel for the marks and their running count, int32 below ``MAX_LAYER_PIXELS``, against the
        layers' own 4 a pixel and subframe channel)."""
        found = []
        for crossed in self.crossings(index):
            marked = np.zeros(self.pixels, dtype=bool)
            marked[crossed] = True
            position = np.cumsum(marked, dtype=np.int32)
            found.append((np.flatnonzero(marked), position[crossed].astype(np.intp) - 1))
        return found

    def _layer_line(self, pixel: np.ndarray, margin: int, depth: float, nu: np.ndarray, size: int) -> np.ndarray:
        """The layer row (or column) a target row (column) ``pixel`` at view offset ``nu`` crosses: ``x + d ν``
        in layer pixels, rounded half to even, clipped to the layer (Eq. 6, 8)."""
        return np.clip(np.rint((pixel + margin + depth * nu + 0.5) * self.layer_scale - 0.5), 0,
                       size - 1).astype(np.int64)

    def _spans(self, depth: float, axis: int) -> Span:
        """:meth:`crossings` inverted along one axis (0: rows, 1: columns) for the layer at ``depth``.

        Returns ``(first, count, through)``, each ``(views, layer lines)``: the target pixels of view ``v`` whose
        rays cross layer line ``l`` are ``first[v, l] + arange(count[v, l])`` (the map is monotone in the pixel,
        so they are consecutive), and ``through[:, l]`` is the cumulative ``count`` over the views. Memory
        ``O(views x (target + layer) pixels)`` on the axis."""
        lat = self.lattice
        views, pixels = (lat.views_y, lat.height) if axis == 0 else (lat.views_x, lat.width)
        size, margin = self.shape[axis], self.margin[axis]
        nu = lat.view_offsets(np.arange(views), np.arange(views))[axis][:, None]
        lines = self._layer_line(np.arange(pixels)[None, :], margin, depth, nu, size)  # (views, pixels), sorted rows
        base = (np.arange(views, dtype=np.int64) * size)[:, None]
        flat, query = (lines + base).ravel(), (np.arange(size)[None, :] + base).ravel()
        shift = (np.arange(views, dtype=np.int64) * pixels)[:, None]
        first = np.searchsorted(flat, query, "left").reshape(views, size) - shift
        count = np.searchsorted(flat, query, "right").reshape(views, size) - shift - first
        return first, count, np.cumsum(count, axis=0)

    def reach(self) -> list[np.ndarray]:
        """Rays of the whole lattice that cross each layer pixel, one flat array per layer, without crossing the
        lattice: the count factors as ``frames x (rows' rays) x (columns' rays)`` (:meth:`_spans`)."""
        return [self._reach(tuple(self._spans(depth, axis) for axis in (0, 1))) for depth in self.depths]

    def _reach(self, spans: tuple[Span, Span]) -> np.ndarray:
        """:meth:`reach` of one layer from its rows' and columns' :meth:`_spans`: ``frames x (rows' rays) x
        (columns' rays)``, flat."""
        return (self.lattice.frames * np.multiply.outer(spans[0][2][-1], spans[1][2][-1])).ravel()

    def coverage_rays(self, keys: np.ndarray, least: int, rng: np.random.Generator,
                      exclude: Callable[[np.ndarray], np.ndarray] | None = None) -> np.ndarray:
        """New rays through the sparsely reached layer pixels the sample set ``keys`` leaves under-determined.

        The sampled objective of Eq. 5 pins a layer pixel down only through the sampled rays that cross it (the
        rows of the design of Eq. 6, 8 that touch it); a pixel that some lattice ray crosses but no sample does
        keeps its initial value and shows garbage on those rays. For every sparsely reached layer pixel (its reach,
        :meth:`reach`, above 0 and below :data:`SPARSE_REACH` x the median reach of the layer's reached pixels:
        the margins only the outer views reach, which the sampler's draws miss) that fewer than ``least`` rays of
        ``keys`` cross, this gives one ray through it, drawn uniformly among the lattice rays crossing it that
        are neither in ``keys`` nor ``exclude``-d (none where there are no such rays). The rays crossing a pixel
        are found by inverting the geometry of :meth:`crossings` per view (:meth:`_spans`), never by crossing the
        whole lattice: memory ``O(deficient pixels x views)``, in chunks. Every frame's rays cross the same layer
        pixels (as in :meth:`crossings`; the displays take stills, one frame).

        Parameters
        ----------
        keys
            The sample set: sorted, unique flat ray indices.
        least
            The fewest sampled rays a layer pixel should be crossed by (``< 1``: none are given).
        rng
            The random generator of the draws.
        exclude
            ``ray indices -> bool``: rays that must not be returned (e.g. validation rays); ``None``: none.

        Returns
        -------
        ndarray of int64
            Sorted unique ray indices, none in ``keys``.
        """
        keys = np.asarray(keys, dtype=np.int64)
        if least < 1:
            return np.zeros(0, dtype=np.int64)
        taken = _membership(keys, exclude)
        found = []
        for depth, crossed in zip(self.depths, self.crossings(keys), strict=True):
            hits = np.bincount(crossed, minlength=self.pixels)
            spans = (self._spans(depth, 0), self._spans(depth, 1))
            reach = self._reach(spans)
            reached = reach[reach > 0]
            sparse = SPARSE_REACH * np.median(reached) if reached.size else 0.0
            pixels = np.flatnonzero((hits < least) & (reach > 0) & (reach < sparse))
            step = max(1, COVERAGE_CHUNK // (self.lattice.views_y + self.lattice.views_x))
            found.extend(self._draw_through(pixels[i:i + step], spans, taken, rng)
                         for i in range(0, pixels.size, step))
        return np.unique(np.concatenate(found)) if found else np.zeros(0, dtype=np.int64)

    def _draw_through(self, pixels: np.ndarray, spans: tuple[Span, Span], taken: Callable[[np.ndarray], np.ndarray],
                      rng: np.random.Generator) -> np.ndarray:
        """One ray through each layer pixel of ``pixels`` (all reached) not ``taken``: drawn uniformly (a frame,
        a row's view and row, a column's view and column: the rays through a pixel are their product), redrawn
        where taken, and after :data:`COVERAGE_DRAWS` draws chosen among every ray through the pixel."""
        rows, cols = np.divmod(pixels, self.shape[1])
        ray = np.full(pixels.size, -1, dtype=np.int64)
        todo = np.arange(pixels.size)
        for _ in range(COVERAGE_DRAWS):
            if not todo.size:
                return ray
            r, c = rows[todo], cols[todo]
            ray_y = _locate(spans[0], r, np.floor(rng.random(todo.size) * spans[0][2][-1][r]).astype(np.int64))
            ray_x = _locate(spans[1], c, np.floor(rng.random(todo.size) * spans[1][2][-1][c]).astype(np.int64))
            frame = rng.integers(0, self.lattice.frames, todo.size)
            drawn = self.lattice.index(frame, ray_y[0], ray_x[0], ray_y[1], ray_x[1])
            free = ~taken(drawn)
            ray[todo[free]] = drawn[free]
            todo = todo[~free]
        if todo.size:
            ray[todo] = self._enumerate_through(rows[todo], cols[todo], spans, taken, rng)
        return ray[ray >= 0]

    def _enumerate_through(self, rows: np.ndarray, cols: np.ndarray, spans: tuple[Span, Span],
                           taken: Callable[[np.ndarray], np.ndarray], rng: np.random.Generator) -> np.ndarray:
        """One ray drawn uniformly among every ray through each layer pixel ``(rows, cols)`` that is not
        ``taken`` (``-1`` where all are), the rays enumerated in chunks of about :data:`COVERAGE_CHUNK`."""
        along_y, along_x = spans[0][2][-1][rows], spans[1][2][-1][cols]
        per_frame = along_y * along_x
        through = self.lattice.frames * per_frame
        ray = np.full(rows.size, -1, dtype=np.int64)
        group = np.cumsum(through) // COVERAGE_CHUNK
        for chunk in np.split(np.arange(rows.size), np.flatnonzero(np.diff(group)) + 1):
            owner = np.repeat(chunk, through[chunk])
            t = np.arange(owner.size) - np.repeat(np.cumsum(through[chunk]) - through[chunk], through[chunk])
            frame, t = np.divmod(t, per_frame[owner])
            view_y, y = _locate(spans[0], rows[owner], t // along_x[owner])
            view_x, x = _locate(spans[1], cols[owner], t % along_x[owner])
            rays = self.lattice.index(frame, view_y, view_x, y, x)
            free = np.flatnonzero(~taken(rays))
            order = free[rng.permutation(free.size)]
            chosen, first = np.unique(owner[order], return_index=True)
            ray[chosen] = rays[order[first]]
        return ray

    def config(self) -> dict[str, object]:
        """The geometry for ``result.json`` (what the observer and the player read)."""
        return {"layer_depths": list(self.depths), "layer_shape": list(self.shape), "layer_scale": self.layer_scale,
                "margin": list(self.margin)}


def _locate(span: Span, line: np.ndarray,
            position: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The ``position``-th ray (in view order) of the target rows (columns) through layer line ``line``, from
    :meth:`LayerStack._spans`: its view and target pixel."""
    first, count, through = span
    cumulative = through[:, line]
    view = np.count_nonzero(cumulative <= position, axis=0)
    column = np.arange(line.size)
    return view, first[view, line] + position - (cumulative[view, column] - count[view, line])


def _membership(keys: np.ndarray,
                exclude: Callable[[np.ndarray], np.ndarray] | None) -> Callable[[np.ndarray], np.ndarray]:
    """``ray indices -> bool``: in the sorted ``keys`` or ``exclude``-d."""
    def taken(index: np.ndarray) -> np.ndarray:
        pos = np.minimum(np.searchsorted(keys, index), max(keys.size - 1, 0))
        inside = keys[pos] == index if keys.size else np.zeros(index.shape, dtype=bool)
        return inside | exclude(index) if exclude is not None else inside
    return taken
