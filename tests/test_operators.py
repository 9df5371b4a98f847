"""The operator contract (hwdisplay.operators): every base operator and every display's Jacobian is adjoint to
round-off, the Jacobians match central differences of the displays' forward models, and every display's
default solver keeps the parameters within the display's bounds and, unregularised, never increases its
sampled objective with a step."""

from __future__ import annotations

import functools
from dataclasses import dataclass
from typing import Any

import numpy as np
import pytest
import toy_display
from descent import objective_trace

from hwdisplay import operators, registry
from hwdisplay.displays.backlight import Backlight
from hwdisplay.displays.dual_layer import DualLayerDisplay
from hwdisplay.displays.hdr import HDRDisplay, luminance
from hwdisplay.displays.layers import LayerStack
from hwdisplay.displays.multilayer import MultilayerDisplay
from hwdisplay.displays.pixel_sharing import PixelSharingDisplay
from hwdisplay.rays import RayLattice
from hwdisplay.scenes import open_scene
from hwdisplay.scenes.hdr import interior
from hwdisplay.temporal import TemporalFilter

#: Round-off of an adjoint in float64 (the measured mismatch is about 1e-17).
ROUND_OFF = 1e-12


@dataclass
class Case:
    """A display with a sample set: its target, its parameters as one array (what its Jacobian takes) and
    their bounds in that array (the display's own :attr:`bounds` hold for :meth:`parameters`)."""

    display: Any
    index: np.ndarray
    target: np.ndarray
    get: Any
    set: Any
    bounds: tuple[float, float]


def _dual_layer() -> Case:
    scene = open_scene("builtin:planes?views_y=3&views_x=3&height=12&width=16")
    display = DualLayerDisplay(scene.lattice, rank=2, regularization=0.0, dtype=np.float64, kernels="numpy")
    index = np.unique(np.random.default_rng(1).integers(0, scene.lattice.size, 400))

    def put(x):
        display.front[:], display.back[:] = x

    return Case(display, index, scene.reference(index), lambda: np.stack([display.front, display.back]), put,
                (0.0, 1.0))


def _dual_layer_animation_frame() -> Case:
    """An animation frame under the exp filter (Eq. 10): seen at its M subframe times, earlier frames adding a
    fixed carry."""
    case = _dual_layer()
    display, rank = case.display, case.display.rank
    carry = 0.05 * np.random.default_rng(6).random((display.lattice.size, 2, display.lattice.channels))
    display.set_temporal(TemporalFilter.parse("exp:0.02", rank).own_matrix(rank), lambda index: carry[index],
                         np.array([1.0, 0.5]))
    return case


def _multilayer() -> Case:
    scene = open_scene("builtin:planes?views_y=3&views_x=3&height=12&width=16")
    display = MultilayerDisplay.for_scene(scene, 3, kernels="numpy")
    index = np.unique(np.random.default_rng(2).integers(0, scene.lattice.size, 400))

    def put(x):
        display.attenuation[:] = x

    return Case(display, index, scene.reference(index), lambda: display.attenuation.copy(), put,
                (0.0, display.max_attenuation))


def _pixel_sharing() -> Case:
    scene = open_scene("builtin:edges?height=24&width=32")
    display = PixelSharingDisplay(scene.lattice, kernels="numpy")
    solver = display.default_solver()
    solver.prepass([np.arange(scene.lattice.size)], scene.reference)
    index = solver.companions(np.random.default_rng(3).choice(scene.lattice.size, 60, replace=False))
    target = scene.reference(index)
    solver.set_samples(index, target)  # opens the reached pixels (0.5) and sets step 1 there

    def put(x):
        display.front[0], display.front[1], display.back[:] = x

    return Case(display, index, target, lambda: np.stack([display.front[0], display.front[1], display.back]), put,
                (0.0, 1.0))


