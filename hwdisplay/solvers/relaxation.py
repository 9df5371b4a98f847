"""Over-relaxed multiplicative updates (Eq. 9) with a monotonicity safeguard: what ``full`` solves with.

An update of Eq. 9 multiplies each layer pixel by a factor, ``F ← clip(F · ρ, 0, 1)``; over-relaxed, by that
factor to a power ``w > 1``, ``F ← clip(F · ρ^w, 0, 1)`` (taken in the layer step's own kernel,
:func:`~hwdisplay.displays.kernels.dual_layer_step`): a step further the way the
Lee–Seung step points, in the log domain where the update is additive. It need not lower the objective of
Eq. 5, so :func:`safeguarded` measures the objective after every over-relaxed update (on the ray pairs) and
takes back an update that raised it, redoing it with ``w = 1`` (plain Eq. 9, which never raises it). The
objective after each accepted update is at most the one before: the solve is monotone, as Eq. 9's is.

The objective after an update is the one before the next: the next update's first layer step, which forms
every pair's estimate anyway, measures it on its way (:func:`~hwdisplay.displays.kernels.dual_layer_step`,
:class:`KernelObjective`), and the check of each update waits for it. An update found to have raised it is
taken back with the step after it; the last update of a call is checked on its own pass
(:func:`~hwdisplay.displays.kernels.dual_layer_pair_data`). The layers before an update, what it is taken back
to, are kept in one of two buffers that swap. The solver takes the check as a :data:`Check`
(``MultiplicativeUpdates.safeguard``, :func:`safeguarded` unless set): through it the tests hold the safeguard to
their numpy reference (``tests/reference_safeguard.py``: the objective measured on its own after every update),
the same decisions and layers; the kernel's power is held there to the numpy power taken after the step.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

#: The exponent ``w`` that ``full`` solves a still frame with (:class:`~hwdisplay.synthesis_loop.FullLoop`).
FULL_RELAXATION = 1.8


def tikhonov_term(tikhonov: float, front: np.ndarray, back: np.ndarray) -> float:
    """Eq. 5's Tikhonov term ``λ M (‖F‖² + ‖G‖²)`` in float64 (``tikhonov`` is ``λ M``)."""
    if not tikhonov:
        return 0.0
    return tikhonov * float(np.sum(np.square(front, dtype=np.float64)) + np.sum(np.square(back, dtype=np.float64)))


class KernelObjective:
    """The objective of Eq. 5 on a still frame's sample set, summed over its ray pairs (rays that cross the same
    front and back pixel, :class:`~hwdisplay.solvers.multiplicative.RayPairs`), up to the constant ``Σ W a²``:
    ``Σ_pairs (Σ W) f² − 2 f · Σ W a + λ M (‖F‖² + ‖G‖²)``, ``f`` the pair's estimate (Eq. 8: the mean over the
    subframes of ``F G``), in float64, on the numba kernels: the data term summed per block of front pixels into
    :attr:`partial` by
    :func:`~hwdisplay.displays.kernels.dual_layer_pair_data` (called) or by the front layer's
    :func:`~hwdisplay.displays.kernels.dual_layer_step` on its way (given :attr:`partial`), then :meth:`total`.

    Parameters
    ----------
    by_front : PairGroups
        The pairs grouped by front pixel.
    aim : ndarray ``(pairs, channels)``
        ``Σ W a`` of each pair, in ``by_front``'s order (what the front layer's step aims at).
    tikhonov : float
        ``λ M``.
    """

    def __init__(self, by_front, aim: np.ndarray, tikhonov: float) -> None:
        from hwdisplay.displays import kernels as fused  # here: the parser reads FULL_RELAXATION without numba

        self.by_front, self.aim, self.tikhonov = by_front, aim, tikhonov
        #: The data term per block of front pixels, as the last kernel that measured it left it.
        self.partial = np.zeros(fused.blocks(by_front.start.size - 1))

    def __call__(self, front: np.ndarray, back: np.ndarray) -> float:
        from hwdisplay.displays import kernels as fused

        g = self.by_front
        fused.dual_layer_pair_data(front, back, g.start, g.theirs, self.aim, g.weight, self.aim.shape[1],
                                   self.partial)
        return self.total(front, back)

    def total(self, front: np.ndarray, back: np.ndarray) -> float:
        """The objective of the layers ``front``, ``back`` whose data term :attr:`partial` holds."""
        return float(np.sum(self.partial)) + tikhonov_term(self.tikhonov, front, back)


#: ``update(w, before, measure)``: one update of both layers in place, over-relaxed by ``w`` from the layers
#: ``before`` it (a copy); with ``measure``, the objective of ``before`` measured on its way.
Update = Callable[[float, tuple[np.ndarray, np.ndarray], bool], float | None]
#: ``check(update, objective, front, back, iterations, w)``: ``iterations`` safeguarded updates of ``front`` and
#: ``back`` in place (``objective`` a :class:`KernelObjective` of them); returns how many were taken back.
Check = Callable[[Update, KernelObjective, np.ndarray, np.ndarray, int, float], int]


def safeguarded(update: Update, objective: KernelObjective, front: np.ndarray, back: np.ndarray, iterations: int,
                exponent: float) -> int:
    """``iterations`` updates of Eq. 9 of ``front`` and ``back`` (in place), over-relaxed by ``exponent``; one
    that raised the objective (Eq. 5, ``objective``) is taken back and redone with ``w = 1``. Returns how many
    were taken back.

    Each update's check waits for the next update, which measures the objective of the layers before it (the
    ones to check); ``objective(front, back)`` checks the last. The decisions are those of the objective measured
    on its own after every update (the tests' reference), but for ties: an update that leaves the objective
    unchanged to round-off may be kept here and taken back there.
    """
    saved = np.empty_like(front), np.empty_like(back)  # the layers before this update
    last = np.empty_like(front), np.empty_like(back)  # the layers before the last, unchecked, one
    bound, rejected, done = None, 0, 0  # bound: the objective before the unchecked update
    while done < iterations:
        np.copyto(saved[0], front)
        np.copyto(saved[1], back)
        value = update(exponent, saved, True)
        if bound is not None and value > bound:  # the last update raised it: back to the layers before it
            rejected += 1
            redo(update, last, front, back)
            bound = None  # the plain update is taken as it is, and this one is made again after it
            continue
        bound, done = value, done + 1
        saved, last = last, saved
    if bound is not None and objective(front, back) > bound:
        rejected += 1
        redo(update, last, front, back)
    return rejected


def redo(update: Update, before: tuple[np.ndarray, np.ndarray], front: np.ndarray, back: np.ndarray) -> None:
    """The layers back to ``before`` and the update made again with ``w = 1`` (plain Eq. 9)."""
    np.copyto(front, before[0])
    np.copyto(back, before[1])
    update(1.0, before, False)
