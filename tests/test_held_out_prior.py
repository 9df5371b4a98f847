"""The default adaptive dual-layer solve's held-out choice (hwdisplay.priors.HeldOutChoice, issue 23): each round
solved with no prior and with the layers' smoothness, the prior kept only where it lowers the error on the
validation rays beyond its standard error, the last round early-stopped on that error. Pinned on a light
field path-traced by Mitsuba (the checkers scene of benchmarks.rendered), which no code of the solve made."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from hwdisplay import priors
from hwdisplay.commands import arguments
from hwdisplay.displays.dual_layer import DualLayerDisplay
from hwdisplay.metrics import chunked_psnr
from hwdisplay.priors import (
    HELD_OUT_BLOCKS,
    HELD_OUT_LOCK,
    HELD_OUT_STRENGTH,
    HELD_OUT_TRIAL,
    SMOOTHNESS_AUTO,
    HeldOutChoice,
    _held_out_error,
    held_out_strength,
    touched_neighbour_mean,
)
from hwdisplay.scenes import open_scene
from hwdisplay.scenes.lightfield import LightFieldScene
from hwdisplay.synthesis import SynthesisOptions, resolve, synthesize

VIEWS, SIZE = 9, 32


@pytest.fixture(scope="module")
def checkers(tmp_path_factory) -> LightFieldScene:
    """9 × 9 views of 32² of three checkerboard planes, rendered by Mitsuba at 4 spp, as a light field."""
    from benchmarks.rendered import checkers_xml
    xml = Path(tmp_path_factory.mktemp("checkers")) / "checkers.xml"
    xml.write_text(checkers_xml(SIZE, SIZE))
    rendered = open_scene(f"{xml}?views_y={VIEWS}&views_x={VIEWS}&height={SIZE}&width={SIZE}&spp=4&baseline=0.01")
    values = np.concatenate([rendered.render(i) for i in rendered.lattice.chunks()])
    return LightFieldScene(values.reshape(VIEWS, VIEWS, SIZE, SIZE, 3), "checkers",
                           disparity=rendered.depth_range())


def _psnr(views: LightFieldScene, seed: int, smoothness: float | str = SMOOTHNESS_AUTO) -> float:
    """The default adaptive run at 10 % of the rays (``smoothness`` as given), layers at the content's range,
    against the whole target."""
    scene = LightFieldScene(views.views, views.name, disparity=views.depth_range())
    display = DualLayerDisplay.for_scene(scene, rank=3, seed=seed)
    result = synthesize(scene, display, SynthesisOptions(ray_budget=0.10, seed=seed, smoothness=smoothness))
    d = result.display
    return chunked_psnr(scene.lattice.chunks(), d.forward, lambda i: scene.reference(i) * result.scale, d.psnr_peak,
                        d.squared_error)


def test_the_held_out_choice_beats_plain_eq9_on_a_rendered_light_field(checkers) -> None:
    """Each seed of the default (``auto``) ahead of ``--smoothness 0``, the paper's plain solve of Eq. 9."""
    chosen = [_psnr(checkers, seed) for seed in (0, 1)]
    plain = [_psnr(checkers, seed, 0.0) for seed in (0, 1)]
    assert all(c > p + 0.01 for c, p in zip(chosen, plain, strict=True)), (chosen, plain)


def test_a_prior_that_changes_nothing_is_not_kept_and_the_plain_solve_stays(checkers, monkeypatch) -> None:
    """With every ray sampled the prior vanishes (its weight is the sampled share's deficit): the two candidates
    tie, the tie keeps no prior, and the layers are the plain solve's (one block of updates here; the rays
    measured on are a seventh of the set, which suffices for the rule)."""
    monkeypatch.setattr(priors, "HELD_OUT_BLOCKS", 1)
    scene = LightFieldScene(checkers.views, checkers.name, disparity=checkers.depth_range())
    index = np.arange(scene.lattice.size)
    target = scene.reference(index)
    layers = []
    for held_out in (True, False):
        display = DualLayerDisplay(scene.lattice, 3, (0.5, -0.5), seed=0)
        solver = display.default_solver()
        solver.set_samples(index, target)
        if held_out:
            assert HeldOutChoice(HELD_OUT_STRENGTH).round(solver, 5, index[::7], target[::7], last=True) is False
            assert solver.smoothness is None
        else:
            solver.run(5)
        layers.append((display.front.copy(), display.back.copy()))
    np.testing.assert_array_equal(layers[0][0], layers[1][0])
    np.testing.assert_array_equal(layers[0][1], layers[1][1])


