"""Which rays to render next: uniform sampling, Metropolis–Hastings chains on the residual (Alg. 3), and
stratified sampling on the residual with known inclusion probabilities.

Every sampler returns *new* ray indices for one iteration of Algorithm 2 (line 4). The residual function
they are given renders the rays it is asked about (through the scene's cache, so each ray is rendered
once and counted) and returns the penalty ρ of the current display parameters on them, ``P_ξ(p)`` of
Eq. 3. A sampler may also give each ray of the sample set a weight for the solve (:meth:`Sampler.weights`,
the values of the mask ``W`` of Eq. 9); only the stratified sampler does. After a stratified batch the loop adds
rays through the sparsely reached layer pixels the sample set leaves under-covered (``SynthesisOptions.coverage``,
:meth:`hwdisplay.displays.layers.LayerStack.coverage_rays`); they are weighted as the stratum they fall in.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from hwdisplay.errors import InputError
from hwdisplay.memory import check_allocation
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

    def weights(self, keys: np.ndarray) -> np.ndarray | None:
        """Per-ray weights of the sample set ``keys`` in the solve (``W`` of Eq. 9 with values other than
        1), or ``None``: every sampled ray counts once (the paper's mask)."""
        return None

    def observe(self, index: np.ndarray) -> None:
        """Rays in the sample set before the first call that this sampler did not draw (the early uniform
        rays a layer placement rendered, :func:`hwdisplay.selection.seed_samples`); ignored by default."""
        return None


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
            raise InputError(f"samples_per_iteration must be >= 1, got {per_iteration}", field="samples_per_iteration")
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
        sigma_arr = self.check(epsilon, sigma, restart_below, temper)
        self.temper = float(temper)
        self.record_rejected = bool(record_rejected)
        self.chains = int(chains)
        self.chain_length = int(chain_length)
        self.epsilon = float(epsilon)
        self.sigma = sigma_arr * (np.asarray(lattice.shape) > 1)
        self.restart_below = float(restart_below)
        self.extent = np.asarray(lattice.shape, dtype=np.int64)
        self.positions: np.ndarray | None = None  # (chains, 5) lattice coordinates

    @staticmethod
    def check(epsilon: float, sigma: float | tuple[float, ...], restart_below: float, temper: float) -> np.ndarray:
        """Raise ``InputError`` naming the chains' field (and its value) that makes no sense; return σ per
        dimension."""
        if not (epsilon >= 0 and np.isfinite(epsilon)):
            raise InputError(f"epsilon must be finite and >= 0, got {epsilon}", field="epsilon")
        try:
            sigma_arr = np.broadcast_to(np.asarray(sigma, dtype=np.float64), (len(DIMENSIONS),)).copy()
        except ValueError:
            raise InputError(f"sigma takes 1 or {len(DIMENSIONS)} values, got {sigma}", field="sigma") from None
        if np.any(~np.isfinite(sigma_arr)) or np.any(sigma_arr < 0):
            raise InputError(f"sigma must be finite and >= 0, got {sigma}", field="sigma")
        if not 0 <= restart_below <= 1:
            raise InputError(f"restart_below must be in [0, 1], got {restart_below}", field="restart_below")
        if not 0 < temper <= 4:
            raise InputError(f"temper must be in (0, 4], got {temper}", field="temper")
        return sigma_arr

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


#: Bytes a :class:`StratifiedSampler` holds per stratum: its size, offset, multiplier and count (int64) and the
#: float64 residual sums, hits and allocation of a call, with their temporaries.
STRATUM_BYTES = 64


#: ``settle`` of a run with no ray budget (:class:`StratifiedSampler`): α = 0.6 held to 5 % of the lattice sampled,
#: then ``α √(0.05 N / n)`` (0.27 at 25 %). Measured with every default (no budget, seeds 0-2, the true PSNR against
#: ``full`` along the whole run, commit a0ab6f6): on ``benchmarks.placement``'s three 9 x 9-view folders, at 22 % of
#: the rays -0.50 dB → -0.44 (25 %: -0.39 → -0.33); on slice2d, planes4d, the 4-layer stack and the 7 x 7 folder
#: at 10 % -0.41/-0.26/-0.25/-0.49 → -0.30/-0.26/-0.23/-0.80, at 14 % -0.14/-0.14/-0.23/-0.10 → -0.09/-0.13/-0.21/
#: -0.09 (the 7 x 7 folder, whose layers start far from its content, climbs more slowly). A fixed α of 0.3 gives
#: the folders the same at 22 % but that folder -6.4 dB at 10 %; 0.03 in place of 0.05, -1.7 there.
SETTLE_SHARE = 0.05


class StratifiedSampler(Sampler):
    """Stratified sampling that follows the residual, with weights that undo its bias.

    The lattice is cut into strata of ``strata`` rays per dimension of :data:`~hwdisplay.rays.DIMENSIONS`
    (``N_s`` rays in stratum s). Each call shares its ``per_iteration`` new rays out over the strata in
    expectation as

        m_s ∝ α N_s / N + (1 - α) N_s r_s / Σ_t N_t r_t,

    where ``r_s`` is the RMS residual ``√mean ρ`` of the current parameters on the stratum's sampled rays
    (the mean over all samples for a stratum without any): Neyman's allocation, mixed with a share α of
    proportional allocation that keeps every stratum sampled. The first call, with no residual yet, is
    proportional. With a ``settle`` share (a run with no ray budget, whose horizon is unknown), α holds until
    ``settle · N`` rays are sampled and then falls as ``α √(settle N / n)``, ``n`` the rays this sampler has
    drawn and observed (:meth:`observe`; not the loop's coverage or validation rays): the exploration share
    of adaptive stratified sampling shrinks as the strata's residual estimates settle, their standard errors
    falling as ``1/√n_s`` (the confidence bonus of MC-UCB, Carpentier & Munos 2011, "Finite-time analysis of
    stratified sampling for Monte Carlo"; the allocation tending to Neyman's as the estimates converge, Étoré
    & Jourdain 2010, "Adaptive optimal allocation in stratified sampling methods"). The schedule and
    :data:`SETTLE_SHARE` are measured, not taken from either. Expectations are capped at the rays a stratum
    has left and rounded systematically, so the total is exact.

    Within a stratum the rays are taken in the order of a random affine permutation ``t ↦ (a_s t + b_s)
    mod N_s`` (``a_s`` coprime to ``N_s``, ``b_s`` uniform), so none is drawn twice, the state is a few
    numbers per stratum (memory scales with the strata and the samples, not the lattice), and every ray
    is among a stratum's first ``n_s`` with probability exactly ``n_s / N_s``. :meth:`weights` gives each
    sampled ray the weight ``N_s / n_s`` (normalised to mean 1), so the weighted sampled objective of Eq. 5
    estimates the objective on all rays, stratum by stratum, instead of over-weighting the strata the
    residual has drawn rays to. Unlike the Metropolis chains, whose sample density is unknown, this lets a
    sampler concentrate rays where the residual is and still solve the whole target's problem.

    Parameters
    ----------
    lattice, per_iteration, rendered
        As for :class:`UniformSampler` (rays rendered before are passed over).
    strata
        Stratum size in rays per dimension ``(frame, view_y, view_x, y, x)``.
    uniform_share
        α: the share of each call allocated in proportion to the strata's sizes alone.
    settle
        The share of the lattice, in (0, 1], sampled beyond which α decays (:data:`SETTLE_SHARE` for a run
        with no ray budget), or ``None``: α held (a budget's horizon sets it once instead, :meth:`sample`).
    seed
        Seed of the random generator.
    """

    def __init__(self, lattice: RayLattice, per_iteration: int, rendered: Callable[[np.ndarray], np.ndarray],
                 strata: tuple[int, ...] = (1, 4, 4, 4, 4), uniform_share: float = 0.6, seed: int = 0,
                 settle: float | None = None) -> None:
        super().__init__(lattice, seed)
        if per_iteration < 1:
            raise InputError(f"samples_per_iteration must be >= 1, got {per_iteration}", field="samples_per_iteration")
        block = np.asarray(strata, dtype=np.int64)
        if block.shape != (len(DIMENSIONS),) or np.any(block < 1):
            raise InputError(f"strata must be {len(DIMENSIONS)} positive ray counts {DIMENSIONS}, got {strata}")
        if not 0 <= uniform_share <= 1:
            raise InputError(f"uniform_share must be in [0, 1], got {uniform_share}", field="uniform_share")
        if settle is not None and not 0 < settle <= 1:
            raise InputError(f"settle must be a share of the rays in (0, 1] or None, got {settle}")
        self.per_iteration = int(per_iteration)
        self.rendered = rendered
        self.uniform_share = float(uniform_share)
        self.settle = None if settle is None else float(settle)
        shape = np.asarray(lattice.shape, dtype=np.int64)
        self.block = np.minimum(block, shape)
        #: Strata per dimension.
        self.grid = tuple(int(g) for g in -(-shape // self.block))
        strata_count = int(np.prod(self.grid, dtype=object))
        check_allocation(f"strata {tuple(int(b) for b in block)}: {strata_count} strata of the lattice",
                         strata_count * STRATUM_BYTES)
        #: Per dimension, the extent of each stratum along it (the last one may be cut short).
        self.extents = [np.minimum(b, n - np.arange(g) * b)
                        for b, n, g in zip(self.block, shape, self.grid, strict=True)]
        #: ``N_s``: rays per stratum.
        self.sizes = self.extents[0]
        for extent in self.extents[1:]:
            self.sizes = np.multiply.outer(self.sizes, extent)
        self.sizes = self.sizes.reshape(-1)
        count = self.sizes.size
        self.offset = self.rng.integers(0, self.sizes)  # b_s
        self.multiplier = np.ones(count, dtype=np.int64)  # a_s, coprime to N_s
        pending = np.arange(count)
        for _ in range(64):
            self.multiplier[pending] = self.rng.integers(1, np.maximum(self.sizes[pending], 2))
            pending = pending[np.gcd(self.multiplier[pending], self.sizes[pending]) != 1]
            if not pending.size:
                break
        self.multiplier[pending] = 1
        #: ``n_s``: rays taken from each stratum so far.
        self.taken = np.zeros(count, dtype=np.int64)
        self._drawn: list[np.ndarray] = []
        #: Uniform rays in the sample set before the first call (:meth:`observe`).
        self._observed = 0

    def stratum(self, index: np.ndarray) -> np.ndarray:
        """The stratum of each ray."""
        coords = self.lattice.coords(index)
        return np.ravel_multi_index(tuple(c // b for c, b in zip(coords, self.block, strict=True)), self.grid)

    def rays(self, strata: np.ndarray, positions: np.ndarray) -> np.ndarray:
        """Flat indices of the rays at ``positions`` of the strata's permutations."""
        size = self.sizes[strata]
        local = (self.multiplier[strata] * positions + self.offset[strata]) % size
        cells = np.unravel_index(strata, self.grid)
        coords = [np.empty(0)] * len(cells)
        for dim in reversed(range(len(cells))):  # local position -> offsets within the stratum, C order
            local, offset = np.divmod(local, self.extents[dim][cells[dim]])
            coords[dim] = cells[dim] * self.block[dim] + offset
        return self.lattice.index(*coords)

    def observe(self, index: np.ndarray) -> None:
        """Take the uniform rays ``index`` already in the sample set into account (before the first call):
        their residual sets the first call's allocation (the display was solved on them), and they count as
        the proportional share of the run: see :meth:`sample`."""
        if self._observed or not index.size:
            return
        self._drawn.append(np.asarray(index, dtype=np.int64))
        self._observed = int(index.size)

    def allocation(self, residual: ResidualFn) -> np.ndarray:
        """Expected new rays per stratum for the next call (before capping and rounding)."""
        share = self.sizes / self.lattice.size
        if not self._drawn:
            return self.per_iteration * share
        drawn = np.concatenate(self._drawn)
        penalty = residual(drawn)
        strata = self.stratum(drawn)
        hits = np.bincount(strata, minlength=self.sizes.size)
        total = np.bincount(strata, weights=penalty, minlength=self.sizes.size)
        mean = np.divide(total, hits, out=np.full(self.sizes.size, float(np.mean(penalty))), where=hits > 0)
        spread = self.sizes * np.sqrt(np.maximum(mean, 0.0))
        norm = spread.sum()
        follow = spread / norm if norm > 0 else share
        alpha = self.proportional_share(drawn.size)
        return self.per_iteration * (alpha * share + (1 - alpha) * follow)

    def proportional_share(self, sampled: int) -> float:
        """α of the next call, with ``sampled`` (``n``) rays drawn and observed by this sampler so far:
        ``uniform_share``, or past ``settle · N`` of them, ``uniform_share · √(settle N / n)``."""
        if self.settle is None or sampled <= self.settle * self.lattice.size:
            return self.uniform_share
        return self.uniform_share * float(np.sqrt(self.settle * self.lattice.size / sampled))

    def _take(self, counts: np.ndarray) -> np.ndarray:
        """The next ``counts[s]`` rays of each stratum's permutation (advancing it)."""
        strata = np.flatnonzero(counts)
        owner = np.repeat(strata, counts[strata])
        first = np.repeat(np.cumsum(counts[strata]) - counts[strata], counts[strata])
        positions = self.taken[owner] + np.arange(owner.size) - first
        self.taken += counts
        return self.rays(owner, positions)

    def sample(self, residual: ResidualFn, max_proposals: int) -> SampleBatch:
        """New rays (Algorithm 2, line 4), allocated to the strata by the current residual and drawn
        uniformly within each.

        A ray rendered before (a validation ray) is passed over, and the rays so missing are allocated
        again, in the same proportions over the strata with rays left, so that every ray returned is
        rendered now and a call renders as many rays as a uniform one.

        With ``K`` uniform rays observed before the first call (:meth:`observe`) and ``R = max_proposals``
        left to the budget then, α becomes ``max(0, (α (K + R) - K) / R)`` for the run: the observed rays are
        the proportional share of the whole sample set already, and the rays left follow the residual the
        more (a placement's 4 % of early rays in a 10 % budget: α 0.6 → 0.32). With no budget ``R`` is the
        rays left to the lattice (the same 4 %: 0.6 → 0.58), and with ``settle`` it is that α which then
        decays (:meth:`proportional_share`; the observed rays count in ``n``).
        """
        if self._observed and len(self._drawn) == 1:  # the first call after observe
            left = max(int(max_proposals), 1)
            alpha = self.uniform_share
            self.uniform_share = min(alpha, max(0.0, (alpha * (self._observed + left) - self._observed) / left))
        wanted = self.allocation(residual)
        parts, missing = [], min(self.per_iteration, max(max_proposals, 0))
        for _ in range(16):
            left = self.sizes - self.taken
            if missing <= 0 or not left.any():
                break
            expected = _cap(wanted * (missing / wanted.sum()), left)
            drawn = self._take(np.minimum(_systematic_round(expected, self.rng), left))
            parts.append(drawn[~self.rendered(drawn)][:missing])  # rounding in floating point: never over
            missing -= parts[-1].size
        index = np.sort(np.concatenate(parts)) if parts else np.zeros(0, dtype=np.int64)
        self._drawn.append(index)
        return SampleBatch(index, index.size)

    def weights(self, keys: np.ndarray) -> np.ndarray:
        """``N_s / n_s`` for each ray of the sample set ``keys`` (``n_s``: its stratum's rays in ``keys``),
        normalised to mean 1 so that λ keeps its meaning: post-stratified Horvitz–Thompson weights."""
        strata = self.stratum(keys)
        hits = np.bincount(strata, minlength=self.sizes.size)
        weight = self.sizes[strata] / hits[strata]
        return weight * (keys.size / weight.sum()) if keys.size else weight


def _cap(expected: np.ndarray, left: np.ndarray) -> np.ndarray:
    """Expectations capped at ``left`` per stratum, the excess moved to the others in proportion (water
    filling), so the total is kept while there is room."""
    expected = expected.astype(np.float64, copy=True)
    total = expected.sum()
    for _ in range(64):
        over = expected > left
        if not over.any():
            break
        expected[over] = left[over]
        free = expected < left
        deficit = total - expected.sum()
        if deficit <= 1e-9 or not free.any():
            break
        expected[free] += deficit * expected[free] / max(expected[free].sum(), 1e-300)
    return np.minimum(expected, left)


def _systematic_round(expected: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Integers with the given expectations whose sum is the expectations' sum rounded (systematic
    sampling: one uniform offset for all)."""
    cumulative = np.concatenate([[0.0], np.cumsum(expected)])
    marks = np.floor(cumulative + rng.random())
    return np.diff(marks).astype(np.int64)