def _hdr() -> Case:
    target = interior(18, 32)
    target = np.minimum(target / np.quantile(luminance(target), 0.99), 1.0)
    display = HDRDisplay(target, Backlight.gaussian(18, 32, 3, 4))
    display.leds = 0.3 + 0.4 * np.random.default_rng(4).random(display.backlight.count)  # inside the bounds
    index = np.random.default_rng(5).choice(display.backlight.pixels, 200, replace=False)

    def put(x):  # the LED levels move, the LCD held (the model the Jacobian linearises)
        lcd = display.lcd
        display.leds = x
        display.lcd = lcd

    return Case(display, index, target.reshape(-1, 3)[index], lambda: display.leds.copy(), put, (0.0, 1.0))


def _registered(name: str) -> Case:
    """Any other registered display, made by its registry entry's ``construct`` on a small scene (an image for a
    display that shows one) with its default solver's pre-pass and ray groups; its parameters are not one array
    here (no central differences), its bounds its own."""
    entry = registry.get(name)
    spec = "builtin:edges?height=24&width=32" if entry.image_target else "builtin:planes?views_y=3&views_x=3" \
                                                                         "&height=12&width=16"
    scene = open_scene(spec)
    display = entry.get("construct")(scene)
    solver = display.default_solver()
    scale = display.target_scale(float(scene.reference(np.arange(scene.lattice.size)).max()))
    solver.prepass([np.arange(scene.lattice.size)], lambda i: scene.reference(i) * scale)
    index = np.unique(np.random.default_rng(12).integers(0, scene.lattice.size, 200))
    groups = solver.companions(index)
    index = index if groups is None else groups
    return Case(display, index, scene.reference(index) * scale, None, None, display.bounds)


#: The contract's cases by display: one for every display of the registry (:mod:`hwdisplay.registry`), an
#: animation frame of the dual-layer display (its temporal model), and the toy display of ``tests/toy_display.py``
#: (added as every display is: one module, one registry entry), registered for its cases.
CASES = {"dual-layer": _dual_layer, "dual-layer-animation": _dual_layer_animation_frame, "multilayer": _multilayer,
         "pixel-sharing": _pixel_sharing, "hdr": _hdr}
DISPLAYS = [*dict.fromkeys([*registry.names(None), *CASES, toy_display.NAME])]


def _emitted(case: Case) -> np.ndarray:
    """The display's forward model, in float64."""
    return np.asarray(case.display.forward(case.index), dtype=np.float64)


@pytest.fixture(params=DISPLAYS)
def case(request) -> Case:
    if request.param == toy_display.NAME and toy_display.NAME not in registry.names(None):
        registry.register(toy_display.ENTRY)
        request.addfinalizer(lambda: registry.unregister(toy_display.NAME))
    return CASES.get(request.param, functools.partial(_registered, request.param))()


def test_the_contract_covers_every_registered_display():
    assert set(registry.names(None)) <= set(DISPLAYS)
    assert {"dual-layer", "multilayer", "pixel-sharing", "hdr"} <= set(registry.names(None))


def test_each_displays_jacobian_is_adjoint_to_round_off(case):
    jacobian = case.display.linearize(case.index)
    if case.get is not None:
        assert jacobian.in_shape == case.get().shape
    assert jacobian.out_shape == case.target.shape
    assert operators.adjoint_mismatch(jacobian, seed=7) < ROUND_OFF


@pytest.mark.parametrize("name", list(CASES))
def test_each_displays_jacobian_matches_central_differences_of_its_forward_model(name):
    """On the displays whose case sets their parameters as one array (every built-in display)."""
    case = CASES[name]()
    jacobian = case.display.linearize(case.index)
    xi = case.get()
    step = np.random.default_rng(8).standard_normal(xi.shape)
    eps = 1e-2 / np.abs(step).max()
    case.set(xi + eps * step)
    ahead = _emitted(case)
    case.set(xi - eps * step)
    behind = _emitted(case)
    case.set(xi)
    difference = (ahead - behind) / (2 * eps)
    predicted = jacobian.forward(step)
    # exact for the bilinear and linear models; the multilayer's exponential is off by O(eps²), and its float32
    # forward model rounds at 6e-8 relative, 6e-8 / eps in the difference
    assert np.linalg.norm(difference - predicted) < 2e-3 * np.linalg.norm(predicted)


