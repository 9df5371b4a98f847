"""The issue's measured claims, as tests (the benchmarks print the same comparisons as tables)."""

import numpy as np
import pytest

from hwdisplay.displays.dual_layer import DualLayerDisplay
from hwdisplay.displays.multilayer import MultilayerDisplay
from hwdisplay.scenes import open_scene
from hwdisplay.synthesis import SynthesisOptions, resolve, synthesize


def run(spec, **options):
    scene = open_scene(spec)
    return synthesize(scene, DualLayerDisplay.for_scene(scene), SynthesisOptions(**options))


def seeded(spec, seed, layers=None, **options):
    """One run with the display and the sampler seeded alike (a 4-layer stack if ``layers``)."""
    scene = open_scene(spec)
    display = (MultilayerDisplay.for_scene(scene, layers) if layers else DualLayerDisplay.for_scene(scene, seed=seed))
    return synthesize(scene, display, SynthesisOptions(seed=seed, **options))


#: The sampled runs on the 2D slice (Fig. 3/4): 500 new rays per iteration, 30 updates per step.
SLICE = {"samples_per_iteration": 500, "solver_iterations": 30, "sigma": 8.0, "max_iterations": 400,
         "evaluate": "final"}


@pytest.fixture(scope="module")
def full_slice():
    """Full on the 2D slice, seeds 0–2 (display seeded alike): 20 × 30 multiplicative updates."""
    return [seeded("builtin:slice2d", seed, method="full", solver_iterations=30, max_iterations=20,
                   evaluate="final") for seed in range(3)]


@pytest.fixture(scope="module")
def full_slice_psnr(full_slice):
    """Full's PSNR on the 2D slice, seeds 0–2."""
    return [r.psnr_db for r in full_slice]


@pytest.fixture(scope="module")
def stratified_slice_20():
    """Adaptive on the 2D slice from 20 % of the rays with the stratified sampler, seeds 0–2."""
    return [seeded("builtin:slice2d", seed, **STRATIFIED, **SLICE, ray_budget=0.2) for seed in range(3)]


def test_2d_slice_adaptive_within_half_a_db_of_full_with_a_fifth_of_the_rays_at_seed_0(full_slice,
                                                                                       stratified_slice_20):
    """Fig. 3/4: 256 views × 256 pixels; full solve 20 × 30 multiplicative updates. Measured at seed 0:
    28.79 against 28.82 dB at cb82665 (28.66 against 28.87 dB when first written). This holds for seed 0, not
    in expectation: over seeds 0–5 adaptive averages 0.57 dB below full at 20 % (per seed 28.08–28.66 dB), and
    0.39 dB below at 25 % (next test).

    ``adaptive`` on the dual-layer display samples with the stratified sampler by default
    (:func:`hwdisplay.synthesis.resolve`), so its run is seed 0 of :func:`stratified_slice_20`, and full's is
    seed 0 of :func:`full_slice` (the display and the sampler seeded with 0 by default): one solve each."""
    full, adaptive = full_slice[0], stratified_slice_20[0]
    scene = open_scene("builtin:slice2d")
    default = resolve(SynthesisOptions(method="adaptive"), DualLayerDisplay.for_scene(scene), scene.lattice.size)
    assert default.sampler == adaptive.options.sampler == "stratified" and adaptive.options.seed == 0
    assert adaptive.scene.rays_rendered <= 0.2 * adaptive.rays_total
    assert adaptive.psnr_db >= full.psnr_db - 0.5
    assert np.isin(adaptive.validation_index, adaptive.sample_index).sum() == 0


def test_2d_slice_adaptive_within_half_a_db_of_full_on_average_from_a_quarter_of_the_rays(full_slice_psnr):
    """The same claim averaged over seeds 0–2 (display and sampler seeded alike): measured 28.60 dB at
    25 % against full's 28.92 dB."""
    runs = [seeded("builtin:slice2d", seed, method="adaptive", **SLICE, ray_budget=0.25) for seed in range(3)]
    assert all(r.scene.rays_rendered <= 0.25 * r.rays_total for r in runs)
    assert np.mean([r.psnr_db for r in runs]) >= np.mean(full_slice_psnr) - 0.5


#: The built-in 4D scene sampled densely in angle (the default's ±1.5 px depth range over 41 × 41 views),
#: the paper's regime; small in space so that ``full`` runs in a test.
DENSE = "builtin:planes?views_y=41&views_x=41&height=24&width=32&depth=0.075"


def test_4d_scene_adaptive_within_half_a_db_of_full_with_a_tenth_of_the_rays():
    """Measured 24.30 dB at 10 % against full's 24.50 dB (the wall times are in ``benchmarks.compare``)."""
    full = run(DENSE, method="full", solver_iterations=30, max_iterations=6, evaluate="final")
    adaptive = run(DENSE, method="adaptive", samples_per_iteration=20_000, solver_iterations=30,
                   max_iterations=200, ray_budget=0.1, evaluate="final")
    assert adaptive.scene.rays_rendered <= 0.1 * adaptive.rays_total
    assert adaptive.psnr_db >= full.psnr_db - 0.5


