"""Over-relaxed multiplicative updates with their safeguard (:mod:`hwdisplay.solvers.relaxation`), what ``full``
solves a still dual-layer frame with (issue 18: full's convergence stop in a third of 30 fixed iterations)."""

import numpy as np
import pytest

from hwdisplay.displays.dual_layer import DualLayerDisplay
from hwdisplay.scenes import open_scene
from hwdisplay.solvers.relaxation import PairObjective, over_relax

SPEC = "builtin:slice2d?views=48&width=64"


def solver_on_every_ray(relaxation, weights=None, regularization=0.0):
    scene = open_scene(SPEC)
    display = DualLayerDisplay.for_scene(scene, None, rank=3, seed=0, regularization=regularization)
    index = np.arange(scene.lattice.size)
    solver = display.default_solver().set_samples(index, scene.reference(index), weights)
    solver.relaxation = relaxation
    return solver


def test_over_relaxation_raises_the_factor_to_its_power_and_keeps_zeros_and_bounds():
    before = np.array([0.5, 0.5, 0.0, 0.9, 0.2])
    stepped = np.array([0.25, 0.6, 0.0, 1.0, 0.2])
    out = over_relax(stepped.copy(), before, 2.0)
    assert out == pytest.approx([0.125, 0.72, 0.0, 1.0, 0.2])  # (0.5)^2, (1.2)^2, 0 stays, clipped at 1, 1
    assert over_relax(stepped.copy(), before, 1.0) == pytest.approx(stepped)


@pytest.mark.parametrize("weighted, regularization", [(False, 0.0), (True, 1e-3)])
def test_the_pair_objective_is_eq5_up_to_its_constant(weighted, regularization):
    """Summed over ray pairs it is the solver's objective of Eq. 5 on every ray, less Σ W a², after solves."""
    rng = np.random.default_rng(0)
    scene = open_scene(SPEC)
    weights = rng.uniform(0.5, 2.0, scene.lattice.size) if weighted else None
    solver = solver_on_every_ray(1.0, weights, regularization)
    solver.run(3)
    design, display = solver.design, solver.display
    target = np.asarray(solver.target, dtype=np.float64)
    w = np.ones(target.shape[0]) if weights is None else weights
    constant = float(np.sum(w[:, None] * target * target))
    summed = np.zeros((design.pairs.by_front.weight.size, target.shape[1]))
    np.add.at(summed, design.pairs.of_ray, w[:, None] * target)
    pair = PairObjective(design.pairs.by_front, summed[design.pairs.by_front.order],
                         display.rank * display.regularization)
    k = display.rank * scene.lattice.channels
    front = display.front[design.front].reshape(-1, k)
    back = display.back[design.back].reshape(-1, k)
    assert pair(front, back) + constant == pytest.approx(solver.objective(), rel=1e-9)


def test_the_relaxed_solve_falls_monotonically_and_faster_than_eq9():
    """Measured on this slice: 60 relaxed updates lower the objective as far as 110 of plain Eq. 9."""
    trace = {}
    for relaxation in (1.0, 1.8):
        solver = solver_on_every_ray(relaxation)
        values = [solver.objective()]
        for _ in range(10):
            solver.run(10)
            values.append(solver.objective())
        trace[relaxation] = np.array(values)
    assert np.all(np.diff(trace[1.8]) <= 1e-9 * trace[1.8][:-1])  # the safeguard keeps it monotone
    assert trace[1.8][6] < trace[1.0][10], (trace[1.8], trace[1.0])
