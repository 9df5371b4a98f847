"""The dual-layer low-rank display (Eq. 8–9): geometry, updates and numerical extremes."""

import numpy as np
import pytest
from descent import objective_trace

from hwdisplay.displays.dual_layer import DualLayerDisplay
from hwdisplay.errors import InputError
from hwdisplay.metrics import psnr
from hwdisplay.rays import RayLattice

LATTICE = RayLattice(3, 5, 12, 16)
ALL = np.arange(LATTICE.size)


def solve(target, rank=3, depths=(0.5, -0.5), iterations=200, index=ALL, dtype=np.float32, lattice=LATTICE,
          regularization=1e-4):
    display = DualLayerDisplay(lattice, rank=rank, depths=depths, dtype=dtype, regularization=regularization)
    display.default_solver().set_samples(index, target).run(iterations)
    return display


def assert_valid(display):
    for layer in display.parameters().values():
        assert np.all(np.isfinite(layer)) and layer.min() >= 0 and layer.max() <= 1


def test_geometry_every_ray_crosses_both_layers_at_x_plus_d_nu():
    display = DualLayerDisplay(LATTICE, depths=(1.0, -2.0))
    assert display.margin == (2 * 1, 2 * 2)  # max |d| · max |ν|: 2 px · (3-1)/2 and (5-1)/2
    front, back = display.layer_pixels(ALL)
    _, vy, vx, y, x = LATTICE.coords(ALL)
    hl, wl = display.layer_shape
    assert np.array_equal(front % wl, x + 4 + 1.0 * (vx - 2))
    assert np.array_equal(back // wl, y + 2 - 2.0 * (vy - 1))
    assert front.max() < hl * wl and back.min() >= 0


def test_target_made_by_the_display_itself_is_recovered():
    truth = DualLayerDisplay(LATTICE, rank=2, seed=7)
    target = truth.forward(ALL)
    display = solve(target, rank=2, iterations=400, regularization=0)
    assert psnr(display.forward(ALL), target) > 35


@pytest.mark.parametrize("value", [0.0, 1.0, 0.37])
def test_black_white_and_constant_targets(value):
    target = np.full((LATTICE.size, 3), value, dtype=np.float32)
    display = solve(target)
    assert_valid(display)
    assert psnr(display.forward(ALL), target) > 40


@pytest.mark.parametrize("rank", [1, 16])
def test_rank_extremes_are_finite_bounded_and_fit(rank):
    target = np.random.default_rng(3).uniform(0, 1, (LATTICE.size, 3)).astype(np.float32)
    display = solve(target, rank=rank, iterations=50)
    assert_valid(display)
    assert display.layers()["front"].shape == (rank, *display.layer_shape, 3)
    mean_only = psnr(np.broadcast_to(target.mean(0), target.shape), target)
    assert psnr(display.forward(ALL), target) > mean_only  # it learned something beyond the mean


def test_single_sampled_ray_is_fit_and_nothing_else_changes():
    target = np.array([[0.2, 0.5, 0.9]], dtype=np.float32)
    display = DualLayerDisplay(LATTICE, seed=1)
    before = {k: v.copy() for k, v in display.parameters().items()}
    index = np.array([123])
    display.default_solver().set_samples(index, target).run(300)
    assert np.allclose(display.forward(index), target, atol=1e-3)
    changed = sum(int(np.sum(np.any(before[k] != v, axis=(0, 3)))) for k, v in display.parameters().items())
    assert changed == 2  # one front pixel and one back pixel: the solve is restricted to what it touches


def test_equal_layer_depths_reduce_to_a_2d_image():
    target = np.repeat(np.random.default_rng(5).uniform(0, 1, (1, 12 * 16, 3)), LATTICE.views, axis=0)
    target = target.reshape(-1, 3).astype(np.float32)  # every view sees the same flat image
    display = solve(target, depths=(0.0, 0.0), iterations=300)
    assert_valid(display)
    assert psnr(display.forward(ALL), target) > 35


def test_float32_and_float64_agree():
    target = DualLayerDisplay(LATTICE, rank=2, seed=9).forward(ALL)
    p32 = psnr(solve(target, iterations=60, dtype=np.float32).forward(ALL), target)
    p64 = psnr(solve(target, iterations=60, dtype=np.float64).forward(ALL), target)
    assert abs(p32 - p64) < 0.05


def test_unregularised_update_never_increases_sampled_objective():
    rng = np.random.default_rng(11)
    index = np.unique(rng.integers(0, LATTICE.size, 500))
    target = rng.uniform(0, 1, (index.size, 3))
    display = DualLayerDisplay(LATTICE, rank=3, regularization=0.0, dtype=np.float64)
    values = objective_trace(display.default_solver().set_samples(index, target), 40)
    assert np.all(np.diff(values) <= 1e-9 * values[0])
    assert values[-1] < 0.5 * values[0]


def test_targets_above_the_reach_stay_bounded():
    target = np.full((LATTICE.size, 3), 5.0)
    display = solve(target, iterations=20)
    assert_valid(display)
    assert np.allclose(display.forward(ALL), 1.0, atol=1e-3)  # the best it can do: fully open


@pytest.mark.parametrize("kwargs, message", [
    ({"rank": 0}, "rank"), ({"depths": (1.0, np.nan)}, "layer_depths"),
    ({"layer_scale": 0}, "layer_scale"), ({"regularization": -1}, "regularization"),
])
def test_nonsensical_display_options(kwargs, message):
    """The display names the field it refuses (the command line writes it as its option)."""
    with pytest.raises(InputError, match=f"^{message} ") as error:
        DualLayerDisplay(LATTICE, **kwargs)
    assert error.value.fields == (message,)


def test_half_resolution_layers():
    """Layers at half the target's resolution: a ray meets layer pixel ``rint((x + margin + d ν + ½) s - ½)``
    (Eq. 8 with the scale s = ½), so two target pixels share one layer pixel along each axis, and a view
    shifts the front and back layers' pixels in opposite directions."""
    display = DualLayerDisplay(LATTICE, layer_scale=0.5)
    assert display.margin == (1, 1) and display.layer_shape == (7, 9)  # (12 + 2, 16 + 2) / 2
    assert display.stack.depths == (0.5, -0.5)
    front, back = display.layer_pixels(ALL)
    assert front.max() < 63 and back.max() < 63
    pairs = [0, 1, 1, 2, 2, 3, 3, 4, 4, 5, 5, 6, 6, 7, 7, 8]
    front, back = display.layer_pixels(LATTICE.view_indices(0, 1, 2))  # the central view, ν = 0
    np.testing.assert_array_equal(front.reshape(12, 16) % 9, np.tile(pairs, (12, 1)))
    np.testing.assert_array_equal(front.reshape(12, 16) // 9, np.tile(pairs[:12], (16, 1)).T)
    np.testing.assert_array_equal(back, front)
    front, back = display.layer_pixels(LATTICE.view_indices(0, 0, 0))  # ν = (-1, -2): x ∓ 1 on the layers
    np.testing.assert_array_equal(front.reshape(12, 16)[0] % 9, np.repeat(np.arange(8), 2))
    np.testing.assert_array_equal(back.reshape(12, 16)[0] % 9, np.repeat(np.arange(1, 9), 2))


def weighted_and_repeated(display_class, seed=12):
    """A sample set with integer weights, and the same set with each ray repeated that many times."""
    rng = np.random.default_rng(seed)
    index = np.unique(rng.integers(0, LATTICE.size, 400))
    weights = rng.integers(1, 4, index.size).astype(np.float64)
    target = rng.uniform(0, 1, (index.size, 3))
    repeat = np.repeat(np.arange(index.size), weights.astype(int))
    return index, weights, target, index[repeat], target[repeat]


def test_ray_weights_are_the_values_of_the_mask_w_of_eq_9():
    # weight 2 on a ray is that ray sampled twice: numerators and denominators of Eq. 9 sum w_r · (…)
    index, weights, target, repeated, repeated_target = weighted_and_repeated(DualLayerDisplay)
    weighted = DualLayerDisplay(LATTICE, rank=3, dtype=np.float64)
    twice = DualLayerDisplay(LATTICE, rank=3, dtype=np.float64)
    solver = weighted.default_solver().set_samples(index, target, weights)
    solver.run(20)
    twice_solver = twice.default_solver().set_samples(repeated, repeated_target)
    twice_solver.run(20)
    np.testing.assert_allclose(weighted.front, twice.front, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(weighted.back, twice.back, rtol=1e-9, atol=1e-12)
    assert solver.objective() == pytest.approx(twice_solver.objective())
    unweighted = DualLayerDisplay(LATTICE, rank=3, dtype=np.float64)
    unweighted.default_solver().set_samples(index, target).run(20)
    assert not np.allclose(unweighted.front, weighted.front, atol=1e-6)


def test_weighted_unregularised_update_never_increases_the_weighted_objective():
    index, weights, target, _, _ = weighted_and_repeated(DualLayerDisplay, seed=13)
    display = DualLayerDisplay(LATTICE, rank=3, regularization=0.0, dtype=np.float64)
    values = objective_trace(display.default_solver().set_samples(index, target, weights * 0.37), 40)
    assert np.all(np.diff(values) <= 1e-9 * values[0]) and values[-1] < 0.5 * values[0]


@pytest.mark.parametrize("weights", [np.ones(3), np.array([1.0, -1.0, 1.0, 1.0]), np.array([1.0, np.nan, 1, 1])])
def test_bad_ray_weights_are_refused(weights):
    display = DualLayerDisplay(LATTICE, rank=2)
    with pytest.raises(InputError, match="sample weights"):
        display.default_solver().set_samples(np.arange(4), np.zeros((4, 3)), weights)