def test_4d_scene_tomographic_stack_adaptive_within_half_a_db_of_full_with_15_percent_of_the_rays():
    """Sec. 5.1, 4 layers: measured 22.31 dB at 15 % against full's 22.64 dB (uniform: 22.60 dB)."""
    scene = open_scene(DENSE)
    full = synthesize(scene, MultilayerDisplay.for_scene(scene, 4),
                      SynthesisOptions(method="full", solver_iterations=10, max_iterations=3, evaluate="final"))
    scene = open_scene(DENSE)
    adaptive = synthesize(scene, MultilayerDisplay.for_scene(scene, 4),
                          SynthesisOptions(method="adaptive", samples_per_iteration=20_000, solver_iterations=10,
                                           max_iterations=200, ray_budget=0.15, evaluate="final"))
    assert adaptive.scene.rays_rendered <= 0.15 * adaptive.rays_total
    assert adaptive.psnr_db >= full.psnr_db - 0.5


# -- adaptive with the stratified sampler against uniform, at the same budget and number of solves -------------

#: ``adaptive`` with :class:`~hwdisplay.sampling.StratifiedSampler`; against ``uniform`` in the same batches
#: both render as many rays per iteration, so they solve as often.
STRATIFIED = {"method": "adaptive", "sampler": "stratified"}


def assert_ahead(spec, seeds, margin, layers=None, **options):
    """Stratified adaptive ahead of uniform by ``margin`` dB on every seed, with as many rays and no more solves
    (its coverage rays, ``--coverage``, come out of the same budget: it may reach it an iteration sooner)."""
    for seed in seeds:
        stratified = seeded(spec, seed, layers, **STRATIFIED, **options)
        uniform = seeded(spec, seed, layers, method="uniform", **options)
        assert stratified.scene.rays_rendered == uniform.scene.rays_rendered
        assert len(stratified.history) <= len(uniform.history)
        assert stratified.psnr_db > uniform.psnr_db + margin, seed


def test_2d_slice_stratified_adaptive_beats_uniform_at_the_same_budget():
    """10 % of the rays, seeds 0–2: measured +1.17, +1.61 and +0.87 dB (coverage rays for every layer pixel +1.19,
    +1.33, +0.95; ``--coverage 0`` +1.04, +1.48, +0.91; ``benchmarks.stratified`` runs 10 seeds)."""
    assert_ahead("builtin:slice2d", range(3), 0.2, **SLICE, ray_budget=0.1)


def test_2d_slice_stratified_adaptive_within_half_a_db_of_full_on_average_with_a_fifth_of_the_rays(
        full_slice_psnr, stratified_slice_20):
    """The issue's 2D claim in expectation (the Metropolis sampler meets it at seed 0 only): measured at
    20 %, seeds 0–2, 28.85 dB against full's 28.92 dB (coverage rays for every layer pixel 28.86, ``--coverage 0``
    28.89)."""
    runs = stratified_slice_20
    assert all(r.scene.rays_rendered <= 0.2 * r.rays_total for r in runs)
    assert np.mean([r.psnr_db for r in runs]) >= np.mean(full_slice_psnr) - 0.5


@pytest.mark.parametrize("seed", [0, 1])  # one test per seed: two workers share the claim's wall time
def test_4d_scene_stratified_adaptive_beats_uniform_at_the_same_budget(seed):
    """Dual-layer, 10 % of the rays in batches of 0.5 %: measured +0.131 and +0.133 dB at seeds 0 and 1 (18 solves
    against uniform's 19; with coverage rays for every layer pixel +0.114 and +0.110, without them +0.114 and
    +0.102 in 19)."""
    assert_ahead(DENSE, [seed], 0.03, samples_per_iteration=6450, solver_iterations=30, max_iterations=400,
                 ray_budget=0.1, evaluate="final")


@pytest.mark.parametrize("seed", [0, 1])
def test_4d_scene_tomographic_stack_stratified_adaptive_beats_uniform_at_the_same_budget(seed):
    """4 layers, SART, 6 % of the rays in batches of 0.5 % on the benchmark's 48 × 32 pixels (at 24 × 32 the
    difference is within the spread between seeds): measured +0.189 and +0.293 dB at seeds 0 and 1 (for every
    layer pixel +0.189 and +0.314; ``--coverage 0`` +0.184 and +0.258)."""
    assert_ahead("builtin:planes?views_y=41&views_x=41&height=32&width=48&depth=0.075", [seed], 0.08, layers=4,
                 samples_per_iteration=12_900, solver_iterations=10, max_iterations=400, ray_budget=0.06,
                 evaluate="final")
