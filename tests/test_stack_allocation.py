"""The multilayer stack's stratified sampler allocates rays by the linear-radiance error the PSNR measures, not by
ρ's log difference (issue 23, ``MultilayerDisplay.allocation_penalty``): a gain on a light field path-traced by
Mitsuba, and the paper's Metropolis chains (Algorithm 3) still following ρ."""

from __future__ import annotations

import numpy as np

from hwdisplay.displays.base import DisplayModel
from hwdisplay.displays.multilayer import MultilayerDisplay
from hwdisplay.scenes import open_scene
from hwdisplay.synthesis import SynthesisOptions, synthesize

CORNELL = "builtin:cornell?views_y=5&views_x=5&height=32&width=32&spp=8"


def stack_run(spec: str, by_log: bool, **options) -> float:
    """PSNR of an adaptive run of a 4-layer stack on ``spec``, its sampler following ρ instead where ``by_log``."""
    scene = open_scene(spec)
    display = MultilayerDisplay.for_scene(scene, 4)
    if by_log:
        display.allocation_penalty = display.penalty
    return synthesize(scene, display, SynthesisOptions(method="adaptive", evaluate="final", seed=0, **options)).psnr_db


def test_the_allocation_penalty_is_the_linear_squared_error() -> None:
    lattice = open_scene("builtin:planes?views_y=3&views_x=3&height=8&width=8").lattice
    display = MultilayerDisplay(lattice, (0.5, 0.0, -0.5))
    target = np.array([[0.5, 0.02, 1.0]])
    emitted = np.array([[0.4, 0.01, 1.0]])
    assert np.allclose(display.allocation_penalty(target, emitted), 0.1 ** 2 + 0.01 ** 2)
    assert np.allclose(display.allocation_penalty(target, emitted), DisplayModel.penalty(display, target, emitted))
    assert display.penalty(target, emitted)[0] > 0.4  # ρ: the dark channel's factor of 2 dominates


def test_the_stratified_stack_gains_on_a_rendered_cornell_box() -> None:
    """5 × 5 views of 32², 15 % of the rays, seed 0 (measured: 32.12 dB following ρ, 32.56 dB following the linear
    error; on the benchmark's 9 × 9 views of 128², seeds 0-2: 36.05 → 36.71 dB, full 36.75)."""
    assert stack_run(CORNELL, False, ray_budget=0.15) > stack_run(CORNELL, True, ray_budget=0.15) + 0.25


def test_the_metropolis_chains_still_follow_rho() -> None:
    spec = "builtin:planes?views_y=5&views_x=5&height=16&width=24"
    options = {"sampler": "metropolis", "ray_budget": 0.2}
    assert stack_run(spec, False, **options) == stack_run(spec, True, **options)
