"""The synthesis loop: stopping rules, accounting, memory, and the result it reports."""

import tracemalloc

import numpy as np
import pytest

from hwdisplay.displays.dual_layer import DualLayerDisplay
from hwdisplay.errors import InputError
from hwdisplay.metrics import chunked_psnr, psnr_standard_error
from hwdisplay.scenes import open_scene
from hwdisplay.solvers.multiplicative import MultiplicativeUpdates
from hwdisplay.synthesis import SynthesisOptions, synthesize

SMALL = "builtin:planes?views_y=5&views_x=5&height=24&width=32"


def run(spec=SMALL, **options):
    scene = open_scene(spec)
    display = DualLayerDisplay.for_scene(scene)
    return synthesize(scene, display, SynthesisOptions(**options))


def test_accounting_rendered_used_and_validation():
    result = run(method="adaptive", samples_per_iteration=1000, chain_length=10, max_iterations=4,
                 evaluate="every")
    s = result.summary()
    assert s["rays_rendered"] == result.scene.rays_rendered
    assert s["rays_used"] == result.sample_index.size <= s["rays_rendered"] - s["validation_rays"]
    assert not np.isin(result.sample_index, result.validation_index).any()  # held out of the solve
    assert [h["iteration"] for h in s["history"]] == [1, 2, 3, 4]
    rendered = [h["rays_rendered"] for h in s["history"]]
    assert rendered == sorted(rendered) and rendered[0] > s["validation_rays"]
    assert all(h["psnr_db"] is not None for h in s["history"])
    assert s["psnr_db"] == s["history"][-1]["psnr_db"]
    for key in ("display", "method", "scene", "seed", "rays_total", "psnr_estimate_db", "wall_s", "render_s",
                "sample_s", "optimize_s", "iterations"):
        assert key in s


def test_the_estimate_reports_its_standard_error_which_shrinks_with_more_validation_rays():
    errors = np.random.default_rng(0).exponential(0.01, size=(400, 3))
    expected = 10 / np.log(10) * errors.mean(axis=1).std(ddof=1) / 20 / errors.mean()
    assert psnr_standard_error(errors) == pytest.approx(expected)
    assert np.isnan(psnr_standard_error(np.zeros((10, 3)))) and np.isnan(psnr_standard_error(np.ones((1, 3))))
    spread = {}
    for rays in (256, 4096):
        s = run(method="uniform", samples_per_iteration=2000, max_iterations=3, validation_rays=rays,
                evaluate="final").summary()
        assert s["psnr_estimate_se_db"] == s["history"][-1]["psnr_estimate_se_db"] > 0
        assert abs(s["psnr_estimate_db"] - s["psnr_db"]) < 4 * s["psnr_estimate_se_db"]
        spread[rays] = s["psnr_estimate_se_db"]
    assert spread[4096] < 0.5 * spread[256]  # about 1/4: the standard error falls as 1/sqrt(n)


def test_ray_budget_is_never_exceeded():
    result = run(method="adaptive", samples_per_iteration=2000, max_iterations=50, ray_budget=0.2)
    assert result.stop_reason == "ray-budget"
    assert result.scene.rays_rendered <= 0.2 * result.rays_total


def test_target_psnr_stops_early():
    result = run(method="uniform", samples_per_iteration=2000, max_iterations=50, target_psnr=15.0)
    assert result.stop_reason == "target-psnr" and result.psnr_estimate_db >= 15.0
    assert len(result.history) < 50


def test_iteration_limit():
    result = run(method="uniform", samples_per_iteration=100, max_iterations=3)
    assert result.stop_reason == "max-iterations" and len(result.history) == 3


def test_full_renders_every_ray_once():
    result = run(method="full", solver_iterations=10, max_iterations=2, evaluate="final", validation_rays=4000)
    assert result.scene.rays_rendered == result.rays_total
    assert result.sample_index.size == result.rays_total
    assert abs(result.psnr_db - result.psnr_estimate_db) < 1.0
    # measured on the sample set, which holds every ray: the PSNR against the scene's own radiance
    display, reference = result.display, lambda index: result.scene.reference(index) * result.scale
    assert result.psnr_db == chunked_psnr(result.scene.lattice.chunks(), display.forward, reference,
                                          display.psnr_peak, display.squared_error)


def test_seeded_runs_are_identical():
    a = run(method="adaptive", samples_per_iteration=500, max_iterations=3, seed=5)
    b = run(method="adaptive", samples_per_iteration=500, max_iterations=3, seed=5)
    assert np.array_equal(a.sample_index, b.sample_index)
    assert np.array_equal(a.display.front, b.display.front)


