"""Over-relaxed multiplicative updates with their safeguard (:mod:`hwdisplay.solvers.relaxation`), what ``full``
solves a still dual-layer frame with (issue 18: full's convergence stop in a third of 30 fixed iterations)."""

import numpy as np
import pytest
from reference_safeguard import PairObjective, checked_each, over_relax

from hwdisplay.displays.dual_layer import DualLayerDisplay
from hwdisplay.scenes import open_scene
from hwdisplay.solvers.relaxation import KernelObjective, safeguarded

SPEC = "builtin:slice2d?views=48&width=64"


def solver_on_every_ray(relaxation, weights=None, regularization=0.0, spec=SPEC, rank=3, dtype=np.float32):
    scene = open_scene(spec)
    display = DualLayerDisplay.for_scene(scene, None, rank=rank, seed=0, regularization=regularization, dtype=dtype)
    index = np.arange(scene.lattice.size)
    solver = display.default_solver().set_samples(index, scene.reference(index), weights)
    solver.relaxation = relaxation
    return solver


def pair_aim(solver, weights):
    """``Σ W a`` of each ray pair of the solver's design, in the front layer's pair order."""
    pairs, target = solver.design.pairs, np.asarray(solver.target, dtype=np.float64)
    w = np.ones(target.shape[0]) if weights is None else weights
    summed = np.zeros((pairs.by_front.weight.size, target.shape[1]))
    np.add.at(summed, pairs.of_ray, w[:, None] * target)
    return summed[pairs.by_front.order]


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
    pair = PairObjective(design.pairs.by_front, pair_aim(solver, weights), display.rank * display.regularization)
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


def layers(solver):
    display, design = solver.display, solver.design
    k = display.rank * display.lattice.channels
    return display.front[design.front].reshape(-1, k), display.back[design.back].reshape(-1, k)


@pytest.mark.parametrize("weighted, regularization", [(False, 0.0), (True, 1e-3)])
def test_the_kernel_objective_is_the_numpy_one_to_round_off(weighted, regularization):
    """KernelObjective (numba, a sum per block of front pixels) against PairObjective (numpy), after solves."""
    scene = open_scene(SPEC)
    weights = np.random.default_rng(1).uniform(0.5, 2.0, scene.lattice.size) if weighted else None
    solver = solver_on_every_ray(1.0, weights, regularization)
    solver.run(3)
    by_front, aim = solver.design.pairs.by_front, pair_aim(solver, weights)
    tikhonov = solver.display.rank * solver.display.regularization
    kernel, reference = KernelObjective(by_front, aim, tikhonov), PairObjective(by_front, aim, tikhonov)
    front, back = layers(solver)
    assert kernel(front, back) == pytest.approx(reference(front, back), rel=1e-12)


@pytest.mark.parametrize("exponent", [1.8, 2.5])
def test_the_safeguard_takes_the_numpy_references_decisions_and_layers(exponent):
    """The objective measured on the next update's pass (kernel) and on its own after every update (numpy):
    the same updates taken back and the same layers, in runs of 10 updates (the last of each checked on its own
    pass) and of 1; at w = 2.5 over-relaxation overshoots and most updates are taken back."""
    for per_run in (10, 1):
        solvers = {}
        for name, check in (("kernel", safeguarded), ("numpy", checked_each)):
            solvers[name] = solver = solver_on_every_ray(exponent, regularization=1e-3)
            assert solver.safeguard is safeguarded  # the default
            solver.safeguard = check
            for _ in range(30 // per_run):
                solver.run(per_run)
        kernel, reference = solvers["kernel"], solvers["numpy"]
        assert kernel.rejected == reference.rejected
        assert (kernel.rejected > 15) == (exponent == 2.5), kernel.rejected
        for mine, theirs in zip(layers(kernel), layers(reference), strict=True):
            np.testing.assert_allclose(mine, theirs, rtol=0, atol=1e-6)


def test_the_safeguard_takes_the_numpy_references_decisions_at_rank_1_grey_float64_and_in_short_runs():
    """Rank 1, one channel, float64 layers: the kernel safeguard's layers and updates taken back are the numpy
    reference's after runs of 0, 1, 2 and 5 updates (a run's first update checked by its second, its last on its
    own pass, a run of 1 by that pass alone)."""
    for per_run in (0, 1, 2, 5):
        solvers = {}
        for name, check in (("kernel", safeguarded), ("numpy", checked_each)):
            solvers[name] = solver = solver_on_every_ray(2.5, regularization=1e-3, rank=1, dtype=np.float64,
                                                         spec=SPEC + "&channels=1")
            solver.safeguard = check
            for _ in range(2):
                solver.run(per_run)
        kernel, reference = solvers["kernel"], solvers["numpy"]
        assert kernel.display.lattice.channels == 1 and kernel.display.front.dtype == np.float64
        assert kernel.rejected == reference.rejected
        assert (kernel.rejected > 0) == (per_run > 0), kernel.rejected
        for mine, theirs in zip(layers(kernel), layers(reference), strict=True):
            np.testing.assert_allclose(mine, theirs, rtol=0, atol=1e-12)


def test_an_overshooting_relaxation_still_falls_monotonically():
    """w = 2.5 overshoots (most updates are taken back): the objective still never rises, update by update,
    and ends below where plain Eq. 9 ends after as many updates."""
    values = {}
    for relaxation in (1.0, 2.5):
        solver = solver_on_every_ray(relaxation, regularization=1e-3)
        trace = [solver.objective()]
        for _ in range(40):
            solver.run(1)
            trace.append(solver.objective())
        values[relaxation] = np.array(trace)
        if relaxation > 1:
            assert solver.rejected > 10
    assert np.all(np.diff(values[2.5]) <= 1e-9 * np.abs(values[2.5][:-1]))
    assert values[2.5][-1] < values[1.0][-1]


@pytest.mark.parametrize("mode", ["numpy", "kernel", None])
def test_a_safeguard_that_is_not_a_check_is_refused_and_the_check_kept(mode):
    """The old mode strings (and anything else not callable) are an error, not a fallback to some check."""
    solver = solver_on_every_ray(1.8)
    with pytest.raises(TypeError, match=r"^the safeguard is a check \(hwdisplay.solvers.relaxation.Check\), not "):
        solver.safeguard = mode
    assert solver.safeguard is safeguarded
