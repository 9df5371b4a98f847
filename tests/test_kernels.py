"""The fused numba kernels against the numpy reference path: the same layers after 100 updates on every display
(dual-layer still, weighted and temporal with a prior, float32 to 1e-5 relative and float64 to 1e-12; multilayer
SART weighted and not, and pixel sharing with both jumbles, which compute in float64 only, to 1e-10 per value;
the HDR display has no kernel path), the same forward model, and ``--kernels`` on the command line."""

import json
from pathlib import Path

import numpy as np
import pytest
from reference_safeguard import PairObjective, over_relax

from hwdisplay.cli import main
from hwdisplay.displays import kernels as fused
from hwdisplay.displays.dual_layer import DualLayerDisplay
from hwdisplay.displays.gl_kernels import context, device
from hwdisplay.displays.multilayer import MultilayerDisplay
from hwdisplay.displays.pixel_sharing import PixelSharingDisplay
from hwdisplay.errors import DeviceError, InputError
from hwdisplay.rays import RayLattice
from hwdisplay.scenes import open_scene
from hwdisplay.solvers.multiplicative import PairGroups

pytest.importorskip("numba")

LATTICE = RayLattice(3, 5, 12, 16)
ALL = np.arange(LATTICE.size)
#: Every other ray, each with a weight in [0, 2) and a tenth of them 0 (the stratified sampler's mask).
SAMPLES = ALL[::2]
_RNG = np.random.default_rng(11)
WEIGHTS = np.where(_RNG.uniform(size=SAMPLES.size) < 0.1, 0.0, _RNG.uniform(0, 2, SAMPLES.size))


def relative(a, b):
    """``‖a - b‖ / ‖a‖`` over all elements, in float64."""
    a, b = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    return float(np.linalg.norm(a - b) / np.linalg.norm(a))


def dual_layer(kernels, dtype, temporal, prior=True):
    # the target is made by another display of the family (rank 2) plus noise, not by the solver under test
    noise = np.random.default_rng(2).uniform(0, 0.2, (ALL.size, 3))
    target = DualLayerDisplay(LATTICE, rank=2, seed=7).forward(ALL) * 0.8 + noise
    display = DualLayerDisplay(LATTICE, rank=3, depths=(1.0, -0.5), dtype=dtype, kernels=kernels)
    if temporal:
        carry = np.random.default_rng(3).uniform(0, 0.2, (ALL.size, 2, 3))
        display.set_temporal(np.array([[0.5, 0.3, 0.2], [0.1, 0.4, 0.5]]), lambda i: carry[i], np.array([1.0, 2.0]))
    if temporal and prior:
        start = DualLayerDisplay(LATTICE, rank=3, depths=(1.0, -0.5), seed=5)
        display.set_prior(start.front, start.back, 3.0)
    display.default_solver().set_samples(SAMPLES, target[SAMPLES].astype(dtype), WEIGHTS).run(100)
    return display


@pytest.mark.parametrize("temporal", [False, True], ids=["still", "temporal+prior"])
def test_dual_layer_kernels_match_the_numpy_updates_over_100_iterations(temporal):
    """float64: the same layers to 1e-12. float32 (both paths store the layers in float32 and compute in
    float64): the same layers and emitted light field to 1e-5 relative after 100 updates of both layers."""
    exact = dual_layer("numpy", np.float64, temporal)
    assert relative(exact.forward(ALL), dual_layer("numba", np.float64, temporal).forward(ALL)) < 1e-12
    kernel64 = dual_layer("numba", np.float64, temporal)
    reference, kernel = dual_layer("numpy", np.float32, temporal), dual_layer("numba", np.float32, temporal)
    start = DualLayerDisplay(LATTICE, rank=3, depths=(1.0, -0.5), kernels="numpy")
    for name in ("front", "back"):
        assert relative(getattr(exact, name), getattr(start, name)) > 0.1  # the solve moved the layers
        assert relative(getattr(exact, name), getattr(kernel64, name)) < 1e-12
        assert getattr(reference, name).dtype == getattr(kernel, name).dtype == np.float32
        assert relative(getattr(reference, name), getattr(kernel, name)) <= 1e-5
    emitted = reference.forward(ALL)
    assert emitted.dtype == kernel.forward(ALL).dtype == np.float32
    assert relative(emitted, kernel.forward(ALL)) <= 1e-5
    assert kernel.default_solver().prepare(SAMPLES, WEIGHTS).pairs is not None
    assert reference.default_solver().prepare(SAMPLES, WEIGHTS).pairs is None


