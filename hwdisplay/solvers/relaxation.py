"""Over-relaxed multiplicative updates (Eq. 9) with a monotonicity safeguard: what ``full`` solves with.

An update of Eq. 9 multiplies each layer pixel by a factor, ``F ← clip(F · ρ, 0, 1)``; over-relaxed, by that
factor to a power ``w > 1``, ``F ← clip(F · ρ^w, 0, 1)`` (:func:`over_relax`): a step further the way the
Lee–Seung step points, in the log domain where the update is additive. It need not lower the objective of
Eq. 5, so :func:`safeguarded` measures the objective after every over-relaxed update (on the ray pairs:
:class:`PairObjective`, a few per cent of an update's cost) and takes back an update that raised it, redoing it
with ``w = 1`` (plain Eq. 9, which never raises it). The objective after each accepted update is at most the
one before: the solve is monotone, as Eq. 9's is.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

_TINY = 1e-12
#: The exponent ``w`` that ``full`` solves a still frame with (:class:`~hwdisplay.synthesis_loop.FullLoop`).
FULL_RELAXATION = 1.8


def over_relax(stepped: np.ndarray, before: np.ndarray, exponent: float) -> np.ndarray:
    """The update ``before → stepped`` over-relaxed, in place in ``stepped``: ``clip(before · (stepped /
    before)^w, 0, 1)``, ``w = exponent`` (pixels at 0 stay at 0, as under Eq. 9)."""
    ratio = np.divide(stepped, before, out=np.ones_like(stepped), where=before > _TINY)
    np.power(ratio, exponent, out=ratio)
    np.multiply(before, ratio, out=ratio)
    return np.clip(ratio, 0.0, 1.0, out=stepped)


class PairObjective:
    """The objective of Eq. 5 on a still frame's sample set, summed over its ray pairs (rays that cross the same
    front and back pixel, :class:`~hwdisplay.solvers.multiplicative.RayPairs`), up to the constant ``Σ W a²``:
    ``Σ_pairs (Σ W) f² − 2 f · Σ W a + λ M (‖F‖² + ‖G‖²)``, ``f`` the pair's estimate (Eq. 8: the mean over the
    subframes of ``F G``), in float64.

    Parameters
    ----------
    by_front : PairGroups
        The pairs grouped by front pixel (:class:`~hwdisplay.solvers.multiplicative.PairGroups`).
    aim : ndarray ``(pairs, channels)``
        ``Σ W a`` of each pair, in ``by_front``'s order.
    tikhonov : float
        ``λ M``.
    """

    def __init__(self, by_front, aim: np.ndarray, tikhonov: float) -> None:
        self.front = np.repeat(np.arange(by_front.start.size - 1), np.diff(by_front.start))
        self.back = by_front.theirs
        self.aim = np.asarray(aim, dtype=np.float64)
        self.weight = by_front.weight[:, None]
        self.tikhonov = tikhonov

    def __call__(self, front: np.ndarray, back: np.ndarray) -> float:
        product = front[self.front].astype(np.float64) * back[self.back]
        f = product.reshape(product.shape[0], -1, self.aim.shape[1]).mean(axis=1)
        value = float(np.sum(self.weight * f * f) - 2 * np.sum(f * self.aim))
        if self.tikhonov:
            value += self.tikhonov * float(np.sum(np.square(front, dtype=np.float64))
                                           + np.sum(np.square(back, dtype=np.float64)))
        return value


def safeguarded(update: Callable[[float], None], objective: Callable[[np.ndarray, np.ndarray], float],
                front: np.ndarray, back: np.ndarray, iterations: int, exponent: float) -> int:
    """``iterations`` updates ``update(w)`` of ``front`` and ``back`` (in place), over-relaxed by ``exponent``;
    one that raised ``objective`` is taken back and redone with ``w = 1``. Returns how many were taken back."""
    value, rejected = objective(front, back), 0
    for _ in range(iterations):
        saved = front.copy(), back.copy()
        update(exponent)
        new = objective(front, back)
        if new > value:
            front[:], back[:] = saved
            update(1.0)
            rejected += 1
            new = objective(front, back)
        value = new
    return rejected
