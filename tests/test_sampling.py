"""Uniform, Metropolis–Hastings (Algorithm 3) and stratified residual sampling."""

import numpy as np
import pytest

from hwdisplay.errors import InputError
from hwdisplay.rays import RayLattice
from hwdisplay.sampling import MetropolisSampler, StratifiedSampler, UniformSampler

LATTICE = RayLattice(1, 32, 1, 256)


def bump_residual(lattice, centre_x=200, width=6.0):
    """A residual concentrated on a band of pixels: P(p) = exp(-(x - c)² / 2w²) + 1e-3."""
    def residual(index):
        x = lattice.coords(index)[4]
        return np.exp(-0.5 * ((x - centre_x) / width) ** 2) + 1e-3
    return residual


def test_chains_concentrate_where_the_residual_is():
    # ε above the flat floor: chains that find nothing are stuck, re-seeded, and eventually hit the bump
    sampler = MetropolisSampler(LATTICE, chains=500, chain_length=20, epsilon=0.01, temper=1.0,
                                record_rejected=False, seed=1)  # exactly Algorithm 3
    residual = bump_residual(LATTICE)
    batches = [sampler.sample(residual, max_proposals=10**6) for _ in range(5)]
    x = LATTICE.coords(np.unique(np.concatenate([b.index for b in batches])))[4]
    near = np.mean(np.abs(x - 200) < 15)
    assert near > 0.7  # the band is 12 % of the pixels; uniform sampling would put 12 % there
    assert batches[0].proposals == 500 * 20 and 0 < batches[0].acceptance < 1
    assert sum(b.restarts for b in batches) > 0


def test_fifty_thousand_chains_advance_together():
    # the 10^4–10^5 parallel chains, vectorised: one call moves all of them
    lattice = RayLattice(16, 16, 64, 64)
    sampler = MetropolisSampler(lattice, chains=50_000, chain_length=4, epsilon=0.01, temper=1.0,
                                record_rejected=False, seed=3)
    residual = bump_residual(lattice, centre_x=40, width=2.0)
    batches = [sampler.sample(residual, max_proposals=10**7) for _ in range(3)]
    assert sampler.positions.shape == (50_000, 5) and all(b.proposals == 50_000 * 4 for b in batches)
    x = lattice.coords(batches[-1].index)[4]
    assert np.mean(np.abs(x - 40) < 6) > 0.8  # 17 % of the pixels; the chains found the band


def test_chains_never_outnumber_the_rays():
    from hwdisplay.displays.dual_layer import DualLayerDisplay
    from hwdisplay.scenes import open_scene
    from hwdisplay.synthesis import SynthesisOptions, make_sampler

    scene = open_scene("builtin:planes?views_y=3&views_x=3&height=8&width=8")
    display = DualLayerDisplay.for_scene(scene)
    sampler = make_sampler(SynthesisOptions(sampler="metropolis", samples_per_iteration=10**9), scene, display,
                           budget=100)
    assert sampler.chains == 100


def test_only_a_run_with_no_ray_budget_decays_the_uniform_share():
    from hwdisplay.displays.dual_layer import DualLayerDisplay
    from hwdisplay.sampling import SETTLE_SHARE
    from hwdisplay.scenes import open_scene
    from hwdisplay.synthesis import SynthesisOptions, make_sampler

    scene = open_scene("builtin:planes?views_y=3&views_x=3&height=8&width=8")
    display = DualLayerDisplay.for_scene(scene)
    assert make_sampler(SynthesisOptions(), scene, display).settle == SETTLE_SHARE
    assert make_sampler(SynthesisOptions(ray_budget=0.2), scene, display).settle is None  # the budget's horizon


def test_epsilon_drops_low_residual_samples():
    sampler = MetropolisSampler(LATTICE, chains=200, chain_length=10, epsilon=0.5, record_rejected=False, seed=2)
    batch = sampler.sample(bump_residual(LATTICE), max_proposals=10**6)
    x = LATTICE.coords(batch.index)[4]
    assert batch.index.size > 0 and np.all(np.abs(x - 200) < 6 * np.sqrt(2 * np.log(2)) + 1)