def assert_sums_kept_for_one_target_and_made_afresh_for_another(make_display, layers, first: np.ndarray) -> None:
    """Runs on one target with the kernel's kept sums give what runs with the sums made afresh give; a new
    target (another array) gives another result, the same as a solve set up on it from the start."""
    second = first[::-1].copy()

    def solve(*targets, reset):
        display = make_display()
        solver = display.default_solver()
        for target in targets:
            if reset or solver.design is None:
                solver.set_samples(SAMPLES, target, WEIGHTS)
            solver.target = target
            solver.run(3)
        return layers(display)

    np.testing.assert_array_equal(solve(first, first, reset=False), solve(first, first, reset=True))
    switched = solve(first, second, reset=False)
    np.testing.assert_array_equal(switched, solve(first, second, reset=True))
    assert relative(switched, solve(first, first, reset=True)) > 1e-3


def test_dual_layer_pair_targets_are_summed_again_for_a_new_target_or_sample_set():
    """The numba path sums the target over the ray pairs once and keeps it for later runs: runs on the same
    target give what one run gives, and a new target (another array) or sample set is summed afresh."""
    assert_sums_kept_for_one_target_and_made_afresh_for_another(
        lambda: DualLayerDisplay(LATTICE, rank=3, depths=(1.0, -0.5), kernels="numba"), lambda d: d.front,
        np.random.default_rng(8).uniform(0, 1, (SAMPLES.size, 3)).astype(np.float32))


def test_gl_device_says_no_gpu_on_a_software_renderer(gl, monkeypatch):
    monkeypatch.syspath_prepend(str(Path(__file__).resolve().parents[1]))  # benchmarks/ is in the checkout only
    from benchmarks.solver_speed import gl_device

    renderer, gpu = device()
    assert renderer == gl.info["GL_RENDERER"]
    software = any(name in renderer.lower() for name in ("llvmpipe", "softpipe", "swrast"))
    assert gpu is not software
    assert gl_device().endswith(", no GPU available") is software


@pytest.mark.parametrize("temporal", [False, True], ids=["still", "temporal+prior"])
def test_dual_layer_objective_kernel_matches_the_numpy_objective_on_the_same_layers(temporal):
    solved = dual_layer("numpy", np.float32, temporal)
    kernel = dual_layer("numba", np.float32, temporal)
    kernel.front[:], kernel.back[:] = solved.front, solved.back
    target = np.random.default_rng(6).uniform(0, 1, (SAMPLES.size, 3)).astype(np.float32)
    expected = solved.default_solver().set_samples(SAMPLES, target, WEIGHTS).objective()
    assert expected > 1.0
    assert kernel.default_solver().set_samples(SAMPLES, target, WEIGHTS).objective() == pytest.approx(expected,
                                                                                                      rel=1e-12)


def random_pairs(front_pixels=700, back_pixels=500, pairs=5000, seed=8):
    """Ray pairs on random layers, grouped by front pixel as the solver groups them (several parallel blocks of
    front pixels), with their summed weights and weighted targets ``(pairs, 3)``."""
    rng = np.random.default_rng(seed)
    mine, theirs = rng.integers(0, front_pixels, pairs), rng.integers(0, back_pixels, pairs)
    order, start = fused.group_rays(mine, front_pixels)
    by_front = PairGroups(order, start, theirs[order].astype(np.int32), rng.uniform(0.5, 4.0, pairs))
    front = rng.uniform(0.05, 1.0, (front_pixels, 9)).astype(np.float32)
    back = rng.uniform(0.05, 1.0, (back_pixels, 9)).astype(np.float32)
    front[:20] = 0.0  # pixels at 0 stay there under over-relaxation
    return by_front, rng.uniform(0.0, 3.0, (pairs, 3)), front, back


