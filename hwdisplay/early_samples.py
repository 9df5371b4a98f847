"""The early sample set on which :mod:`hwdisplay.selection` makes its choices (issue 18): rays drawn in a seeded
random order and rendered as its rounds need them, a held-out set drawn first, and each candidate's PSNR estimated
on the held-out rays (with its standard error), Algorithm 2's growing sample set in small.
"""

from __future__ import annotations

import warnings

import numpy as np

from hwdisplay.displays.base import DisplayModel
from hwdisplay.metrics import psnr_from_mse, psnr_standard_error
from hwdisplay.rays import RayStore
from hwdisplay.sampling import UniformSampler
from hwdisplay.scenes.base import Scene

#: Rays held out of the early set to estimate each candidate's PSNR on.
HOLDOUT_RAYS = 2048
#: The least number of held-out rays on touched layer pixels for the estimate to use only those.
MIN_COVERED = 256
#: A held-out ray counts in an estimate where each of its layer pixels is crossed by this many training rays.
MIN_TOUCHES = 2


def holdout_size(size: int) -> int:
    """Rays held out of an early set drawn from ``size`` rays: :data:`HOLDOUT_RAYS`, at most a sixteenth (the
    default of :class:`EarlySamples`)."""
    return min(HOLDOUT_RAYS, size // 16)


class EarlySamples:
    """The early sample set: rays drawn in a seeded random order (uniform over the lattice, or out of a
    ``pool`` such as :func:`~hwdisplay.selection.tiles`) and rendered as the rounds need them, and a held-out set
    drawn first.

    Parameters
    ----------
    scene
        The target (rays rendered through ``scene.render``: counted and cached).
    first
        Training rays of round 0.
    seed
        Seed of the draws.
    pool
        The rays to draw from (``None``: every ray of the lattice).
    holdout
        Rays held out (``None``: :func:`holdout_size`).
    limit
        Training rays at most, however many a round asks for (``None``: no limit).
    """

    def __init__(self, scene: Scene, first: int, seed: int, pool: np.ndarray | None = None,
                 holdout: int | None = None, limit: int | None = None) -> None:
        self.scene, self.first, self.limit = scene, first, limit
        self._uniform = UniformSampler(scene.lattice, 1, scene.cache.contains, seed=seed + 2)
        self._order = None if pool is None else pool[np.random.default_rng(seed + 2).permutation(pool.size)]
        self._drawn = 0
        self.size = scene.lattice.size if pool is None else pool.size
        self.holdout = self._draw(holdout_size(self.size) if holdout is None else holdout)
        self.holdout_values = scene.render(self.holdout)
        self.train = RayStore(scene.lattice.channels)
        #: The largest round drawn so far (-1: none).
        self.last = -1
        with warnings.catch_warnings():  # what the peak tells is the synthesis's to say, once
            warnings.simplefilter("ignore")
            peak = scene.peak()
        if peak is None:  # as synthesize scales the target
            peak = float(np.quantile(self.holdout_values, 0.999)) if self.holdout_values.size else 1.0
        self.peak = peak

    def _draw(self, count: int) -> np.ndarray:
        """The next ``count`` rays, sorted."""
        if self._order is None:
            return self._uniform.draw(count)
        self._drawn += count
        return np.sort(self._order[self._drawn - count:self._drawn])

    def round(self, r: int) -> tuple[np.ndarray, np.ndarray]:
        """The training rays of round ``r`` (``first · 2^r``, ``limit`` at most, drawn as needed), their radiance."""
        self.last = max(self.last, r)
        want = min(self.first * 2 ** r, self.size - self.holdout.size, self.size if self.limit is None else self.limit)
        if want > self.train.keys.size:
            new = self._draw(want - self.train.keys.size)
            self.train.add(new, self.scene.render(new))
            self.train.flush()
        return self.train.keys, self.train.values

    @property
    def rays(self) -> np.ndarray:
        """Every ray rendered for the choices (training and held out), sorted."""
        return np.union1d(self.train.keys, self.holdout)

    def estimate(self, display: DisplayModel) -> tuple[float, float]:
        """The held-out PSNR of ``display`` and its standard error, dB, on the held-out rays whose layer
        pixels the training rays all touch (where the display has stacked layers): a pixel no early ray has
        reached is still at its start, whatever the placement, and would swamp the comparison."""
        held, values = self.holdout, self.holdout_values
        stack = getattr(display, "stack", None)
        if stack is not None and self.train.keys.size:
            covered = np.ones(held.size, dtype=bool)
            for touched, crossed in zip(stack.crossings(self.train.keys), stack.crossings(held), strict=True):
                covered &= np.bincount(touched, minlength=stack.pixels)[crossed] >= MIN_TOUCHES
            if covered.sum() >= MIN_COVERED:
                held, values = held[covered], values[covered]
        target = values * display.target_scale(self.peak)
        error = display.squared_error(display.forward(held), target)
        return psnr_from_mse(float(np.mean(error)), display.psnr_peak), psnr_standard_error(error)

    def solve(self, display: DisplayModel, r: int, iterations: int, relaxation: float = 1.0) -> tuple[float, float]:
        """Solve ``display`` on round ``r``'s rays (Eq. 5, Algorithm 2 line 8), its updates over-relaxed by
        ``relaxation`` where its solver has one (:mod:`hwdisplay.solvers.relaxation`); its held-out estimate and
        the estimate's standard error (:meth:`estimate`)."""
        keys, values = self.round(r)
        solver = display.default_solver().set_samples(keys, values * display.target_scale(self.peak))
        if hasattr(solver, "relaxation"):
            solver.relaxation = relaxation
        solver.run(iterations)
        return self.estimate(display)
