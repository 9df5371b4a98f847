"""The plenoptic lattice and sets of rays on it.

A target light field is a lattice of ``frames × views_y × views_x × height × width`` rays, each carrying
``channels`` colour values. A ray is named by one flat ``int64`` index into that lattice (C order, frame
slowest, pixel column fastest); a sample set is an array of such indices. Nothing here ever allocates an
array of the size of the lattice: memory scales with the number of rays asked about.

The angular coordinate of the paper, the view offset ν, is measured in view steps from the central view,
``ν = v - (views - 1) / 2``, so that a ray at ν hits a plane of disparity ``d`` (pixels per view step) at
``x + d·ν`` (Eq. 6, 8).
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np

from hwdisplay.errors import InputError
from hwdisplay.memory import check_allocation

#: The names of the lattice dimensions, slowest first; σ of the proposal is given in this order.
DIMENSIONS = ("frame", "view_y", "view_x", "y", "x")


@dataclass(frozen=True)
class RayLattice:
    """The ray lattice of a (possibly animated) target light field.

    Parameters
    ----------
    views_y, views_x
        Number of views vertically and horizontally.
    height, width
        Pixels per view.
    frames
        Animation frames (1 for a still light field).
    channels
        Colour channels per ray (3 for RGB, 1 for luminance).
    """

    views_y: int
    views_x: int
    height: int
    width: int
    frames: int = 1
    channels: int = 3

    def __post_init__(self) -> None:
        for name in ("views_y", "views_x", "height", "width", "frames", "channels"):
            value = getattr(self, name)
            if not isinstance(value, (int, np.integer)) or value < 1:
                raise InputError(f"lattice {name} must be a positive integer, got {value!r}")

    @property
    def shape(self) -> tuple[int, int, int, int, int]:
        """``(frames, views_y, views_x, height, width)``: the dimensions a flat index runs over."""
        return (self.frames, self.views_y, self.views_x, self.height, self.width)

    @property
    def size(self) -> int:
        """Number of rays in the lattice (colour channels not counted)."""
        return int(np.prod(self.shape, dtype=np.int64))

    @property
    def views(self) -> int:
        """Number of views per frame."""
        return self.views_y * self.views_x

    def index(self, frame, view_y, view_x, y, x) -> np.ndarray:
        """Flat ray indices of lattice coordinates (arrays broadcast together)."""
        coords = np.broadcast_arrays(*(np.asarray(c, dtype=np.int64) for c in (frame, view_y, view_x, y, x)))
        return np.ravel_multi_index(coords, self.shape).astype(np.int64, copy=False)

    def coords(self, index: np.ndarray) -> tuple[np.ndarray, ...]:
        """Lattice coordinates ``(frame, view_y, view_x, y, x)`` of flat ray indices."""
        return np.unravel_index(np.asarray(index, dtype=np.int64), self.shape)

    def view_offsets(self, view_y: np.ndarray, view_x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The view offset ν = (ν_y, ν_x) of view indices, in view steps from the centre."""
        return (np.asarray(view_y) - (self.views_y - 1) / 2.0, np.asarray(view_x) - (self.views_x - 1) / 2.0)

    def check(self, index: np.ndarray) -> np.ndarray:
        """Return ``index`` as int64, raising ``InputError`` if any index is outside the lattice."""
        index = np.asarray(index, dtype=np.int64)
        if index.size and (index.min() < 0 or index.max() >= self.size):
            raise InputError(f"ray index outside the lattice of {self.size} rays")
        return index

    def chunks(self, chunk: int = 1 << 21) -> Iterator[np.ndarray]:
        """All flat indices of the lattice in consecutive chunks of at most ``chunk`` rays."""
        for start in range(0, self.size, chunk):
            yield np.arange(start, min(start + chunk, self.size), dtype=np.int64)

    def view_indices(self, frame: int, view_y: int, view_x: int) -> np.ndarray:
        """Flat indices of every pixel of one view, row-major (``height × width``): consecutive, from the
        view's first pixel."""
        return self.index(frame, view_y, view_x, 0, 0) + np.arange(self.height * self.width, dtype=np.int64)


class RayStore:
    """Rendered rays keyed by flat index: sorted, unique, with their radiance.

    New rays go into small pending blocks (cheap to add many times per iteration); :meth:`flush` merges
    them into the sorted main arrays. Look-ups search both. Memory is ``O(rays stored)``.

    Parameters
    ----------
    channels
        Colour channels per ray.
    dtype
        Floating type of the stored radiance.
    """

    def __init__(self, channels: int, dtype: np.dtype = np.float32) -> None:
        self.channels = channels
        self.dtype = np.dtype(dtype)
        self.keys = np.empty(0, dtype=np.int64)
        self.values = np.empty((0, channels), dtype=self.dtype)
        self._pending: list[tuple[np.ndarray, np.ndarray]] = []

    def __len__(self) -> int:
        return self.keys.size + sum(k.size for k, _ in self._pending)

    @staticmethod
    def merge_bytes(rays: int, channels: int, dtype: np.dtype = np.float32) -> int:
        """Bytes a store of ``rays`` rays holds while :meth:`flush` merges it: its keys (int64) and radiance
        twice, the old arrays and the merged ones."""
        return 2 * rays * (np.dtype(np.int64).itemsize + np.dtype(dtype).itemsize * channels)

    def add(self, keys: np.ndarray, values: np.ndarray) -> None:
        """Store rays not yet stored (``keys`` unique and absent from the store).

        Each block is sorted on its own, and the blocks are merged into the main arrays once more than 4
        are pending: every lookup searches each block, and a sampler that looks up its whole sample set
        every iteration spent 12 × uniform's render time with up to 32 (the stack at 15 %: 2.7 s, now 0.9 s).
        """
        if keys.size == 0:
            return
        order = np.argsort(keys, kind="stable")
        self._pending.append((keys[order], np.asarray(values, dtype=self.dtype)[order]))
        if len(self._pending) > 4:
            self.flush()

    def flush(self) -> None:
        """Merge the pending blocks into the sorted main arrays."""
        if not self._pending:
            return
        rays = len(self)
        check_allocation(f"the rays rendered and stored ({rays} rays x {self.channels} channels; ray_budget "
                         "limits them)", self.merge_bytes(rays, self.channels, self.dtype), field="ray_budget")
        keys = np.concatenate([self.keys, *(k for k, _ in self._pending)])
        values = np.concatenate([self.values, *(v for _, v in self._pending)])
        self._pending = []
        order = np.argsort(keys, kind="stable")
        self.keys, self.values = keys[order], values[order]

    def lookup(self, keys: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Radiance of stored rays.

        Returns
        -------
        found : ndarray of bool, shape (n,)
            Whether each key is stored.
        values : ndarray, shape (n, channels)
            Radiance where found, zero elsewhere.
        """
        keys = np.asarray(keys, dtype=np.int64)
        found = np.zeros(keys.size, dtype=bool)
        values = np.zeros((keys.size, self.channels), dtype=self.dtype)
        for block_keys, block_values in ((self.keys, self.values), *self._pending):
            if block_keys.size == 0:
                continue
            pos = np.minimum(np.searchsorted(block_keys, keys), block_keys.size - 1)
            hit = block_keys[pos] == keys
            found |= hit
            values[hit] = block_values[pos[hit]]
        return found, values

    def contains(self, keys: np.ndarray) -> np.ndarray:
        """Whether each key is stored."""
        return self.lookup(keys)[0]