def test_record_rejected_keeps_every_rendered_ray():
    rendered = []
    def residual(index):
        rendered.append(index)
        return bump_residual(LATTICE)(index)
    sampler = MetropolisSampler(LATTICE, chains=100, chain_length=5, seed=9)
    batch = sampler.sample(residual, max_proposals=10**6)
    assert np.array_equal(batch.index, np.unique(np.concatenate(rendered)))


def test_seeded_runs_repeat_and_different_seeds_differ():
    runs = [MetropolisSampler(LATTICE, 100, 5, seed=s).sample(bump_residual(LATTICE), 10**6).index
            for s in (4, 4, 5)]
    assert np.array_equal(runs[0], runs[1]) and not np.array_equal(runs[0], runs[2])


def test_chains_persist_and_restart_where_acceptance_drops():
    """Sec. 4.2: a chain whose acceptance over a call falls below the threshold is re-seeded uniformly; the
    others go on, so the next call starts exactly where the last one left every chain."""
    sampler = MetropolisSampler(LATTICE, chains=300, chain_length=10, epsilon=0.0, restart_below=0.99, seed=3)
    first = sampler.sample(bump_residual(LATTICE), 10**6)
    assert 0 < first.restarts < 300  # some chains were rejected at least once (below 99 %), others never
    kept = sampler.positions.copy()
    asked = []

    def flat(index):  # every proposal accepted
        asked.append(index.copy())
        return np.ones(index.size)

    second = sampler.sample(flat, 10**6)
    assert second.acceptance == 1.0 and second.restarts == 0
    assert np.array_equal(asked[0], sampler._index(kept))  # line 2: the residual where each chain stood
    assert not np.array_equal(kept, sampler.positions)  # and from there the chains moved on


def test_proposals_stay_in_the_lattice_and_respect_the_budget():
    lattice = RayLattice(3, 4, 5, 6)
    sampler = MetropolisSampler(lattice, chains=50, chain_length=20, sigma=10.0, seed=6)
    seen = []
    def residual(index):
        seen.append(index)
        return np.ones(index.size)
    batch = sampler.sample(residual, max_proposals=120)
    assert batch.proposals == 50  # the 50 current rays and 1 step of 50 chains fit in 120
    allp = np.concatenate(seen)
    assert allp.size == 100 <= 120  # what was rendered: the chains' rays and their one step
    assert allp.min() >= 0 and allp.max() < lattice.size
    assert sampler.sample(residual, max_proposals=0).index.size == 0


def test_sigma_per_dimension_moves_only_along_x():
    lattice = RayLattice(1, 16, 1, 64)
    sampler = MetropolisSampler(lattice, chains=50, chain_length=5, sigma=(0, 0, 0, 0, 3), epsilon=0, seed=7)
    sampler.positions = np.zeros((50, 5), dtype=np.int64)
    sampler.positions[:, 2] = 7
    batch = sampler.sample(lambda i: np.ones(i.size), 10**6)
    assert np.all(lattice.coords(batch.index)[2] == 7)


def test_uniform_sampler_never_repeats_and_exhausts_the_lattice():
    lattice = RayLattice(1, 4, 1, 25)
    rendered = np.zeros(lattice.size, dtype=bool)
    sampler = UniformSampler(lattice, 30, lambda i: rendered[i], seed=8)
    drawn = []
    for _ in range(5):
        index = sampler.sample(lambda i: None, 10**6).index
        assert not rendered[index].any()
        rendered[index] = True
        drawn.append(index)
    assert rendered.all() and sum(d.size for d in drawn) == 100


