"""Work sized to the lattice and stops that say why (issue 18, item 2), and option values that begin with '-'
(item 7): the default batch, adaptive's own stop against full on a built-in scene and on an HCI folder of
8-bit PNGs written here with OpenCV, full's convergence stop against fixed iterations, ``target_reached``
with its reason in result.json and the summary line, ``--layer-depths -1,1``."""

import json

import cv2
import numpy as np
import pytest

from hwdisplay.cli import main
from hwdisplay.displays.dual_layer import DualLayerDisplay
from hwdisplay.scenes import open_scene
from hwdisplay.stops import FULL_SOLVER_ITERATIONS, FULL_TOLERANCE, SOLVER_ITERATIONS, placement_iterations
from hwdisplay.synthesis import SynthesisOptions, default_batch, default_strata, synthesize, validation_size

TINY = "builtin:planes?views_y=3&views_x=3&height=12&width=16"


def test_the_default_batch_and_strata_follow_the_lattice():
    assert default_batch(65_536) == 655  # builtin:slice2d: 1 %
    assert default_batch(8_000) == 500 and default_batch(300) == 300  # at least 500, never the whole lattice more
    assert default_batch(787_185_000) == 200_000  # paper scale: at most 200,000
    assert default_strata(1_354_752) == (4, 4, 4, 4)
    view_y, view_x, y, x = default_strata(787_185_000)
    assert 787_185_000 / (view_y * view_x * y * x) <= 1 << 16 and (view_y, view_x) == (4, 4)


def test_a_run_that_stops_by_itself_holds_out_enough_rays_for_its_stop():
    folder = 9 * 9 * 64 * 48  # benchmarks.stops' HCI folders
    budgeted = SynthesisOptions(ray_budget=0.25)
    assert validation_size(budgeted, folder) == folder // 100  # 1 %: 2488
    assert validation_size(SynthesisOptions(target_psnr=30.0), folder) == folder // 100
    assert validation_size(SynthesisOptions(), folder) == 4096  # no budget, no target: the slope's rays
    assert validation_size(SynthesisOptions(), 65_536) == 1310  # builtin:slice2d: at most 2 %
    assert validation_size(SynthesisOptions(), 1_354_752) == 13_547  # 1 % is more already
    assert validation_size(SynthesisOptions(validation_rays=100), folder) == 100  # as given
    assert validation_size(SynthesisOptions(method="full"), folder) == folder // 100
    assert validation_size(SynthesisOptions(method="greedy"), folder) == folder // 100
    assert validation_size(SynthesisOptions(method="uniform"), folder) == 4096  # stops by itself too
    assert validation_size(SynthesisOptions(time_budget=60.0), folder) == folder // 100
    assert validation_size(SynthesisOptions(sample_budget=0.2), folder) == folder // 100
    assert validation_size(SynthesisOptions(), 100) == 25  # tiny: the quarter cap, 2 % (2 rays) never lowers it
    assert validation_size(SynthesisOptions(), 10_000) == 256  # 2 % (200) under the 1 % rule's floor


def run(spec, method, depths=None, **options):
    scene = open_scene(spec)
    result = synthesize(scene, DualLayerDisplay.for_scene(scene, depths),
                        SynthesisOptions(method=method, evaluate="final", **options))
    return result, result.summary()


def srgb8(linear):
    """8-bit sRGB levels of linear values (IEC 61966-2-1), written here rather than by the project."""
    v = np.clip(linear, 0, 1)
    return np.round(255 * np.where(v <= 0.0031308, 12.92 * v, 1.055 * v ** (1 / 2.4) - 0.055)).astype(np.uint8)


def write_hci(folder, spec):
    """``spec``'s views as an HCI folder: 8-bit sRGB PNGs written by OpenCV and parameters.cfg."""
    scene = open_scene(spec)
    lat = scene.lattice
    folder.mkdir()
    (folder / "parameters.cfg").write_text(f"[extrinsics]\nnum_cams_x = {lat.views_x}\nnum_cams_y = {lat.views_y}\n")
    for v in range(lat.views):
        view = scene.reference(lat.view_indices(0, *divmod(v, lat.views_x))).reshape(lat.height, lat.width, 3)
        cv2.imwrite(str(folder / f"input_Cam{v:03d}.png"), srgb8(view)[:, :, ::-1])
    return str(folder)