def test_epsilon_zero_keeps_every_residual_and_the_run_improves():
    """ε = 0 (Algorithm 3, line 8): any ray with a residual may be moved to; the run stays finite, within
    bounds, and its estimate rises over the iterations."""
    result = run(method="adaptive", samples_per_iteration=200, max_iterations=4, epsilon=0.0)
    estimates = [h.psnr_estimate_db for h in result.history]
    assert np.all(np.isfinite(estimates)) and estimates[-1] > estimates[0] + 1
    for layer in result.display.parameters().values():
        assert np.all(np.isfinite(layer)) and layer.min() >= 0 and layer.max() <= 1


def test_a_single_sampled_ray_is_fitted_exactly():
    """A ray budget of 2 rays with 1 for validation leaves one ray in the solve: the chain's seed is
    rendered and recorded, and the layers reproduce that ray (within bounds)."""
    tiny = run("builtin:slice2d?views=2&width=2", method="adaptive", samples_per_iteration=1, chain_length=1,
               max_iterations=3, validation_rays=1, ray_budget=0.5)
    s = tiny.summary()
    assert (tiny.rays_total, s["rays_rendered"], s["rays_used"]) == (4, 2, 1)
    index = tiny.sample_index
    np.testing.assert_allclose(tiny.display.forward(index), tiny.scene.reference(index) * tiny.scale, atol=2e-3)
    for layer in tiny.display.parameters().values():
        assert np.all(np.isfinite(layer)) and layer.min() >= 0 and layer.max() <= 1


def test_adaptive_path_memory_scales_with_samples_not_the_lattice():
    """85 × 21 views of 840 × 525 pixels (787 M rays, 9.4 GB as dense RGB float32) in a few MB."""
    scene = open_scene("builtin:planes?views_y=21&views_x=85&height=525&width=840")
    display = DualLayerDisplay.for_scene(scene)
    tracemalloc.start()
    result = synthesize(scene, display, SynthesisOptions(method="adaptive", samples_per_iteration=20_000,
                                                         max_iterations=2, solver_iterations=2))
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    assert result.rays_total == 787_185_000
    assert peak < 200 * 2**20  # the layers (2 × 17 MB) and the samples, never the lattice
    assert result.scene.rays_rendered < 100_000


def test_stratified_memory_scales_with_the_strata_and_samples_not_the_lattice():
    """The paper-scale lattice again: 3.7 M strata of 4 × 4 views × 4 × 4 pixels hold a few numbers each."""
    scene = open_scene("builtin:planes?views_y=21&views_x=85&height=525&width=840")
    display = DualLayerDisplay.for_scene(scene)
    tracemalloc.start()
    result = synthesize(scene, display, SynthesisOptions(method="adaptive", sampler="stratified",
                                                         samples_per_iteration=20_000, max_iterations=2,
                                                         solver_iterations=2))
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    assert peak < 512 * 2**20  # an index over the lattice alone would be 6.3 GB
    # each iteration: the batch and half a batch of coverage rays (the sparse margins hold 272k under-covered pixels)
    assert result.sample_index.size == result.scene.rays_rendered - result.validation_index.size == 60_000


def test_stratified_adaptive_renders_uniform_batches_and_solves_with_stratum_weights(monkeypatch):
    weights = []
    prepare = MultiplicativeUpdates.prepare  # the dual-layer display's solver

    def spy(self, index, w=None):
        weights.append((index, w))
        return prepare(self, index, w)

    monkeypatch.setattr(MultiplicativeUpdates, "prepare", spy)
    result = run(method="adaptive", sampler="stratified", samples_per_iteration=1500, max_iterations=5,
                 strata=(2, 2, 4, 4), seed=3, coverage=0)  # the sampler's batches alone (no coverage rays)
    s = result.summary()
    rendered = [s["validation_rays"]] + [h["rays_rendered"] for h in s["history"]]
    assert np.all(np.diff(rendered) == 1500)  # as many new rays per iteration as uniform sampling
    assert s["rays_used"] == s["rays_rendered"] - s["validation_rays"]  # validation rays passed over
    assert s["options"]["sampler"] == "stratified" and s["options"]["strata"] == [2, 2, 4, 4]
    index, w = weights[-1]
    assert np.array_equal(index, result.sample_index) and w.mean() == pytest.approx(1.0) and w.std() > 0.05
    again = run(method="adaptive", sampler="stratified", samples_per_iteration=1500, max_iterations=5,
                strata=(2, 2, 4, 4), seed=3, coverage=0)
    assert np.array_equal(again.sample_index, result.sample_index)
    np.testing.assert_array_equal(again.display.front, result.display.front)