@pytest.mark.parametrize("kwargs, message", [
    ({"chains": 0}, "chain"), ({"epsilon": -1.0}, "epsilon must be"), ({"sigma": -2.0}, "sigma must be"),
    ({"restart_below": 2.0}, "restart"),
])
def test_nonsensical_sampler_options(kwargs, message):
    args = {"chains": 10} | kwargs
    with pytest.raises(InputError, match=message):
        MetropolisSampler(LATTICE, **args)


# -- stratified sampling on the residual ----------------------------------------------------------------------

#: Strata that do not divide the lattice: the last stratum along views and pixels is cut short.
UNEVEN = RayLattice(5, 7, 9, 10, channels=1)


def never_rendered(index):
    return np.zeros(index.size, dtype=bool)


def test_stratified_sampler_draws_every_ray_once_and_exhausts_the_lattice():
    sampler = StratifiedSampler(UNEVEN, 100, never_rendered, seed=1)
    assert sampler.grid == (1, 2, 2, 3, 3) and sampler.sizes.sum() == UNEVEN.size
    flat = lambda i: np.ones(i.size)  # noqa: E731
    batches = [sampler.sample(flat, 10**6).index for _ in range(UNEVEN.size // 100 + 2)]
    assert [b.size for b in batches[:-2]] == [100] * (UNEVEN.size // 100)
    drawn = np.concatenate(batches)
    assert drawn.size == UNEVEN.size and np.unique(drawn).size == UNEVEN.size
    assert batches[-1].size == 0


def test_stratified_sampler_passes_over_rendered_rays_and_keeps_its_count():
    rendered = np.zeros(UNEVEN.size, dtype=bool)
    rendered[np.random.default_rng(0).choice(UNEVEN.size, 300, replace=False)] = True  # validation rays
    sampler = StratifiedSampler(UNEVEN, 200, lambda i: rendered[i], seed=2)
    for _ in range(5):
        index = sampler.sample(lambda i: np.ones(i.size), 10**6).index
        assert index.size == 200 and not rendered[index].any()
        rendered[index] = True


def test_stratified_inclusion_probability_is_exactly_n_over_N():
    # over the uniform offset b_s of the permutation t -> (a_s t + b_s) mod N_s, every ray of a stratum is
    # among its first n positions in exactly n of the N_s cases: probability n / N_s, for every n
    sampler = StratifiedSampler(UNEVEN, 10, never_rendered, strata=(1, 3, 3, 3, 3), seed=5)
    stratum = int(np.argmax(sampler.sizes))
    size = int(sampler.sizes[stratum])
    assert np.gcd(sampler.multiplier[stratum], size) == 1
    for n in (1, 7, size - 1):
        hits = np.zeros(UNEVEN.size, dtype=int)
        for b in range(size):
            sampler.offset[stratum] = b
            rays = sampler.rays(np.full(n, stratum), np.arange(n))
            assert np.unique(rays).size == n and np.all(sampler.stratum(rays) == stratum)
            hits[rays] += 1
        inside = hits > 0
        assert inside.sum() == size and np.all(hits[inside] == n)


def test_stratified_allocation_follows_the_residual_and_keeps_a_uniform_share():
    sampler = StratifiedSampler(LATTICE, 400, never_rendered, strata=(1, 1, 8, 1, 16), seed=3)
    residual = bump_residual(LATTICE)
    first = LATTICE.coords(sampler.sample(residual, 10**6).index)[4]
    second = LATTICE.coords(sampler.sample(residual, 10**6).index)[4]
    band = lambda x: np.mean(np.abs(x - 200) < 16)  # noqa: E731
    # the first call is proportional (the band is 12.5 % of the pixels); then (1 - α) = 40 % follows the RMS
    # residual, 60 % of which is on the band's strata here: about 0.6 · 0.125 + 0.4 · 0.6 = 0.32
    assert band(first) < 0.16 and band(second) > 0.27
    # α = 60 % still goes to every stratum by size: the far half of the pixels keeps its share of it
    assert np.mean(second < 128) > 0.6 * 0.5 * 0.9
    proportional = StratifiedSampler(LATTICE, 400, never_rendered, strata=(1, 1, 8, 1, 16), uniform_share=1.0, seed=3)
    proportional.sample(residual, 10**6)
    assert band(LATTICE.coords(proportional.sample(residual, 10**6).index)[4]) < 0.16


@pytest.mark.parametrize("settle", [None, 0.05])
def test_stratified_uniform_share_decays_past_the_settle_share(settle):
    # a run with no ray budget: α held until settle · N rays are sampled, then α √(settle N / n); the strata
    # with no residual get exactly the proportional part of a call
    sampler = StratifiedSampler(LATTICE, 400, never_rendered, strata=(1, 1, 8, 1, 16), seed=3, settle=settle)
    residual = lambda i: (LATTICE.coords(i)[4] < 16).astype(float)  # noqa: E731  (one column of strata)
    flat = np.unique(sampler.stratum(np.flatnonzero(LATTICE.coords(np.arange(LATTICE.size))[4] >= 16)))
    sampled, shares = 0, []
    while sampled < 0.3 * LATTICE.size:
        shares.append(sampler.allocation(residual)[flat].sum() / 400 / (sampler.sizes[flat].sum() / LATTICE.size))
        sampled += sampler.sample(residual, 10**6).index.size
    assert shares[1] == pytest.approx(0.6)  # 400 of 8192 rays sampled: under 5 %
    last = 0.6 if settle is None else 0.6 * np.sqrt(0.05 * LATTICE.size / (sampled - 400))
    assert shares[-1] == pytest.approx(last) and (settle is None or shares[-1] < 0.3)


def test_stratified_weights_are_stratum_size_over_sampled_rays_with_mean_one():
    sampler = StratifiedSampler(UNEVEN, 300, never_rendered, seed=4)
    residual = lambda i: (UNEVEN.coords(i)[4] > 6) + 1e-3  # noqa: E731
    keys = np.unique(np.concatenate([sampler.sample(residual, 10**6).index for _ in range(3)]))
    weights = sampler.weights(keys)
    strata = sampler.stratum(keys)
    expected = sampler.sizes[strata] / np.bincount(strata, minlength=sampler.sizes.size)[strata]
    assert weights.mean() == pytest.approx(1.0)
    np.testing.assert_allclose(weights / weights.mean(), expected / expected.mean())
    # each stratum's weights add up to its share of the lattice: the weighted set stands for all rays
    totals = np.bincount(strata, weights=weights)
    np.testing.assert_allclose(totals / totals.sum(), sampler.sizes / UNEVEN.size)
    assert weights.max() > 1.5 * weights.min()  # the residual made the strata unequal


def test_stratified_seeded_runs_repeat_and_different_seeds_differ():
    def draw(seed):
        sampler = StratifiedSampler(UNEVEN, 150, never_rendered, seed=seed)
        return [sampler.sample(lambda i: UNEVEN.coords(i)[3] + 1.0, 10**6).index for _ in range(3)]
    assert all(np.array_equal(a, b) for a, b in zip(draw(7), draw(7), strict=True))
    assert not np.array_equal(draw(7)[1], draw(8)[1])


@pytest.mark.parametrize("kwargs, message", [
    ({"per_iteration": 0}, "samples_per_iteration"), ({"strata": (1, 4, 4)}, "strata"),
    ({"strata": (1, 0, 4, 4, 4)}, "strata"), ({"uniform_share": 1.5}, "uniform_share"),
    ({"settle": -0.05}, "settle"), ({"settle": 0.0}, "settle"), ({"settle": 1.5}, "settle"),
    ({"settle": float("nan")}, "settle"),
])
def test_nonsensical_stratified_options(kwargs, message):
    args = {"per_iteration": 10} | kwargs
    with pytest.raises(InputError, match=message):
        StratifiedSampler(UNEVEN, rendered=never_rendered, **args)