@pytest.mark.parametrize("source", ["builtin:slice2d", "hci"])
def test_adaptive_stops_by_itself_within_a_quarter_of_the_rays_near_full(tmp_path, source):
    """Measured: slice2d (256 views x 256 px) 17 % of the rays, 0.35 dB under full; a 7 x 7-view HCI folder of
    32 x 24 px (layers at the content's depths, which the folder does not say) 14 %, 0.14 dB under."""
    planes = "builtin:planes?views_y=7&views_x=7&height=24&width=32"
    spec = write_hci(tmp_path / "hci", planes) if source == "hci" else source
    depths = open_scene(planes).depth_range() if source == "hci" else None
    adaptive, record = run(spec, "adaptive", depths)
    full, _ = run(spec, "full", depths)
    assert record["stop_reason"] == "converged" and record["target_reached"] is None
    assert record["options"]["sampler"] == "stratified"
    assert record["rays_rendered_fraction"] <= 0.25
    assert adaptive.psnr_db > full.psnr_db - 0.5, (adaptive.psnr_db, full.psnr_db)


def test_full_stops_when_the_objective_stops_falling():
    spec = "builtin:slice2d?views=96&width=96"
    fixed, fixed_record = run(spec, "full", tolerance=0.0, max_iterations=24)
    stopped, record = run(spec, "full", max_iterations=24)
    objective = [h["objective"] for h in fixed_record["history"]]
    assert fixed_record["stop_reason"] == "max-iterations" and len(objective) == 24
    assert np.all(np.diff(objective) <= 0)
    k = record["iterations"]
    assert record["stop_reason"] == "converged" and k < 24  # measured: 9 (of 40 over-relaxed updates each)
    assert record["options"]["solver_iterations"] == FULL_SOLVER_ITERATIONS
    # the stopped run is the fixed run's first k iterations, and stopped where the fall dropped under the tolerance
    assert [h["objective"] for h in record["history"]] == pytest.approx(objective[:k], rel=1e-6)
    assert (objective[k - 2] - objective[k - 1]) < FULL_TOLERANCE * objective[k - 2]
    assert (objective[k - 3] - objective[k - 2]) >= FULL_TOLERANCE * objective[k - 3]
    assert stopped.psnr_db > fixed.psnr_db - 0.05  # measured: 0.03 dB under


def test_full_places_its_layers_with_the_sampled_loops_solves_not_its_checks():
    # full's solver_iterations are the updates between checks of its stop (40); the early solves that choose the
    # layers keep 20 a round (40 chose a placement 9.5 dB worse on the rendered Cornell box of real_content)
    full = SynthesisOptions(method="full")
    assert full.solver_iterations == FULL_SOLVER_ITERATIONS and placement_iterations(full) == SOLVER_ITERATIONS
    assert placement_iterations(SynthesisOptions(method="full", solver_iterations=7)) == SOLVER_ITERATIONS
    assert placement_iterations(SynthesisOptions(method="adaptive", solver_iterations=7)) == 7
    assert placement_iterations(SynthesisOptions(method="adaptive")) == SOLVER_ITERATIONS


@pytest.mark.parametrize("extra, reason, words", [
    (["--max-iterations", "2"], "max-iterations", "--max-iterations ran out"),
    (["--ray-budget", "0.3"], "ray-budget", "the ray budget was spent"),
])
def test_a_missed_target_says_so_and_why(tmp_path, capsys, extra, reason, words):
    out = tmp_path / "out"
    assert main(["synth", "--scene", TINY, "--out", str(out), "--quiet", "--layer-depths", "0.5,-0.5",
                 "--target-psnr", "99", *extra]) == 0
    record = json.loads((out / "result.json").read_text())
    assert record["target_reached"] is False and record["stop_reason"] == reason
    assert f"(target 99.00 dB not reached: {words} (stop: {reason})) -> {out}" in capsys.readouterr().out


def test_a_reached_target_is_recorded(tmp_path, capsys):
    out = tmp_path / "out"
    assert main(["synth", "--scene", TINY, "--out", str(out), "--quiet", "--layer-depths", "0.5,-0.5",
                 "--target-psnr", "5"]) == 0
    record = json.loads((out / "result.json").read_text())
    assert record["target_reached"] is True and record["stop_reason"] == "target-psnr"
    assert "(stop: target-psnr)" in capsys.readouterr().out


@pytest.mark.parametrize("args", [["--layer-depths", "-1,1"], ["--layer-depths", "-1.0,+1"]])
def test_negative_option_values_parse_as_typed(tmp_path, args):
    out = tmp_path / "out"
    assert main(["synth", "--scene", TINY, "--out", str(out), "--quiet", "--max-iterations", "1", *args]) == 0
    assert json.loads((out / "result.json").read_text())["display_config"]["layer_depths"] == [-1.0, 1.0]