@pytest.mark.parametrize("options, field", [
    ({"method": "magic"}, "method"), ({"samples_per_iteration": 0}, "samples_per_iteration"),
    ({"ray_budget": 1.5}, "ray_budget"), ({"ray_budget": 0}, "ray_budget"),
    ({"max_iterations": -2}, "max_iterations"), ({"target_psnr": float("nan")}, "target_psnr"),
    ({"time_budget": 0}, "time_budget"), ({"sample_budget": 0}, "sample_budget"),
    ({"sample_budget": 2.0}, "sample_budget"),
    ({"sampler": "magic"}, "sampler"), ({"sampler": "stratified", "method": "full"}, "sampler"),
    ({"strata": (4, 4, 4)}, "strata"), ({"strata": (4, 4, 0, 4)}, "strata"), ({"uniform_share": -0.1}, "uniform_share"),
])
def test_nonsensical_options(options, field):
    """The library names the field and its value, not a command-line option (the command line maps fields to
    its options: tests/test_cli.py)."""
    with pytest.raises(InputError, match=field) as error:
        SynthesisOptions(**options).check()
    assert field in error.value.fields and "--" not in str(error.value)
    assert str(options[field]) in str(error.value) or "adaptive's sampler" in str(error.value)


def test_a_display_that_read_the_whole_target_is_measured_not_estimated():
    # pixel sharing reads every pixel in its pre-pass and solves whole blocks, which would take validation
    # pixels in: its PSNR is the exact one at every iteration, with --evaluate or without
    from hwdisplay.displays.pixel_sharing import PixelSharingDisplay

    scene = open_scene("builtin:edges?height=48&width=64")
    display = PixelSharingDisplay(scene.lattice)
    result = synthesize(scene, display, SynthesisOptions(samples_per_iteration=300, sample_budget=0.3,
                                                         max_iterations=20))
    assert result.psnr_db is not None and result.psnr_estimate_db == pytest.approx(result.psnr_db)
    assert all(h.psnr_estimate_se_db == 0 and h.psnr_db == h.psnr_estimate_db for h in result.history)
    assert "baseline_psnr_db" in result.evaluation and result.psnr_db > result.evaluation["baseline_psnr_db"]


def test_no_validation_rays_gives_no_estimate_and_a_zero_ray_estimate_is_nan():
    assert np.isnan(psnr_standard_error(np.zeros((0, 3))))
    result = run(validation_rays=0, max_iterations=2)
    assert result.validation_index.size == 0 and np.isnan(result.psnr_estimate_db)
    assert np.all(np.isfinite(result.display.front)) and result.stop_reason == "max-iterations"


def test_every_method_runs_on_a_subclass_of_the_one_loop():
    from hwdisplay.synthesis import METHODS
    from hwdisplay.synthesis_loop import LOOPS, SynthesisLoop

    assert set(LOOPS) == set(METHODS)
    assert all(issubclass(loop, SynthesisLoop) for loop in LOOPS.values())


def test_greedy_needs_a_display_with_a_closed_form_start_and_takes_no_budget():
    scene = open_scene(SMALL)
    with pytest.raises(InputError, match="closed-form start"):
        synthesize(scene, DualLayerDisplay.for_scene(scene), SynthesisOptions(method="greedy"))
    assert scene.rays_rendered == 0  # refused before any work
    with pytest.raises(InputError, match="greedy renders every ray"):
        SynthesisOptions(method="greedy", ray_budget=0.5).check()


def test_greedy_reads_every_ray_measures_once_and_leaves_the_start_unsolved():
    from hwdisplay.displays.backlight import Backlight
    from hwdisplay.displays.hdr import HDRDisplay
    from hwdisplay.scenes.lightfield import LightFieldScene

    image = np.random.default_rng(0).random((16, 24, 3)) ** 4
    display = HDRDisplay(image, Backlight.gaussian(16, 24, 2, 3))
    start = display.leds.copy()
    scene = LightFieldScene(image[None, None], "random")
    result = synthesize(scene, display, SynthesisOptions(method="greedy"))
    assert result.stop_reason == "closed-form" and len(result.history) == 1
    assert result.sample_index.size == scene.lattice.size == scene.rays_rendered
    np.testing.assert_array_equal(display.leds, start)
    assert np.isfinite(result.psnr_estimate_db)
