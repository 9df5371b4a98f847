"""What makes a solve on a sparse sample set generalise (issue 23): the stratified sampler's account of a
placement's early uniform rays (:meth:`StratifiedSampler.observe`) and SART's subsets at the sample density
(:func:`hwdisplay.solvers.sart.sampled_subsets`)."""

import numpy as np
import pytest

from hwdisplay.displays.multilayer import MultilayerDisplay
from hwdisplay.metrics import psnr
from hwdisplay.rays import RayLattice
from hwdisplay.sampling import StratifiedSampler
from hwdisplay.scenes import open_scene
from hwdisplay.selection import choose_display
from hwdisplay.solvers import sart
from hwdisplay.synthesis import SynthesisOptions, synthesize

LATTICE = RayLattice(1, 32, 1, 256)
SCENE = "builtin:planes?views_y=9&views_x=9&height=24&width=24"


def never_rendered(index):
    return np.zeros(index.shape, dtype=bool)


def band_residual(index):
    """A residual concentrated on pixels 184-216 of :data:`LATTICE` (12.5 % of them)."""
    x = LATTICE.coords(index)[4]
    return np.where(np.abs(x - 200) < 16, 1.0, 1e-3)


def in_band(index):
    return float(np.mean(np.abs(LATTICE.coords(index)[4] - 200) < 16))


def test_observed_uniform_rays_set_the_first_allocation_and_count_as_the_uniform_share():
    early = np.sort(np.random.default_rng(0).choice(LATTICE.size, 800, replace=False))
    sampler = StratifiedSampler(LATTICE, 400, lambda i: np.isin(i, early), strata=(1, 1, 8, 1, 16), seed=3)
    sampler.observe(early)
    first = sampler.sample(band_residual, 2000)
    # α (K + R) - K over R: 0.6 · (800 + 2000) - 800 = 880 of the 2000 rays left stay proportional, α = 0.44
    assert sampler.uniform_share == pytest.approx(0.44)
    # the residual of the observed rays drives the first call, with more of it than α = 0.6 would give (about
    # 0.32 on this band: test_sampling's allocation test); a call with no residual yet is proportional (0.125)
    assert in_band(first.index) > 0.35
    assert not np.isin(first.index, early).any()
    plain = StratifiedSampler(LATTICE, 400, never_rendered, strata=(1, 1, 8, 1, 16), seed=3)
    assert in_band(plain.sample(band_residual, 2000).index) < 0.16 and plain.uniform_share == 0.6


def test_observed_rays_beyond_the_uniform_share_leave_none_of_it_and_observe_counts_once():
    early = np.arange(0, LATTICE.size, 3)
    sampler = StratifiedSampler(LATTICE, 400, lambda i: np.isin(i, early), strata=(1, 1, 8, 1, 16), seed=3)
    sampler.observe(early)
    sampler.observe(np.arange(10))  # only the first observation counts
    sampler.sample(band_residual, 1000)
    assert sampler.uniform_share == 0.0
    unbudgeted = StratifiedSampler(LATTICE, 400, never_rendered, strata=(1, 1, 8, 1, 16), seed=3)
    unbudgeted.observe(np.zeros(0, dtype=np.int64))
    unbudgeted.sample(band_residual, 10**6)
    assert unbudgeted.uniform_share == 0.6


def test_the_sampled_loop_observes_the_placement_rays(monkeypatch):
    scene = open_scene("builtin:planes?views_y=5&views_x=5&height=16&width=24")
    options = SynthesisOptions(method="adaptive", ray_budget=0.3, seed=0, evaluate="none")
    from hwdisplay.displays.dual_layer import DualLayerDisplay

    chosen = choose_display(scene, lambda depths, rank: DualLayerDisplay(scene.lattice, rank, tuple(depths)),
                            None, None, 3, options.solver_iterations, 0)
    early = chosen.display.initial_samples()
    seen = []
    observe = StratifiedSampler.observe
    monkeypatch.setattr(StratifiedSampler, "observe", lambda self, index: (seen.append(index), observe(self, index)))
    result = synthesize(scene, chosen.display, options)
    assert len(seen) == 1 and seen[0].size > 0 and np.isin(seen[0], early).all()
    assert not np.isin(seen[0], result.validation_index).any()
    assert result.scene.rays_rendered <= int(0.3 * scene.lattice.size)


def test_sart_subsets_follow_the_sample_density_and_full_keeps_them_all():
    assert sart.sampled_subsets(16, 1000, 1000, 81) == 16  # full
    assert sart.sampled_subsets(16, 150, 1000, 81) == 2  # 15 % of 9 x 9 views: 12 rays a pixel
    assert sart.sampled_subsets(16, 10, 1000, 81) == 1
    assert sart.sampled_subsets(16, 60, 1000, 1681) == 16  # 6 % of 41 x 41 views: 100 rays a pixel
    scene = open_scene(SCENE)
    total = scene.lattice.size
    display = MultilayerDisplay.for_scene(scene, 4)
    full = display.default_solver().set_samples(np.arange(total), scene.reference(np.arange(total)))
    assert full.design.bounds.size - 1 == display.subsets == 16
    sparse = np.sort(np.random.default_rng(0).choice(total, total // 10, replace=False))
    solver = display.default_solver().set_samples(sparse, scene.reference(sparse))
    assert solver.design.bounds.size - 1 == 16  # a placement's early solve: the display's subsets
    solver.sparse_subsets = True  # what the synthesis loop's sampled methods set
    assert solver.set_samples(sparse, scene.reference(sparse)).design.bounds.size - 1 == 2


def test_the_sampled_loop_deals_sart_into_density_subsets_and_full_into_all(monkeypatch):
    scene = open_scene(SCENE)
    rule = sart.sampled_subsets
    for method, budget in (("adaptive", 0.1), ("uniform", 0.1), ("full", None)):
        counts = []
        monkeypatch.setattr(sart, "sampled_subsets", lambda *a, seen=counts: seen.append(rule(*a)) or seen[-1])
        display = MultilayerDisplay.for_scene(scene, 4)
        synthesize(scene, display, SynthesisOptions(method=method, ray_budget=budget, seed=0, evaluate="none",
                                                    max_iterations=3))
        if method == "full":
            assert counts == []  # every ray: the display's 16 subsets
        else:
            assert counts and max(counts) <= 2


@pytest.mark.parametrize("kernels", ["numpy", "numba"])
def test_sparse_sart_on_density_subsets_generalises_at_least_as_well(monkeypatch, kernels):
    scene = open_scene(SCENE)
    lattice = scene.lattice
    sparse = np.sort(np.random.default_rng(0).choice(lattice.size, lattice.size // 10, replace=False))
    held = np.setdiff1d(np.arange(lattice.size), sparse)
    held_psnr = {}
    for rule in ("density", "every view group"):
        if rule != "density":
            monkeypatch.setattr(sart, "sampled_subsets", lambda subsets, rays, total, views: subsets)
        display = MultilayerDisplay.for_scene(scene, 4, kernels=kernels)
        solver = display.default_solver()
        solver.sparse_subsets = True
        solver.set_samples(sparse, scene.reference(sparse)).run(30)
        held_psnr[rule] = psnr(display.forward(held), scene.reference(held))
    assert held_psnr["density"] >= held_psnr["every view group"]