def step(front, back, by_front, aim, exponent, partial):
    """One still-frame step of the front layer (rank 3, RGB, Tikhonov 1e-3, no prior) on :func:`random_pairs`."""
    tikhonov = np.full(9, 3e-3, np.float32)
    fused.dual_layer_step(front, back, by_front.start, by_front.theirs, aim, by_front.weight,
                            np.full((3, 3), 1 / 3, np.float32), 3, True, tikhonov, np.zeros(9, np.float32), front,
                            np.array([exponent], np.float32), partial)


def test_dual_layer_step_measures_the_pair_objective_before_it_and_over_relaxes_as_numpy_does():
    """The data term the front step measures on its way is :func:`dual_layer_pair_data`'s on the layers before
    the step, bit for bit, and PairObjective's (numpy) to round-off; the step with w = 1.8 is the plain step
    over-relaxed by over_relax (numpy), to float32's last bit."""
    by_front, aim, front, back = random_pairs()
    blocks = fused.blocks(front.shape[0])
    assert blocks > 1
    standalone, measured = np.zeros(blocks), np.zeros(blocks)
    fused.dual_layer_pair_data(front, back, by_front.start, by_front.theirs, aim, by_front.weight, 3, standalone)
    reference = PairObjective(by_front, aim, 0.0)(front, back)
    assert abs(reference) > 1.0
    assert float(np.sum(standalone)) == pytest.approx(reference, rel=1e-12)
    relaxed, plain = front.copy(), front.copy()
    step(relaxed, back, by_front, aim, 1.8, measured)
    assert np.array_equal(measured, standalone)
    step(plain, back, by_front, aim, 1.0, np.zeros(0))
    assert relative(front, plain) > 0.01  # the step moved the layer
    expected = over_relax(plain.copy(), front, 1.8)
    np.testing.assert_allclose(relaxed, expected, rtol=3e-7, atol=0)
    assert np.all(relaxed[:20] == 0.0)
    assert relative(plain, relaxed) > 1e-3  # over-relaxation went further


def test_dual_layer_forward_kernel_is_eq_8_on_layers_written_by_hand():
    display = DualLayerDisplay(LATTICE, rank=2, kernels="numba")
    rng = np.random.default_rng(5)
    display.front[:] = rng.uniform(size=display.front.shape)
    display.back[:] = rng.uniform(size=display.back.shape)
    front, back = display.layer_pixels(ALL)
    by_hand = 0.5 * (display.front[front] * display.back[back]).sum(axis=1)
    np.testing.assert_allclose(display.forward(ALL), by_hand, rtol=1e-6)


