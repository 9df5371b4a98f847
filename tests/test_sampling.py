"""Uniform and Metropolis–Hastings residual sampling (Algorithm 3)."""

import numpy as np
import pytest

from hwdisplay.errors import InputError
from hwdisplay.rays import RayLattice
from hwdisplay.sampling import MetropolisSampler, UniformSampler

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
    sampler = make_sampler(SynthesisOptions(samples_per_iteration=10**9), scene, display, budget=100)
    assert sampler.chains == 100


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
    ({"chains": 0}, "chain"), ({"epsilon": -1.0}, "--epsilon"), ({"sigma": -2.0}, "--sigma"),
    ({"restart_below": 2.0}, "restart"),
])
def test_nonsensical_sampler_options(kwargs, message):
    args = {"chains": 10} | kwargs
    with pytest.raises(InputError, match=message):
        MetropolisSampler(LATTICE, **args)
