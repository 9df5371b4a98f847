"""The layers' smoothness prior of a sparse dual-layer solve (hwdisplay.priors, issue 23): GNMF's graph term in
Eq. 9's update, vanishing where every ray is sampled."""

import numpy as np
import pytest

from hwdisplay.displays.dual_layer import DualLayerDisplay
from hwdisplay.errors import InputError
from hwdisplay.priors import (
    SMOOTHNESS_AUTO,
    LayerSmoothness,
    default_smoothness,
    sample_deficit,
    touched_neighbour_mean,
)
from hwdisplay.scenes import open_scene
from hwdisplay.synthesis import SynthesisOptions, resolve

SCENE = "builtin:planes?views_y=5&views_x=5&height=16&width=24"


def roughness(layers: np.ndarray, shape: tuple[int, int]) -> float:
    """Mean squared difference of 4-neighbour layer pixels."""
    image = layers.reshape(*shape, -1).astype(np.float64)
    return float(np.mean(np.diff(image, axis=0) ** 2) + np.mean(np.diff(image, axis=1) ** 2))


def neighbour_mean(image: np.ndarray) -> np.ndarray:
    """The solve's neighbour mean of an ``(H, W, k)`` image, every pixel touched."""
    height, width, k = image.shape
    every = np.arange(height * width)
    flat = image.reshape(-1, k)
    return touched_neighbour_mean(flat, every, flat, (height, width)).reshape(image.shape)


def test_neighbour_mean_is_the_mean_of_the_four_neighbours_and_of_fewer_at_the_border():
    image = np.arange(12, dtype=np.float64).reshape(3, 4, 1)
    mean = neighbour_mean(image)[..., 0]
    assert mean[1, 1] == pytest.approx((1 + 9 + 4 + 6) / 4)
    assert mean[0, 0] == pytest.approx((1 + 4) / 2)
    assert mean[0, 2] == pytest.approx((1 + 3 + 6) / 3)
    assert np.allclose(neighbour_mean(np.full((5, 6, 2), 0.3)), 0.3)
    assert sample_deficit(100, 100) == 0.0 and sample_deficit(10, 100) == pytest.approx(0.9)


def solve(index, smoothness, kernels, iterations=30):
    scene = open_scene(SCENE)
    display = DualLayerDisplay(scene.lattice, 3, (0.5, -0.5), kernels=kernels)
    solver = display.default_solver()
    solver.smoothness = smoothness
    solver.set_samples(index, scene.reference(index)).run(iterations)
    return display, scene


@pytest.mark.parametrize("kernels", ["numpy", "numba"])
def test_every_ray_sampled_leaves_the_update_exactly_eq9(kernels):
    total = open_scene(SCENE).lattice.size
    every = np.arange(total)
    plain, _ = solve(every, None, kernels, 5)
    smoothed, _ = solve(every, LayerSmoothness(1.0), kernels, 5)
    np.testing.assert_array_equal(plain.front, smoothed.front)
    np.testing.assert_array_equal(plain.back, smoothed.back)


@pytest.mark.parametrize("kernels", ["numpy", "numba"])
def test_on_a_sparse_set_the_prior_smooths_the_layers_and_generalises(kernels):
    total = open_scene(SCENE).lattice.size
    sparse = np.sort(np.random.default_rng(0).choice(total, total // 20, replace=False))
    held = np.setdiff1d(np.arange(total), sparse)
    plain, scene = solve(sparse, None, kernels)
    smoothed, _ = solve(sparse, LayerSmoothness(4.0), kernels)
    for layer in ("front", "back"):
        assert roughness(getattr(smoothed, layer), smoothed.layer_shape) < 0.9 * roughness(getattr(plain, layer),
                                                                                           plain.layer_shape)
    error = {name: float(np.mean((d.forward(held) - scene.reference(held)) ** 2))
             for name, d in (("plain", plain), ("smoothed", smoothed))}
    assert error["smoothed"] < error["plain"]


def test_the_numba_and_numpy_paths_take_the_prior_alike():
    total = open_scene(SCENE).lattice.size
    sparse = np.sort(np.random.default_rng(1).choice(total, total // 10, replace=False))
    numba, _ = solve(sparse, LayerSmoothness(1.0), "numba", 10)
    numpy, _ = solve(sparse, LayerSmoothness(1.0), "numpy", 10)
    np.testing.assert_allclose(numba.front, numpy.front, rtol=1e-4, atol=1e-5)
    np.testing.assert_allclose(numba.back, numpy.back, rtol=1e-4, atol=1e-5)


@pytest.mark.parametrize("method, sampler, smoothness, expected", [
    ("adaptive", None, 1.0, True), ("adaptive", None, 0.0, False), ("adaptive", None, "auto", False),
    ("adaptive", "metropolis", 1.0, False),
    ("uniform", None, 1.0, False)])
def test_the_prior_is_taken_only_when_asked_and_never_by_the_paper_s_methods(method, sampler, smoothness, expected):
    scene = open_scene(SCENE)
    display = DualLayerDisplay(scene.lattice, 3, (0.5, -0.5))
    options = resolve(SynthesisOptions(method=method, sampler=sampler, ray_budget=0.1, smoothness=smoothness),
                      display, scene.lattice.size)
    prior = default_smoothness(options, display)
    assert isinstance(prior, LayerSmoothness) is expected
    assert not expected or prior.strength == smoothness
    display.set_prior(display.front, display.back, 1.0)  # an animation frame's: its own prior, no smoothness
    assert default_smoothness(options, display) is None


def test_the_default_chooses_on_held_out_rays_and_a_strength_out_of_range_is_refused():
    """``auto`` (the default) chooses the prior on held-out rays; 0 is off and a number above it fixed (both
    checked); anything else is an ``InputError`` naming the field."""
    assert SynthesisOptions().smoothness == SMOOTHNESS_AUTO
    for beta in (SMOOTHNESS_AUTO, 0.0, 0, 1.5):
        SynthesisOptions(smoothness=beta).check()
    for beta in (-1.0, float("nan"), float("inf"), "off", None):
        with pytest.raises(InputError, match=r"smoothness must be 'auto' or a finite number >= 0, got") as caught:
            SynthesisOptions(smoothness=beta).check()
        assert caught.value.fields == ("smoothness",)