@pytest.mark.parametrize("weighted", [False, True])
def test_sart_kernel_matches_the_numpy_sweeps_over_100_iterations(weighted):
    target = np.random.default_rng(4).uniform(0.01, 1, (ALL.size, 3))
    weights = WEIGHTS if weighted else None
    out = []
    for kernels in ("numpy", "numba"):
        display = MultilayerDisplay(LATTICE, (1.0, 0.3, -0.5, -1.0), subsets=4, kernels=kernels)
        display.default_solver().set_samples(SAMPLES, target[SAMPLES], weights).run(100)
        out.append(display)
    reference, kernel = out
    assert relative(reference.attenuation, np.full_like(reference.attenuation, np.log(2) / 4)) > 0.1
    np.testing.assert_allclose(kernel.attenuation, reference.attenuation, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(kernel.forward(ALL), reference.forward(ALL), rtol=1e-6)


def test_sart_bundle_targets_are_summed_again_for_a_new_target():
    """The SART kernel's bundle targets are kept between runs on one target, and made afresh for another."""
    assert_sums_kept_for_one_target_and_made_afresh_for_another(
        lambda: MultilayerDisplay(LATTICE, (1.0, 0.3, -0.5, -1.0), subsets=4, kernels="numba"),
        lambda d: d.attenuation, np.random.default_rng(9).uniform(0.01, 1, (SAMPLES.size, 3)))


@pytest.mark.parametrize("jumble,sparsity", [("tile", 0.0), ("mirror", 0.01)])
def test_pixel_sharing_kernel_matches_the_numpy_updates_over_100_iterations(jumble, sparsity):
    scene = open_scene("builtin:edges?height=48&width=64")
    out = []
    for kernels in ("numpy", "numba"):
        display = PixelSharingDisplay(scene.lattice, jumble=jumble, sparsity=sparsity, kernels=kernels)
        solver = display.default_solver()
        solver.prepass(scene.lattice.chunks(), scene.reference)
        index = solver.companions(np.arange(0, scene.lattice.size, 5))
        solver.set_samples(index, scene.reference(index)).run(100)
        out.append(display)
    reference, kernel = out
    assert np.ptp(reference.back[reference.back > 0]) > 0.1  # the edge image was fitted
    np.testing.assert_allclose(kernel.front, reference.front, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(kernel.back, reference.back, rtol=1e-10, atol=1e-12)


@pytest.fixture(scope="module")
def gl():
    """The headless GL 4.3 context the GL path runs on (llvmpipe here); skipped where there is none."""
    try:
        return context()
    except DeviceError as error:
        pytest.skip(str(error))


@pytest.mark.parametrize("temporal", [False, True], ids=["still", "temporal"])
def test_gl_compute_update_matches_the_numpy_updates_over_100_iterations(gl, temporal):
    reference = dual_layer("numpy", np.float32, temporal, prior=False)
    shader = dual_layer("gl", np.float32, temporal, prior=False)
    start = DualLayerDisplay(LATTICE, rank=3, depths=(1.0, -0.5), kernels="numpy")
    for name in ("front", "back"):
        assert relative(getattr(reference, name), getattr(start, name)) > 0.1
        assert relative(getattr(reference, name), getattr(shader, name)) < 1e-4
    assert relative(reference.forward(ALL), shader.forward(ALL)) < 1e-4


def test_gl_path_refuses_float64_a_prior_and_other_displays_by_name():
    with pytest.raises(InputError, match=r"^kernels gl computes in float32, not dtype float64$"):
        DualLayerDisplay(LATTICE, dtype=np.float64, kernels="gl")
    display = DualLayerDisplay(LATTICE, kernels="gl")
    with pytest.raises(InputError, match="^kernels gl solves without a prior"):
        display.set_prior(display.front, display.back, 1.0)
    with pytest.raises(InputError, match="^kernels gl solves the dual-layer display only; the multilayer display"):
        MultilayerDisplay(LATTICE, (0.5, -0.5), kernels="gl")


SCENE = "builtin:planes?views_y=3&views_x=3&height=16&width=20"


def test_cli_kernels_numpy_and_numba_give_the_same_result(tmp_path):
    psnr = {}
    for kernels in ("numpy", "numba"):
        out = tmp_path / kernels
        assert main(["synth", "--scene", SCENE, "--out", str(out), "--quiet", "--method", "full",
                     "--max-iterations", "3", "--layer-depths=0.15,-0.15", "--evaluate", "--kernels", kernels,
                     "--no-previews"]) == 0  # the PSNR in result.json is what is compared
        psnr[kernels] = json.loads((out / "result.json").read_text())["psnr_db"]
    assert psnr["numpy"] > 15 and abs(psnr["numpy"] - psnr["numba"]) < 1e-3


def test_cli_unknown_kernels_is_one_line_exit_2_and_nothing_written(tmp_path, capsys):
    assert main(["synth", "--scene", SCENE, "--out", str(tmp_path / "out"), "--quiet", "--kernels", "gpu"]) == 2
    assert capsys.readouterr().err == "hwdisplay synth: error: --kernels must be one of numpy, numba, gl, got 'gpu'\n"
    assert list(tmp_path.iterdir()) == []
