"""The issue's measured claims, as tests (the benchmarks print the same comparisons as tables)."""

import numpy as np

from hwdisplay.displays.dual_layer import DualLayerDisplay
from hwdisplay.displays.multilayer import MultilayerDisplay
from hwdisplay.scenes import open_scene
from hwdisplay.synthesis import SynthesisOptions, synthesize


def run(spec, **options):
    scene = open_scene(spec)
    return synthesize(scene, DualLayerDisplay.for_scene(scene), SynthesisOptions(**options))


def test_2d_slice_adaptive_within_half_a_db_of_full_with_a_fifth_of_the_rays():
    """Fig. 3/4: 256 views × 256 pixels; full solve 20 × 30 multiplicative updates."""
    full = run("builtin:slice2d", method="full", solver_iterations=30, max_iterations=20, evaluate="final")
    sampled = {"samples_per_iteration": 500, "solver_iterations": 30, "sigma": 8.0, "max_iterations": 200,
               "ray_budget": 0.2, "evaluate": "final"}
    adaptive = run("builtin:slice2d", method="adaptive", **sampled)
    uniform = run("builtin:slice2d", method="uniform", **sampled)
    assert adaptive.scene.rays_rendered <= 0.2 * adaptive.rays_total
    assert adaptive.psnr_db >= full.psnr_db - 0.5
    assert adaptive.psnr_db > uniform.psnr_db  # at the same ray budget
    assert np.isin(adaptive.validation_index, adaptive.sample_index).sum() == 0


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
