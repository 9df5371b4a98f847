"""The renderer protocol: radiance of a batch of rays, every call counted, no ray rendered twice."""

from __future__ import annotations

import time
from abc import ABC, abstractmethod

import numpy as np

from hwdisplay.errors import InputError
from hwdisplay.rays import RayLattice, RayStore


class Scene(ABC):
    """A target light field that can be rendered ray by ray.

    Subclasses implement :meth:`_radiance`. Callers use :meth:`render`, which renders each ray at most once
    (a :class:`~hwdisplay.rays.RayStore` keeps what was rendered), counts rendered rays and calls, and
    times the work; :meth:`reference` renders without counting or caching, for evaluation against the
    ground truth and for a display's pre-pass over the whole target (which the synthesis reports apart).

    Attributes
    ----------
    lattice : RayLattice
        The ray lattice of the target.
    name : str
        The scene specification it was made from.
    rays_rendered : int
        Distinct rays rendered through :meth:`render`.
    render_calls : int
        Calls of :meth:`render`.
    render_s : float
        Seconds spent rendering (cache look-ups included).
    metadata : dict
        What the scene's source said about it beyond the radiance (JSON-ready; e.g. the camera position of
        each view parsed from its file name), recorded in ``result.json`` as ``scene_metadata``.
    pool : RenderPool or None
        Workers that render the rays in place of this process (:mod:`hwdisplay.scenes.workers`; set by
        :func:`~hwdisplay.scenes.workers.open_pool`), ``None`` to render in-process. The cache and the
        counters stay here either way.
    """

    def __init__(self, lattice: RayLattice, name: str) -> None:
        self.lattice = lattice
        self.name = name
        self.metadata: dict[str, object] = {}
        self.cache = RayStore(lattice.channels)
        self.rays_rendered = 0
        self.render_calls = 0
        self.render_s = 0.0
        self.pool = None

    @abstractmethod
    def _radiance(self, index: np.ndarray) -> np.ndarray:
        """Linear radiance, shape ``(n, channels)``, of the unique flat ray indices ``index``."""

    def render(self, index: np.ndarray) -> np.ndarray:
        """Radiance of rays, shape ``(n, channels)`` float32, rendering only rays not rendered before."""
        start = time.perf_counter()
        index = self.lattice.check(index).ravel()  # one ray or a block of them: n rays, as np.unique took them
        self.render_calls += 1
        ordered = bool(np.all(index[1:] > index[:-1]))  # already unique, in order (a chunk, a sampler's batch)
        unique, inverse = (index, None) if ordered else np.unique(index, return_inverse=True)
        found, values = self.cache.lookup(unique)
        missing = unique[~found]
        if missing.size:
            fresh = self._compute(missing)
            values[~found] = fresh
            self.cache.add(missing, fresh)
            self.rays_rendered += missing.size
        self.render_s += time.perf_counter() - start
        return values if inverse is None else values[inverse.ravel()]

    def reference(self, index: np.ndarray) -> np.ndarray:
        """Ground-truth radiance of rays, neither cached nor counted here (evaluation, pre-passes)."""
        return self._compute(self.lattice.check(index))

    def _compute(self, index: np.ndarray) -> np.ndarray:
        """:meth:`_radiance` of ``index``, on the :attr:`pool`'s workers where there is one, as float32."""
        values = self._radiance(index) if self.pool is None else self.pool.radiance(index)
        return np.asarray(values, dtype=np.float32).reshape(index.size, self.lattice.channels)

    def peak(self) -> float | None:
        """The largest radiance of the target if known without rendering it, else ``None``."""
        return None

    #: Where :meth:`depth_range` comes from, ``result.json``'s ``depth_range_source``: ``scene`` (the scene is
    #: made with it) or ``file`` (its files say it); see :mod:`hwdisplay.scenes.depth`.
    depth_range_source = "scene"

    def depth_range(self) -> tuple[float, float] | None:
        """``(nearest, farthest)`` disparity of the content in pixels per view step, if known."""
        return None


def scene_error(spec: str, problem: str) -> InputError:
    """The error of the scene ``spec``, naming its field ``scene`` (the command line's ``--scene``): ``problem``."""
    return InputError(f"scene {spec}: {problem}", field="scene")


def positive_int(value: object, what: str, field: str | None = None) -> int:
    """``value`` (an int or a string of one) as a positive int, else ``InputError`` naming ``what`` (and
    ``field``, the field the message names)."""
    try:
        number = int(str(value).strip())
    except ValueError:
        number = 0
    if number < 1:
        raise InputError(f"{what} must be a positive integer, got {value!r}", field=field)
    return number
