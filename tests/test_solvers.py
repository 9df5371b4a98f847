"""The solvers apart from the displays (hwdisplay.solvers): each display names its default solver, a solver owns
its sample set, ``step()`` is one iteration of ``run``, weights go only to a weighted solver, and the solver
keeps the display's parameters where the display keeps them."""

from __future__ import annotations

import argparse

import numpy as np
import pytest

from hwdisplay.cli import build_parser, in_options
from hwdisplay.displays.backlight import Backlight
from hwdisplay.displays.dual_layer import DualLayerDisplay
from hwdisplay.displays.hdr import HDRDisplay, luminance
from hwdisplay.displays.multilayer import MultilayerDisplay
from hwdisplay.displays.pixel_sharing import PixelSharingDisplay
from hwdisplay.errors import InputError
from hwdisplay.scenes import open_scene
from hwdisplay.scenes.hdr import interior
from hwdisplay.solvers.base import Solver
from hwdisplay.solvers.lbfgsb import LBFGSB
from hwdisplay.solvers.multiplicative import MultiplicativeUpdates, multiplicative_ratio
from hwdisplay.solvers.sart import SART
from hwdisplay.solvers.sharing import SharingUpdates

PLANES = "builtin:planes?views_y=3&views_x=3&height=12&width=16"


def _layered(kind: str, kernels: str):
    scene = open_scene(PLANES)
    if kind == "dual-layer":
        display = DualLayerDisplay.for_scene(scene, rank=2, dtype=np.float64, kernels=kernels)
    else:
        display = MultilayerDisplay.for_scene(scene, 3, kernels=kernels)
    index = np.unique(np.random.default_rng(1).integers(0, scene.lattice.size, 300))
    return display, index, scene.reference(index)


def test_each_display_names_its_default_solver():
    scene = open_scene(PLANES)
    image = open_scene("builtin:edges?height=24&width=32")
    target = np.full((8, 8, 3), 0.5)
    pairs = [(DualLayerDisplay.for_scene(scene), MultiplicativeUpdates),
             (MultilayerDisplay.for_scene(scene, 3), SART),
             (PixelSharingDisplay(image.lattice), SharingUpdates),
             (HDRDisplay(target, Backlight.gaussian(8, 8, 2, 2)), LBFGSB)]
    for display, solver in pairs:
        made = display.default_solver()
        assert type(made) is solver and display.solver is solver and made.display is display
        assert isinstance(made, Solver) and made.design is None
    assert MultiplicativeUpdates.weighted and SART.weighted and not SharingUpdates.weighted and not LBFGSB.weighted
    assert not SharingUpdates.records_rejected and MultiplicativeUpdates.records_rejected


@pytest.mark.parametrize("kind", ["dual-layer", "multilayer"])
@pytest.mark.parametrize("kernels", ["numpy", "numba"])
def test_steps_are_the_iterations_of_run_bit_for_bit(kind, kernels):
    """Three ``step()`` calls leave the parameters exactly where ``run(3)`` does (on every path: a fused path
    runs its iterations in one pass)."""
    stepped, index, target = _layered(kind, kernels)
    ran, _, _ = _layered(kind, kernels)
    solver = stepped.default_solver().set_samples(index, target)
    for _ in range(3):
        solver.step()
    ran.default_solver().set_samples(index, target).run(3)
    for name, values in stepped.parameters().items():
        np.testing.assert_array_equal(values, ran.parameters()[name])


def test_a_solver_keeps_its_sample_set_between_runs():
    display, index, target = _layered("dual-layer", "numpy")
    solver = display.default_solver()
    assert solver.set_samples(index, target) is solver  # chained: default_solver().set_samples(…).run(n)
    design = solver.design
    solver.run(2)
    assert solver.design is design and solver.target is target
    assert design.rays == index.size and set(design.front) == set(display.layer_pixels(index)[0])


def test_weights_go_to_a_weighted_solver_only():
    image = open_scene("builtin:edges?height=24&width=32")
    solver = PixelSharingDisplay(image.lattice).default_solver()
    with pytest.raises(InputError, match="does not weight its samples; sampler stratified needs a weighted") as err:
        solver.set_samples(np.arange(4), np.zeros((4, 3)), np.ones(4))
    assert err.value.fields == ("sampler",)  # the library names the field; the command line writes it as an option
    synth = next(a for a in build_parser()._actions if isinstance(a, argparse._SubParsersAction)).choices["synth"]
    assert "does not weight its samples; --sampler stratified needs a weighted" in in_options(err.value, synth)
    display, index, target = _layered("multilayer", "numpy")
    with pytest.raises(InputError, match="sample weights must be"):
        display.default_solver().set_samples(index, target, -np.ones(index.size))


def test_the_hdr_solver_sets_the_leds_and_the_lcd_follows():
    target = interior(18, 32)
    target = np.minimum(target / np.quantile(luminance(target), 0.99), 1.0)
    display = HDRDisplay(target, Backlight.gaussian(18, 32, 3, 4), power=1e-3)
    start = display.leds.copy()
    index = np.arange(display.backlight.pixels)
    solver = display.default_solver().set_samples(index, None)
    before = solver.objective()
    solver.step()
    assert solver.objective() < before and not np.array_equal(display.leds, start)
    np.testing.assert_array_equal(display.lcd, display.lcd_for(target.reshape(-1, 3), display.backlight_image.ravel()))
    shown = (display.leakage + (1 - display.leakage) * display.lcd) * display.backlight_image.reshape(-1, 1)
    np.testing.assert_array_equal(display.forward(index), shown)  # f_ξ of ξ = (LEDs, LCD) alone


def test_the_multiplicative_ratio_keeps_pixels_nothing_reaches():
    ratio = multiplicative_ratio(np.array([2.0, 3.0, 1.0]), np.array([4.0, 0.0, 1e-13]))
    np.testing.assert_array_equal(ratio, [0.5, 1.0, 1.0])
