"""The numpy reference of ``full``'s safeguarded over-relaxation (:mod:`hwdisplay.solvers.relaxation`), as
``full`` ran before commit acfc51e: the objective of Eq. 5 on the ray pairs in numpy (:class:`PairObjective`),
measured on its own after every update (:func:`checked_each`, a :data:`~hwdisplay.solvers.relaxation.Check`
for ``MultiplicativeUpdates.safeguard``, which runs it on the kernels' updates), and the over-relaxed factor's
power taken in numpy after the step (:func:`over_relax`, which the kernel's in-step power is held to). The tests
hold the kernels' safeguard and power to it; ``benchmarks.solver_speed`` times its check. Imported as
``reference_safeguard`` by the tests, as ``tests.reference_safeguard`` from the checkout.
"""

from __future__ import annotations

import numpy as np

from hwdisplay.solvers.relaxation import KernelObjective, Update, redo, tikhonov_term

_TINY = 1e-12


def over_relax(stepped: np.ndarray, before: np.ndarray, exponent: float) -> np.ndarray:
    """The update ``before → stepped`` over-relaxed, in place in ``stepped``: ``clip(before · (stepped /
    before)^w, 0, 1)``, ``w = exponent`` (pixels at 0 stay at 0, as under Eq. 9)."""
    ratio = np.divide(stepped, before, out=np.ones_like(stepped), where=before > _TINY)
    np.power(ratio, exponent, out=ratio)
    np.multiply(before, ratio, out=ratio)
    return np.clip(ratio, 0.0, 1.0, out=stepped)


class PairObjective:
    """The objective of Eq. 5 on a still frame's sample set, summed over its ray pairs, up to the constant
    ``Σ W a²``: ``Σ_pairs (Σ W) f² − 2 f · Σ W a + λ M (‖F‖² + ‖G‖²)``, ``f`` the pair's estimate (Eq. 8: the
    mean over the subframes of ``F G``), in float64 numpy (:class:`~hwdisplay.solvers.relaxation.KernelObjective`
    on the kernels).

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
        data = float(np.sum(self.weight * f * f) - 2 * np.sum(f * self.aim))
        return data + tikhonov_term(self.tikhonov, front, back)


def checked_each(update: Update, objective: KernelObjective, front: np.ndarray, back: np.ndarray, iterations: int,
                 exponent: float) -> int:
    """:func:`~hwdisplay.solvers.relaxation.safeguarded`'s updates with the objective (a :class:`PairObjective`
    of ``objective``'s pairs, aims and Tikhonov weight) measured on its own after every update, nothing on the
    way: an update that raised it is taken back and redone with ``w = 1``. Returns how many were taken back."""
    measured = PairObjective(objective.by_front, objective.aim, objective.tikhonov)
    value, rejected = measured(front, back), 0
    for _ in range(iterations):
        saved = front.copy(), back.copy()
        update(exponent, saved, False)
        new = measured(front, back)
        if new > value:
            rejected += 1
            redo(update, saved, front, back)
            new = measured(front, back)
        value = new
    return rejected
