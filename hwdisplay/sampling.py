"""Which rays to render next: uniform sampling, and Metropolis–Hastings chains on the residual (Alg. 3).

Both samplers return *new* ray indices for one iteration of Algorithm 2 (line 4). The residual function
they are given renders the rays it is asked about (through the scene's cache, so each ray is rendered
once and counted) and returns the penalty ρ of the current display parameters on them, ``P_ξ(p)`` of
Eq. 3.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from hwdisplay.errors import InputError
from hwdisplay.rays import DIMENSIONS, RayLattice

#: ``indices -> ρ``: renders the rays (cached, counted) and returns their residual ``P_ξ(p)`` (Eq. 3).
ResidualFn = Callable[[np.ndarray], np.ndarray]

#: Largest lattice for which the uniform sampler enumerates the unrendered rays when few are left.
_ENUMERATE_LIMIT = 1 << 24


@dataclass
class SampleBatch:
    """The outcome of one call of a sampler.

    Attributes
    ----------
    index : ndarray of int64
        New sample rays (unique, sorted); ``S^k`` of Algorithm 3.
    proposals : int
        Rays proposed (each rendered unless it was rendered before).
    acceptance : float
        Fraction of proposals accepted (1 for uniform sampling).
    restarts : int
        Chains re-seeded uniformly after this call.
    """

    index: np.ndarray
    proposals: int
    acceptance: float = 1.0
    restarts: int = 0


class Sampler(ABC):
    """Chooses the rays of one iteration of Algorithm 2 (line 4: ``sample(ξ^{k-1})``)."""

    def __init__(self, lattice: RayLattice, seed: int) -> None:
        self.lattice = lattice
        self.rng = np.random.default_rng(seed)

    @abstractmethod
    def sample(self, residual: ResidualFn, max_proposals: int) -> SampleBatch:
        """New samples, proposing (and so rendering) at most ``max_proposals`` rays."""


class UniformSampler(Sampler):
    """Uniformly random rays not rendered before (the ablation of Algorithm 2, and Algorithm 1, line 2).

    Parameters
    ----------
    lattice
        The ray lattice.
    per_iteration
        New rays per call.
    rendered
        ``indices -> bool mask`` of rays already rendered, which are not drawn again.
    seed
        Seed of the random generator.
    """

    def __init__(self, lattice: RayLattice, per_iteration: int, rendered: Callable[[np.ndarray], np.ndarray],
                 seed: int = 0) -> None:
        super().__init__(lattice, seed)
        if per_iteration < 1:
            raise InputError(f"--samples-per-iteration must be >= 1, got {per_iteration}")
        self.per_iteration = int(per_iteration)
        self.rendered = rendered

    def draw(self, count: int) -> np.ndarray:
        """Up to ``count`` distinct uniformly random rays not rendered yet, sorted."""
        size = self.lattice.size
        found = np.empty(0, dtype=np.int64)
        for _ in range(8):
            want = count - found.size
            if want <= 0:
                break
            candidates = np.unique(self.rng.integers(0, size, int(want * 1.1) + 16, dtype=np.int64))
            candidates = candidates[~self.rendered(candidates)]
            candidates = np.setdiff1d(candidates, found, assume_unique=True)
            found = np.union1d(found, self.rng.permutation(candidates)[:want])
        if found.size < count and size <= _ENUMERATE_LIMIT:  # nearly exhausted: enumerate the rest
            rest = np.arange(size, dtype=np.int64)
            rest = np.setdiff1d(rest[~self.rendered(rest)], found, assume_unique=True)
            found = np.union1d(found, self.rng.permutation(rest)[: count - found.size])
        return found

    def sample(self, residual: ResidualFn, max_proposals: int) -> SampleBatch:
        """Uniform new rays; every one is used, so ``residual`` is not evaluated."""
        index = self.draw(min(self.per_iteration, max_proposals))
        return SampleBatch(index, index.size)


class MetropolisSampler(Sampler):
    """Many parallel Metropolis–Hastings chains whose stationary density follows the residual (Alg. 3).

    Each chain proposes ``p* = p + N(0, σ)`` (rounded to the lattice, reflected at its borders; symmetric,
    so the acceptance of Eq. 4 is ``min(1, (P(p*) / P(p))^β)``), renders it (line 5), and moves to it if
    accepted and ``P(p*) > ε`` (lines 7–8). Chains persist across iterations of Algorithm 2; one whose
    acceptance over a call falls below ``restart_below`` is re-seeded uniformly (Sec. 4.2). All chains
    advance together, vectorised.

    Two measured departures from the paper, each with its paper setting one argument away:

    - ``temper`` β: the chains target ``b ∝ P^β``; β = 1 is Eq. 4. β = 0.5 spreads the samples over the
      whole residual rather than piling them on its peaks, which helps short chains that are far from
      their stationary state. Together with ``record_rejected`` and short chains (5, not 20) this gave
      0.32 dB (4D, 5 % of the rays) and 0.71 dB (2D slice, 20 %) more than the paper's settings at the
      same ray budget, averaged over seeds 0–2.
    - ``record_rejected``: every rendered ray (chain seeds and rejected proposals too) joins the sample
      set, and ε then only stops chains from moving onto low residual; ``False`` records only accepted
      moves (line 10). Rejected proposals have been rendered anyway (line 5); the paper is itself of two
      minds (Sec. 5.1 counts 40 % of rendered rays as rejected, Sec. 5.2 calls rejected samples "not
      rendered"). Keeping them doubles to triples the rays the solver sees for the same rendering cost.

    Parameters
    ----------
    lattice
        The ray lattice.
    chains
        Number of parallel chains.
    chain_length
        ``I``: proposals per chain per call.
    epsilon
        ``ε``: samples with residual at or below it are not recorded (Algorithm 3, line 8).
    sigma
        Standard deviation of the Gaussian proposal in lattice units, one for all dimensions or one per
        dimension of :data:`~hwdisplay.rays.DIMENSIONS`.
    restart_below
        Acceptance rate under which a chain is re-seeded.
    temper
        β, the exponent of the target density ``b ∝ P^β`` (1: Eq. 4).
    record_rejected
        Also record chain seeds and rejected proposals (they are rendered anyway).
    seed
        Seed of the random generator.
    """

    def __init__(self, lattice: RayLattice, chains: int, chain_length: int = 20, epsilon: float = 1e-4,
                 sigma: float | tuple[float, ...] = 3.0, restart_below: float = 0.3, temper: float = 0.5,
                 record_rejected: bool = True, seed: int = 0) -> None:
        super().__init__(lattice, seed)
        if chains < 1 or chain_length < 1:
            raise InputError(f"need at least one chain of length >= 1, got {chains} chains of {chain_length}")
        if not (epsilon >= 0 and np.isfinite(epsilon)):
            raise InputError(f"--epsilon must be finite and >= 0, got {epsilon}")
        sigma_arr = np.broadcast_to(np.asarray(sigma, dtype=np.float64), (len(DIMENSIONS),)).copy()
        if np.any(~np.isfinite(sigma_arr)) or np.any(sigma_arr < 0):
            raise InputError(f"--sigma must be finite and >= 0, got {sigma}")
        if not 0 <= restart_below <= 1:
            raise InputError(f"--restart-below must be in [0, 1], got {restart_below}")
        if not 0 < temper <= 4:
            raise InputError(f"--temper must be in (0, 4], got {temper}")
        self.temper = float(temper)
        self.record_rejected = bool(record_rejected)
        self.chains = int(chains)
        self.chain_length = int(chain_length)
        self.epsilon = float(epsilon)
        self.sigma = sigma_arr * (np.asarray(lattice.shape) > 1)
        self.restart_below = float(restart_below)
        self.extent = np.asarray(lattice.shape, dtype=np.int64)
        self.positions: np.ndarray | None = None  # (chains, 5) lattice coordinates

    def _uniform_positions(self, count: int) -> np.ndarray:
        return self.rng.integers(0, self.extent, size=(count, self.extent.size), dtype=np.int64)

    def _propose(self, positions: np.ndarray) -> np.ndarray:
        """Gaussian step rounded to the lattice and reflected into it (Algorithm 3, line 4)."""
        step = np.rint(self.rng.standard_normal(positions.shape) * self.sigma).astype(np.int64)
        moved = positions + step
        period = 2 * self.extent - 2
        folded = np.mod(moved, np.maximum(period, 1))
        reflected = np.where(folded >= self.extent, period - folded, folded)
        return np.where(self.extent > 1, reflected, 0)

    def _index(self, positions: np.ndarray) -> np.ndarray:
        return np.ravel_multi_index(tuple(positions.T), self.lattice.shape).astype(np.int64)

    def sample(self, residual: ResidualFn, max_proposals: int) -> SampleBatch:
        """Advance every chain by up to ``I`` proposals; return the recorded new samples."""
        if self.positions is None:
            self.positions = self._uniform_positions(self.chains)
        # the chains' current rays count against the budget too: re-seeded chains start on new rays
        active = self.positions
        steps = min(self.chain_length, (max_proposals - self.chains) // self.chains)
        if steps <= 0:  # the budget affords less than one step of every chain: one step of some
            active = self.positions[: max(max_proposals // 2, 0)]
            steps = 1 if active.shape[0] else 0
        if steps == 0:  # not even one step: the rays chains stand on (if rejected ones are recorded), no proposal
            seeds = self._index(self.positions[: max(max_proposals, 0) if self.record_rejected else 0])
            if seeds.size:
                residual(seeds)  # renders them
            return SampleBatch(np.unique(seeds), 0, 0.0)  # 0 proposals: the budget affords no more
        seeds = self._index(active)
        current = residual(seeds)  # line 2, with the parameters of the last iteration
        accepted = np.zeros(active.shape[0], dtype=np.int64)
        recorded = [seeds] if self.record_rejected else []
        for _ in range(steps):  # lines 3–14, for all chains at once
            proposal = self._propose(active)
            index = self._index(proposal)
            value = residual(index)  # lines 5–6: render p*, evaluate its residual
            with np.errstate(divide="ignore", invalid="ignore"):
                ratio = np.where(current > 0, (value / current) ** self.temper, 1.0)
            accept = (self.rng.random(active.shape[0]) <= ratio) & (value > self.epsilon)  # lines 7–8
            recorded.append(index if self.record_rejected else index[accept])
            active[accept] = proposal[accept]
            current[accept] = value[accept]
            accepted += accept
        rate = accepted / steps
        restart = np.flatnonzero(rate < self.restart_below)
        active[restart] = self._uniform_positions(restart.size)
        new = np.unique(np.concatenate(recorded))
        return SampleBatch(new, active.shape[0] * steps, float(rate.mean()), int(restart.size))
