"""Compile the numba kernels (:mod:`hwdisplay.displays.kernels`) into their cache before the xdist workers start.

A fresh clone has no compiled kernels in ``hwdisplay/displays/__pycache__``: each worker, and each ``hwdisplay``
subprocess a test starts before the cache is written, compiled every kernel it ran again (about 19 CPU-s a
process here). The controller (``tests/conftest.py``) runs this module in :data:`PARTS` processes at once while
the workers collect, and lets no test start before they are done; a later process loads the kernels from the
cache (``cache=True``). Where the cache is up to date, each part only loads it.

Each kernel is called with empty arrays of the types the displays and solvers pass (one compiled signature per
call, the signatures the suite uses): every loop is empty, so no element is read or written.
"""

from __future__ import annotations

import sys
from collections.abc import Callable

import numpy as np

#: Processes the kernels are shared out over; dual_layer_step's two signatures take about as long as the rest.
PARTS = 2


def _empty(dtype: type, ndim: int) -> np.ndarray:
    return np.zeros((0,) * ndim, dtype)


def _one(dtype: type = np.int64) -> np.ndarray:
    """A CSR start array of no pixels (``[0]``)."""
    return np.zeros(1, dtype)


def calls(kernels) -> list[list[Callable[[], object]]]:
    """The warm-up calls of ``kernels`` (the module), shared out over :data:`PARTS` lists."""
    f32, f64, i32, i64, e = np.float32, np.float64, np.int32, np.int64, _empty
    step = [lambda d=d: kernels.dual_layer_step(e(d, 2), e(d, 2), _one(), e(i32, 1), e(f64, 2), e(f64, 1), e(f64, 2),
                                                1, True, e(f64, 1), e(f64, 1), e(d, 2), np.ones(1, d), e(f64, 1))
            for d in (f32, f64)]
    rest = [lambda d=d: kernels.dual_layer_forward(e(d, 3), e(d, 3), e(i64, 1), e(i64, 1), e(d, 1), e(d, 2))
            for d in (f32, f64)]
    rest += [
        lambda: kernels.dual_layer_data(e(f64, 3), e(f64, 3), e(i64, 1), e(i64, 1), e(f64, 2), e(f64, 3), e(f64, 2),
                                        e(f64, 1), e(f64, 1)),
        lambda: kernels.layer_sum(e(f64, 3), e(i64, 2), e(f64, 2)),
        lambda: kernels.layer_crossings(e(i64, 1), 1, 1, 1, 1, e(f64, 1), 0, 0, 1, 1, 1.0, e(i64, 2)),
        lambda: kernels.dual_layer_pair_data(e(f32, 2), e(f32, 2), _one(), e(i32, 1), e(f64, 2), e(f64, 1), 1,
                                             e(f64, 1)),
        lambda: kernels.sart(e(f64, 2), e(i64, 2), e(f64, 2), e(f64, 1), _one(), _one(), e(i64, 1), _one(),
                             e(i64, 1), e(f64, 1), 0.5, 1.0, 1, e(f64, 2)),
        lambda: kernels.sharing_step(e(f64, 2), e(i64, 1), _one(), e(i64, 1), e(f64, 2), e(f64, 2), e(f64, 2), 0.1,
                                     0.01),
    ]
    return [step, rest]


def warm(part: int) -> None:
    """Compile (or load) part ``part`` of :func:`calls`; nothing where numba is not installed."""
    from hwdisplay.displays import kernels

    if kernels.numba is None:
        return
    for call in calls(kernels)[part]:
        call()


if __name__ == "__main__":
    warm(int(sys.argv[1]))
