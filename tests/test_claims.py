"""The issue's measured claims, as tests (the benchmarks print the same comparisons as tables)."""

import numpy as np

from hwdisplay.displays.dual_layer import DualLayerDisplay
from hwdisplay.displays.multilayer import MultilayerDisplay
from hwdisplay.scenes import open_scene
from hwdisplay.synthesis import SynthesisOptions, synthesize


def run(spec, **options):
    scene = open_scene(spec)
    return synthesize(scene, DualLayerDisplay.for_scene(scene), SynthesisOptions(**options))


#: The sampled runs on the 2D slice (Fig. 3/4): 500 new rays per iteration, 30 updates per step.
SLICE = {"samples_per_iteration": 500, "solver_iterations": 30, "sigma": 8.0, "max_iterations": 400,
         "evaluate": "final"}


def test_2d_slice_adaptive_within_half_a_db_of_full_with_a_fifth_of_the_rays_at_seed_0():
    """Fig. 3/4: 256 views × 256 pixels; full solve 20 × 30 multiplicative updates. Measured at seed 0:
    28.66 against 28.87 dB. This holds for seed 0, not in expectation: over seeds 0–5 adaptive averages
    0.57 dB below full at 20 % (per seed 28.08–28.66 dB), and 0.39 dB below at 25 % (next test)."""
    full = run("builtin:slice2d", method="full", solver_iterations=30, max_iterations=20, evaluate="final")
    adaptive = run("builtin:slice2d", method="adaptive", ray_budget=0.2, **SLICE)
    assert adaptive.scene.rays_rendered <= 0.2 * adaptive.rays_total
    assert adaptive.psnr_db >= full.psnr_db - 0.5
    assert np.isin(adaptive.validation_index, adaptive.sample_index).sum() == 0


def test_2d_slice_adaptive_within_half_a_db_of_full_on_average_from_a_quarter_of_the_rays():
    """The same claim averaged over seeds 0–2 (display and sampler seeded alike): measured 28.60 dB at
    25 % against full's 28.92 dB."""
    psnr = {}
    for method, options in (("full", {"solver_iterations": 30, "max_iterations": 20, "evaluate": "final"}),
                            ("adaptive", {**SLICE, "ray_budget": 0.25})):
        runs = []
        for seed in range(3):
            scene = open_scene("builtin:slice2d")
            display = DualLayerDisplay.for_scene(scene, seed=seed)
            runs.append(synthesize(scene, display, SynthesisOptions(method=method, seed=seed, **options)))
        assert all(r.scene.rays_rendered <= 0.25 * r.rays_total for r in runs if method == "adaptive")
        psnr[method] = np.mean([r.psnr_db for r in runs])
    assert psnr["adaptive"] >= psnr["full"] - 0.5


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