def test_a_negative_value_of_an_option_that_refuses_it_is_still_its_one_line_error(tmp_path, capsys):
    assert main(["synth", "--scene", TINY, "--out", str(tmp_path / "o"), "--quiet", "--seed", "-3"]) == 2
    assert capsys.readouterr().err == "hwdisplay synth: error: --seed must be an integer >= 0, got -3\n"
    assert not (tmp_path / "o").exists()


def test_a_warning_is_its_one_stderr_line_in_every_in_process_run_and_reaches_the_callers_filters(tmp_path,
                                                                                                     capsys):
    """The same warning twice in one process (a warning's once-per-place registry would hide the second) is
    each run's one stderr line; an in-process caller gets it as a warning too."""
    args = ["synth", "--scene", TINY, "--quiet", "--max-iterations", "1", "--layer-depths", "-1,1"]
    for run in range(2):
        with pytest.warns(UserWarning, match="--layer-depths -1,1 disagrees") as caught:
            assert main([*args, "--out", str(tmp_path / f"out{run}")]) == 0
        err = capsys.readouterr().err.splitlines()
        assert len(caught) == 1 and err == [f"hwdisplay: warning: {caught[0].message}"]


def test_the_stopping_rules_fire_in_order_and_converged_compares_the_gain_with_its_noise():
    from hwdisplay import stops

    options = SynthesisOptions(target_psnr=30.0, ray_budget=0.5, time_budget=10.0)
    assert stops.stop_reason(options, 31.0, 60, 5, 50, 100, 20.0) == "target-psnr"
    assert stops.stop_reason(options, 20.0, 50, 5, 50, 100, 20.0) == "ray-budget"
    assert stops.stop_reason(options, 20.0, 10, 5, 50, 100, 20.0) == "time-budget"
    assert stops.stop_reason(options, 20.0, 10, 5, 50, 100, 1.0) == ""
    full = SynthesisOptions(method="full")
    assert stops.converged(full, [1.0, 0.9999], [], []) == "converged"
    assert stops.converged(full, [1.0, 0.5], [], []) == ""
    rng = np.random.default_rng(0)
    before = 0.01 + rng.random(500) * 0.01
    halved = [before, before * 0.8, before * 0.6, before * 0.5]  # 3 dB over PATIENCE iterations, on every ray
    noise = [before] * (stops.SLOPE_WINDOW - 1) + [before + 1e-4 * rng.standard_normal(500)]
    shares = 0.01 * np.arange(1, stops.SLOPE_WINDOW + 1)
    adaptive = SynthesisOptions()
    assert stops.converged(adaptive, [], halved, shares[:len(halved)]) == ""
    assert stops.converged(adaptive, [], noise, shares) == "converged"
    assert stops.converged(adaptive, [], noise[:stops.PATIENCE], shares[:stops.PATIENCE]) == ""  # too few to tell


def test_converged_stops_when_the_estimate_gains_less_than_its_least_rate_per_share_of_the_rays():
    """A gain of 0.06 dB per 1 % of the rays rendered goes on and one of 0.04 stops (both far beyond their noise:
    every ray's error falls alike); the slope is fitted over the last SLOPE_WINDOW iterations, so one jump among
    them does not hide a flat run, and a share that does not grow gives no rate."""
    from hwdisplay import stops

    rng = np.random.default_rng(1)
    base, shares = 0.01 + 0.01 * rng.random(800), 0.10 + 0.01 * np.arange(stops.SLOPE_WINDOW)
    adaptive = SynthesisOptions()

    def run(rates_db):
        return [base * 10 ** (-gain / 10) for gain in np.cumsum(np.r_[0.0, rates_db])]

    assert stops.converged(adaptive, [], run([0.06] * 4), shares) == ""
    assert stops.converged(adaptive, [], run([0.04] * 4), shares) == "converged"
    assert abs(stops.gain_per_share(run([0.04] * 4), shares) - 0.04) < 1e-9
    assert stops.converged(adaptive, [], run([0.0, 0.0, 0.12, 0.0]), shares) == "converged"  # one jump of 0.12 dB
    assert stops.converged(adaptive, [], run([0.04] * 4)[1:], shares[1:]) == ""  # too few for a slope
    assert stops.gain_per_share(run([0.04] * 4), np.full(stops.SLOPE_WINDOW, 0.1)) == np.inf
    assert stops.converged(SynthesisOptions(ray_budget=0.5), [], run([0.0] * 4), shares) == ""  # the budget's rule