def test_each_displays_solver_keeps_its_bounds_and_never_increases_the_objective(case):
    solver = case.display.default_solver().set_samples(case.index, case.target)
    values = objective_trace(solver, 4, iterations=2)
    assert np.all(np.diff(values) <= 1e-9 * values[0])
    assert values[-1] < values[0]
    low, high = case.bounds
    xi = case.get() if case.get is not None else np.asarray(low)
    assert low <= xi.min() and xi.max() <= high
    low, high = case.display.bounds
    for name, values in case.display.parameters().items():
        assert np.all(np.isfinite(values)), name
        assert low * (1 - 1e-12) <= values.min() and values.max() <= high, name


def test_each_displays_solver_step_never_increases_the_objective(case):
    """One iteration at a time (``Solver.step``, scico's ``Optimizer.step``): every step lowers the sampled
    objective or keeps it, and together they lower it."""
    solver = case.display.default_solver().set_samples(case.index, case.target)
    values = [solver.objective()]
    for _ in range(5):
        solver.step()
        values.append(solver.objective())
    assert np.all(np.diff(values) <= 1e-9 * values[0])
    assert values[-1] < values[0]


def test_the_base_operators_are_adjoint_to_round_off():
    rng = np.random.default_rng(9)
    stack = LayerStack(RayLattice(3, 3, 8, 10, frames=1, channels=3), (0.7, -0.4))
    crossings = stack.crossings(rng.integers(0, stack.lattice.size, 300))
    backlight = Backlight.gaussian(12, 20, 3, 5)
    ops = [operators.gather(crossings[0], stack.pixels, (2, 3)), operators.gather(crossings[1], stack.pixels),
           operators.blur(backlight),
           operators.temporal(TemporalFilter.parse("exp:0.02", 3), 3, 12, (4, 3)),
           operators.temporal(TemporalFilter.parse("box:5", 3), 3, 7)]
    for op in ops:
        assert operators.adjoint_mismatch(op, seed=10) < ROUND_OFF, op.name


def test_the_base_operators_are_what_the_models_compute():
    """The gather reads the pixel each ray crosses; the blur is the backlight's image before the cut at 0;
    the temporal operator is Eq. 10's filter, frame 0 cycling before the first subframe."""
    backlight = Backlight.gaussian(12, 20, 3, 5)
    levels = np.random.default_rng(11).random(backlight.count)
    np.testing.assert_array_equal(np.maximum(operators.blur(backlight).forward(levels), 0.0), backlight.image(levels))
    box = operators.temporal(TemporalFilter.parse("box:2", 2), 2, 4)
    np.testing.assert_allclose(box.forward(np.array([1.0, 3.0, 5.0, 7.0])), [2.0, 2.0, 4.0, 6.0])
    scatter = operators.gather(np.array([2, 0, 2]), 4).adjoint(np.array([1.0, 10.0, 100.0]))
    np.testing.assert_array_equal(scatter, [10.0, 0.0, 101.0, 0.0])
    with pytest.raises(ValueError, match=r"gather: forward's input must have shape \(4,\), got \(3,\)"):
        operators.gather(np.array([2, 0, 2]), 4).forward(np.zeros(3))


def test_a_displays_jacobian_state_is_xi_in_the_jacobians_layout(case):
    """Where a display exposes ξ as one array (what camera-in-the-loop refinement updates), it has the
    Jacobian's input shape, lies within the bounds it names, and setting it back changes nothing."""
    state = case.display.jacobian_state()
    if state is None:
        return
    get, put, (low, high) = state
    xi = get()
    assert xi.shape == case.display.linearize(case.index).in_shape and xi.dtype == np.float64
    assert low <= xi.min() and xi.max() <= high
    before = case.display.forward(case.index)
    put(xi)
    np.testing.assert_array_equal(case.display.forward(case.index), before)


@pytest.mark.parametrize("name", ["dual-layer", "multilayer"])
def test_the_light_field_displays_refine_takes_expose_their_jacobian_state(name):
    assert CASES[name]().display.jacobian_state() is not None