@pytest.mark.parametrize("method, sampler, smoothness, expected", [
    ("adaptive", None, SMOOTHNESS_AUTO, HELD_OUT_STRENGTH), ("adaptive", None, 0.0, None),
    ("adaptive", None, 2.0, None),
    ("adaptive", "metropolis", SMOOTHNESS_AUTO, None), ("uniform", None, SMOOTHNESS_AUTO, None)])
def test_only_the_default_adaptive_run_chooses_on_held_out_rays(checkers, method, sampler, smoothness,
                                                                expected) -> None:
    display = DualLayerDisplay(checkers.lattice, 3, (0.5, -0.5))
    options = resolve(SynthesisOptions(method=method, sampler=sampler, ray_budget=0.1, smoothness=smoothness),
                      display, checkers.lattice.size)
    assert held_out_strength(options, display) == expected
    display.set_prior(display.front, display.back, 1.0)  # an animation frame: its own prior, no choice
    assert held_out_strength(options, display) is None


def neighbour_mean(image: np.ndarray) -> np.ndarray:
    """The reference, over the whole image by shifted slices, not the solve's sparse operator: the mean of each
    pixel's 4-neighbours of an ``(H, W, …)`` image, in float64 (a border pixel's over its 2 or 3)."""
    image = np.asarray(image, dtype=np.float64)
    total = np.zeros_like(image)
    degree = np.zeros(image.shape[:2] + (1,) * (image.ndim - 2))
    for axis in (0, 1):
        ahead = [slice(None)] * image.ndim
        behind = [slice(None)] * image.ndim
        ahead[axis], behind[axis] = slice(1, None), slice(None, -1)
        total[tuple(ahead)] += image[tuple(behind)]
        total[tuple(behind)] += image[tuple(ahead)]
        degree[tuple(ahead[:2])] += 1
        degree[tuple(behind[:2])] += 1
    return total / np.maximum(degree, 1)


def test_the_neighbour_mean_at_touched_pixels_is_the_whole_layer_s() -> None:
    """:func:`touched_neighbour_mean` (what the solve uses, work on the touched pixels only) against
    :func:`neighbour_mean` of the whole layer with the touched pixels' values written in."""
    rng = np.random.default_rng(3)
    height, width, k = 7, 9, 6
    stored = rng.random((height * width, k)).astype(np.float32)
    touched = np.sort(rng.choice(height * width, 25, replace=False))
    values = rng.random((touched.size, k)).astype(np.float32)
    image = stored.astype(np.float64)
    image[touched] = values
    expected = neighbour_mean(image.reshape(height, width, k)).reshape(-1, k)[touched]
    np.testing.assert_allclose(touched_neighbour_mean(stored, touched, values, (height, width)), expected,
                               rtol=1e-12)


def _counted(solver) -> list[int]:
    """The updates of each ``solver.run`` call from now on."""
    runs: list[int] = []
    run = solver.run

    def counted(iterations):
        runs.append(iterations)
        return run(iterations)

    solver.run = counted
    return runs


def test_a_candidate_kept_rounds_in_a_row_is_solved_alone_and_the_last_round_stops_early(checkers) -> None:
    """Once one candidate has won HELD_OUT_LOCK rounds in a row, a round solves it alone (one block, not a trial
    share per candidate and the rest); the last round goes on in blocks, at most HELD_OUT_BLOCKS, and ends no
    worse on the held-out rays than its first block left it."""
    scene = LightFieldScene(checkers.views, checkers.name, disparity=checkers.depth_range())
    sample = np.sort(np.random.default_rng(0).choice(scene.lattice.size, scene.lattice.size // 10, replace=False))
    held = np.setdiff1d(np.arange(0, scene.lattice.size, 11), sample)
    display = DualLayerDisplay(scene.lattice, 3, (0.5, -0.5), seed=0)
    solver = display.default_solver()
    solver.set_samples(sample, scene.reference(sample))
    runs = _counted(solver)
    choice = HeldOutChoice(HELD_OUT_STRENGTH, kept=[True, False] + [True] * (HELD_OUT_LOCK - 1))
    assert choice.locked() is None
    trial = round(HELD_OUT_TRIAL * 4)
    assert choice.round(solver, 4, held, scene.reference(held), last=False) is True  # compared, then the rest
    assert runs == [trial, trial, 4 - trial] and choice.locked() is True and solver.smoothness is not None
    runs.clear()
    assert choice.round(solver, 4, held, scene.reference(held), last=False) is True  # locked: the prior alone
    assert runs == [4]
    runs.clear()
    errors: list[float] = []
    run = solver.run
    solver.run = lambda n: (run(n), errors.append(float(_held_out_error(display, held, scene.reference(held)).mean())))
    choice.round(solver, 3, held, scene.reference(held), last=True)
    assert 2 <= len(runs) <= HELD_OUT_BLOCKS and len(errors) == len(runs)
    assert all(b < a for a, b in zip(errors[:-2], errors[1:-1], strict=True))  # every block but the last kept fell
    left = float(_held_out_error(display, held, scene.reference(held)).mean())
    assert left == pytest.approx(min(errors)) and left <= errors[0]
    assert HeldOutChoice(HELD_OUT_STRENGTH, kept=[False] * HELD_OUT_LOCK).locked() is False


def _rounds_as_last(monkeypatch, **options) -> tuple[list[bool], float]:
    """The ``last`` flag of each :meth:`HeldOutChoice.round` of the default adaptive run on ``builtin:slice2d``
    with ``options``, and the run's PSNR against the whole target."""
    flags: list[bool] = []
    round_ = HeldOutChoice.round

    def recorded(self, solver, iterations, validation, target, last):
        flags.append(last)
        return round_(self, solver, iterations, validation, target, last)

    monkeypatch.setattr(HeldOutChoice, "round", recorded)
    scene = open_scene("builtin:slice2d")
    result = synthesize(scene, DualLayerDisplay.for_scene(scene, None),
                        SynthesisOptions(method="adaptive", evaluate="final", **options))
    monkeypatch.setattr(HeldOutChoice, "round", round_)
    return flags, result.psnr_db


def test_a_run_that_stops_on_convergence_solves_every_round_as_its_last(monkeypatch) -> None:
    """With no budget the run ends on ``converged``, known only after a round's solve, so every round takes the
    last round's further blocks (it may be the layers returned); with a ray budget only the round that spends it.
    On slice2d that puts the held-out choice ahead of no prior (it was 0.37 dB behind when no round was solved
    as the last)."""
    flags, chosen = _rounds_as_last(monkeypatch)
    assert len(flags) > 1 and all(flags)
    budgeted, _ = _rounds_as_last(monkeypatch, ray_budget=0.05)
    assert budgeted[-1] and not any(budgeted[:-1]), budgeted
    _, plain = _rounds_as_last(monkeypatch, smoothness=0.0)
    assert chosen > plain, (chosen, plain)


def test_with_fewer_than_two_validation_rays_the_solve_is_plain_eq9() -> None:
    """One validation ray leaves the choice's standard error undefined (and an early stop on one ray is noise):
    no round is compared or early-stopped, and the layers are ``--smoothness 0``'s, bit for bit."""
    layers = []
    for smoothness in (SMOOTHNESS_AUTO, 0.0):
        scene = open_scene("builtin:slice2d")
        result = synthesize(scene, DualLayerDisplay.for_scene(scene, None),
                            SynthesisOptions(validation_rays=1, max_iterations=5, smoothness=smoothness))
        layers.append((result.display.front, result.display.back))
    np.testing.assert_array_equal(layers[0][0], layers[1][0])
    np.testing.assert_array_equal(layers[0][1], layers[1][1])


def test_the_command_line_takes_auto_or_a_number() -> None:
    """``--smoothness auto`` (the default), ``0`` (off) or ``BETA``; a word that is neither is a parser error."""
    import argparse

    parser = argparse.ArgumentParser()
    arguments.add_synthesis_options(parser)
    assert parser.parse_args([]).smoothness == SMOOTHNESS_AUTO
    assert parser.parse_args(["--smoothness", "AUTO"]).smoothness == SMOOTHNESS_AUTO
    assert parser.parse_args(["--smoothness", "0"]).smoothness == 0.0
    assert parser.parse_args(["--smoothness", "1.5"]).smoothness == 1.5
    with pytest.raises(argparse.ArgumentTypeError, match="expected auto or a number BETA >= 0, got 'off'"):
        arguments.smoothness("off")
