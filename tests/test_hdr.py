"""HDR dual modulation (Sec. 5.4, Eq. 11-12): the backlight operator, the solvers, extremes, animations, CLI."""

from __future__ import annotations

import json

import numpy as np
import pytest
from descent import objective_trace

from hwdisplay.cli import main
from hwdisplay.displays.backlight import Backlight, gaussian_psf, grid_positions
from hwdisplay.displays.hdr import HDRDisplay, greedy_leds, luminance
from hwdisplay.errors import InputError
from hwdisplay.hdr import open_hdr_target, run_hdr, walking_led
from hwdisplay.io.images import read_exr, read_png_levels, write_exr
from hwdisplay.scenes.hdr import comet, interior
from hwdisplay.synthesis import SynthesisOptions

SIGMA = (0.0, 0.0, 0.0, 3.0, 3.0)


def _options(method: str, budget: float | None = 0.25, iterations: int = 20, per_iteration: int = 1000):
    return SynthesisOptions(method=method, samples_per_iteration=per_iteration, max_iterations=iterations,
                            solver_iterations=20, ray_budget=budget if method != "full" else None, sigma=SIGMA)


def _still(target: np.ndarray, leds: tuple[int, int], method: str, **kw):
    from hwdisplay.hdr import HDRTarget, make_backlight

    t = HDRTarget(target[None].astype(np.float64), 1.0, "test")
    backlight = make_backlight(target.shape[0], target.shape[1], leds)
    return run_hdr(t, backlight, method, options=_options(method, **kw)).frames[0]


# --- the operator H -------------------------------------------------------------------------------------

@pytest.mark.parametrize("rows, cols", [(1, 1), (3, 5), (24, 40)])
def test_backlight_rows_match_the_fft_and_adjoint(rows, cols):
    b = Backlight.gaussian(24, 40, rows, cols, 0.8)
    rng = np.random.default_rng(0)
    levels = rng.random(b.count)
    image = b.image(levels)
    np.testing.assert_allclose(b.rows(np.arange(b.pixels)) @ levels, image.ravel(), atol=1e-9)
    g = rng.random((24, 40))
    assert np.isclose((image * g).sum(), levels @ b.adjoint(g))
    assert np.isclose(b.image(np.ones(b.count)).max(), 1.0)  # full white is 1


def test_backlight_rejects_bad_geometry():
    with pytest.raises(InputError, match="outside"):
        Backlight(10, 10, np.array([[0, 0], [10, 3]]), gaussian_psf(1.0, 3))
    with pytest.raises(InputError, match="odd"):
        Backlight(10, 10, grid_positions(2, 2, 10, 10), np.ones((4, 4)))
    with pytest.raises(InputError, match="finer"):
        grid_positions(20, 2, 10, 10)


def test_objective_gradient_matches_finite_differences():
    target = interior(36, 64)
    target = np.minimum(target / np.quantile(luminance(target), 0.99), 1.0)
    b = Backlight.gaussian(36, 64, 4, 8)
    d = HDRDisplay(target, b, lcd_bits=8, power=1e-3, smooth=1e-2, temporal=0.1)
    d.set_previous(b.image(np.full(b.count, 0.3)))
    rng = np.random.default_rng(1)
    x = 0.2 + 0.6 * rng.random(b.count)
    for index in (np.arange(b.pixels), rng.choice(b.pixels, 500, replace=False)):
        solver = d.default_solver().set_samples(index, None)
        value, grad = solver.value_and_gradient(x)
        step = 1e-7 * rng.standard_normal(b.count)
        assert solver.value_and_gradient(x + step)[0] - value == pytest.approx(grad @ step, rel=1e-3)


def test_the_led_solve_never_increases_the_sampled_objective():
    """Each L-BFGS-B call on Eq. 12 (data term, rounding error and Γ) starts from the current LED levels and
    ends no higher, on a sample of pixels as on the whole image."""
    target = interior(36, 64)
    target = np.minimum(target / np.quantile(luminance(target), 0.99), 1.0)
    b = Backlight.gaussian(36, 64, 4, 8)
    rng = np.random.default_rng(2)
    for index in (np.arange(b.pixels), rng.choice(b.pixels, 500, replace=False)):
        d = HDRDisplay(target, b, lcd_bits=8, power=1e-3, smooth=1e-2)
        values = objective_trace(d.default_solver().set_samples(index, None), 5, iterations=3)
        assert np.all(np.diff(values) <= 1e-12)
        assert values[-1] < 0.9 * values[0]


# --- claims on real HDR content ---------------------------------------------------------------------------

@pytest.mark.slow
def test_adaptive_reaches_full_with_a_quarter_of_the_pixels_and_beats_greedy():
    image = interior(135, 240)
    target = np.minimum(image / np.quantile(luminance(image), 0.99), 1.0)
    y = luminance(image)
    assert y.max() / y.min() > 1e4  # high dynamic range content
    full = _still(target, (16, 9), "full", iterations=10)
    adaptive = _still(target, (16, 9), "adaptive")
    assert adaptive["pixels_used_fraction"] <= 0.25
    assert adaptive["psnr_db"] >= full["psnr_db"] - 0.3
    assert adaptive["psnr_db"] > adaptive["psnr_greedy_db"] + 2.0
    assert adaptive["relative_error"] < adaptive["relative_error_greedy"]


# --- numerical extremes -------------------------------------------------------------------------------------

def test_all_black_and_all_white():
    # (768 pixels: a quarter would all go to the 192 validation pixels, so the budget is half)
    black = _still(np.zeros((24, 32, 3)), (4, 3), "adaptive", iterations=3, budget=0.5)
    assert black["psnr_db"] == float("inf") and black["backlight_power"] == 0.0
    white = _still(np.ones((24, 32, 3)), (4, 3), "adaptive", iterations=3, budget=0.5)
    # every LED at full drive: white is reached wherever the all-on backlight reaches 1 (the edges fall off)
    assert white["backlight_power"] > 0.99 and np.isfinite(white["psnr_db"])
    assert white["psnr_db"] >= white["psnr_greedy_db"] - 1e-9


def test_single_bright_pixel_at_a_million(tmp_path):
    image = np.full((32, 48, 3), 0.01, np.float32)
    image[10, 20] = 1e6
    write_exr(tmp_path / "spot.exr", image)
    target = open_hdr_target([str(tmp_path / "spot.exr")])
    assert target.frames.max() == 1.0 and 0 < target.clipped < 0.01  # the spot clips at full white
    b = Backlight.gaussian(32, 48, 3, 4)
    d = HDRDisplay(target.frames[0], b)
    assert d.leds.max() == 1.0  # the greedy start lights the spot's LED fully
    frame = run_hdr(target, b, "adaptive", options=_options("adaptive", iterations=5, per_iteration=200)).frames[0]
    assert np.isfinite(frame["psnr_db"]) and frame["psnr_db"] >= frame["psnr_greedy_db"]


@pytest.mark.parametrize("leds", [(1, 1), (16, 12)])
def test_led_grid_of_one_and_of_the_pixel_grid(leds):
    image = interior(12, 16)
    target = np.minimum(image / np.quantile(luminance(image), 0.99), 1.0)
    frame = _still(target, leds, "full", iterations=3)
    assert np.isfinite(frame["psnr_db"]) and frame["psnr_db"] >= frame["psnr_greedy_db"] - 1e-9


def test_nan_and_negative_exr_are_refused(tmp_path):
    image = np.ones((8, 8, 3), np.float32)
    image[2, 2, 0] = np.nan
    write_exr(tmp_path / "nan.exr", image)
    with pytest.raises(InputError, match="nan.exr"):
        open_hdr_target([str(tmp_path / "nan.exr")])
    image[2, 2, 0] = -1
    write_exr(tmp_path / "neg.exr", image)
    with pytest.raises(InputError, match="negative"):
        open_hdr_target([str(tmp_path / "neg.exr")])
    with pytest.raises(InputError, match="no such file"):
        open_hdr_target([str(tmp_path / "missing.exr")])


def test_greedy_modes():
    b = Backlight.gaussian(8, 8, 2, 2)
    y = np.zeros(64)
    y[0] = 0.25
    np.testing.assert_allclose(greedy_leds(y, b, "max"), [0.25, 0, 0, 0])
    np.testing.assert_allclose(greedy_leds(y, b, "sqrt"), [0.5, 0, 0, 0])
    with pytest.raises(InputError):
        greedy_leds(y, b, "mean")


# --- animations: the walking-LED artefact -------------------------------------------------------------------

@pytest.mark.slow
def test_temporal_term_lowers_the_walking_led_metric():
    from hwdisplay.hdr import HDRTarget, make_backlight

    frames = comet(frames=5, height=72, width=128, speed=0.07)
    target = HDRTarget(frames.astype(np.float64), 1.0, "comet")
    backlight = make_backlight(72, 128, (8, 4))
    options = _options("adaptive", iterations=10, per_iteration=500)
    runs = {mode: run_hdr(target, backlight, "adaptive", mode, options, sequence_iterations=300)
            for mode in ("independent", "smoothed", "filtered")}
    runs["greedy"] = run_hdr(target, backlight, "greedy")
    walk = {k: walking_led(np.asarray(r.backlight), frames) for k, r in runs.items()}
    psnr = {k: np.mean([f["psnr_db"] for f in r.frames]) for k, r in runs.items()}
    assert walk["smoothed"] < walk["independent"] / 2 and walk["smoothed"] < walk["greedy"] / 2
    assert psnr["smoothed"] > psnr["independent"] - 0.5 and psnr["smoothed"] > psnr["greedy"]
    assert walk["filtered"] < walk["independent"]
    assert walking_led(np.asarray(runs["smoothed"].backlight[:1]), frames[:1]) == 0.0


def test_sequence_objective_gradient():
    from hwdisplay.hdr import static_pixels
    from hwdisplay.solvers.lbfgsb import sequence_design, sequence_objective

    frames = comet(frames=3, height=24, width=40, speed=0.1).astype(np.float64)
    b = Backlight.gaussian(24, 40, 3, 5)
    models = [HDRDisplay(f, b, lcd_bits=8) for f in frames]
    rng = np.random.default_rng(2)
    solvers = [m.default_solver().set_samples(rng.choice(b.pixels, 300, replace=False), None) for m in models]
    static = sequence_design(b, [static_pixels(frames[t - 1], frames[t]) for t in (1, 2)])
    x = 0.1 + 0.8 * rng.random(3 * b.count)
    value, grad = sequence_objective(x, solvers, static, 0.5)
    step = 1e-7 * rng.standard_normal(x.size)
    assert sequence_objective(x + step, solvers, static, 0.5)[0] - value == pytest.approx(grad @ step, rel=1e-3)


# --- command line --------------------------------------------------------------------------------------------

def test_hdr_synth_writes_a_result(tmp_path, capsys):
    """The result directory: the record (beating the greedy baseline), one row of LED levels per frame that
    follows the moving comet, and the LCD as 16-bit PNG equal to its float EXR."""
    out = tmp_path / "res"
    assert main(["hdr", "synth", "builtin:comet?frames=2&height=36&width=64", "--out", str(out), "--leds", "8x4",
                 "--iterations", "3", "--quiet"]) == 0
    record = json.loads((out / "result.json").read_text())
    assert record["display"] == "hdr" and record["frames"] == 2 and record["led_grid"] == [8, 4]
    for key in ("psnr_db", "relative_error", "backlight_power", "psnr_greedy_db", "walking_led"):
        assert np.isfinite(record[key])
    assert record["psnr_db"] > record["psnr_greedy_db"] and record["relative_error"] < record["relative_error_greedy"]
    leds = np.loadtxt(out / "leds.csv", delimiter=",", skiprows=1)  # below its header
    assert leds.shape == (2, 32) and leds.min() >= 0 and leds.max() <= 1
    assert not np.allclose(leds[0], leds[1])  # the comet moved
    for n in range(2):
        lcd = read_exr(out / "lcd" / f"lcd_{n:03d}.exr")
        assert lcd.shape == (36, 64, 3) and lcd.min() >= 0 and lcd.max() <= 1
        png = read_png_levels(out / "lcd" / f"lcd_{n:03d}.png")
        assert png.dtype == np.uint16
        np.testing.assert_array_equal(png, np.rint(lcd * 65535).astype(np.uint16))
    assert (out / "views" / "backlight_000.png").is_file()
    assert "log-luminance PSNR" in capsys.readouterr().out


def test_frames_of_rgb_and_luminance_are_told_apart_in_the_error(tmp_path):
    write_exr(tmp_path / "frame_000.exr", np.ones((36, 64, 3), np.float32))
    write_exr(tmp_path / "frame_001.exr", np.ones((36, 64), np.float32))
    with pytest.raises(InputError, match="frame_001.exr: 64x36 luminance \\(Y\\) differs from the first frame's "
                                         "64x36 RGB"):
        open_hdr_target([str(tmp_path)])


def test_an_all_black_target_is_an_exact_fit_printed_as_inf(tmp_path, capsys):
    """Black is reproduced exactly (LEDs off): the record's PSNR is null (JSON has no inf) and the summary
    line prints inf; it used to fail formatting after the result was written."""
    write_exr(tmp_path / "black.exr", np.zeros((36, 64, 3), np.float32))
    out = tmp_path / "res"
    assert main(["hdr", "synth", str(tmp_path / "black.exr"), "--out", str(out), "--leds", "8x4", "--quiet"]) == 0
    record = json.loads((out / "result.json").read_text())
    assert record["psnr_db"] is None and record["backlight_power"] == 0
    assert "log-luminance PSNR inf dB (greedy inf dB)" in capsys.readouterr().out


def test_hdr_synth_bad_input_exits_2(tmp_path, capsys):
    (tmp_path / "x.tif").write_bytes(b"")
    assert main(["hdr", "synth", str(tmp_path / "x.tif"), "--out", str(tmp_path / "o")]) == 2
    assert "OpenEXR" in capsys.readouterr().err
    (tmp_path / "x.png").write_bytes(b"")  # a PNG is read (with a warning when 8-bit): this one is empty
    assert main(["hdr", "synth", str(tmp_path / "x.png"), "--out", str(tmp_path / "o")]) == 2
    assert "not a PNG file" in capsys.readouterr().err
    assert main(["hdr", "synth", "builtin:nothing", "--out", str(tmp_path / "o")]) == 2


def test_hdr_synth_then_play_on_the_virtual_panel_with_the_emulated_backlight(tmp_path, capsys):
    from hwdisplay.drivers.backlight.emulator import DeviceEmulator

    out = tmp_path / "res"
    assert main(["hdr", "synth", "builtin:comet?frames=3&height=36&width=64", "--out", str(out), "--leds", "8x4",
                 "--iterations", "3", "--quiet"]) == 0
    proto = tmp_path / "hdr.toml"
    proto.write_text('[[panels]]\nname = "lcd"\nresolution = [64, 36]\nrefresh_hz = 60\n\n'
                     '[backlight]\nleds = [8, 4]\nmax_total = 0.5\n')
    leds = np.loadtxt(out / "leds.csv", delimiter=",", skiprows=1)  # below its header
    with DeviceEmulator(led_count=32, directory=tmp_path) as device:
        assert main(["hdr", "play", str(out), "--prototype", str(proto), "--virtual", "--backlight", device.path]) == 0
        assert device.wait_for(lambda: device.blanked, timeout=5.0)  # blank after playback
        shown = [f.levels for f in device.frames]
    # the power cap scales a frame down uniformly; the sender keeps only the newest frame, so a busy link
    # may skip one, but what is shown is solved frames in order, ending with the last
    want = [row * min(1.0, 0.5 * 32 / row.sum()) for row in leds]
    order = []
    for frame in shown:
        levels = frame.astype(np.float64) / 65535
        matches = [i for i, w in enumerate(want) if np.max(np.abs(levels - w)) <= 2 / 65535]
        assert matches, levels
        order.append(matches[0])
    assert order == sorted(order) and order[-1] == len(want) - 1 and len(want) == 3
    assert all(f.astype(np.float64).sum() / 65535 <= 0.5 * 32 + 1e-9 for f in shown)
    capsys.readouterr()
    assert main(["hdr", "play", str(out), "--prototype", str(proto), "--virtual",
                 "--backlight", "/dev/ttyDOESNOTEXIST"]) == 1
    assert "ttyDOESNOTEXIST" in capsys.readouterr().err


def test_hdr_play_solves_numbered_exr_frames_first(tmp_path, capsys, monkeypatch):
    """``hdr play FOLDER`` solves the frames as ``hdr synth`` does with its defaults (seeded), then shows
    them: the emulated backlight receives synth's LED levels, frame by frame, in order."""
    from hwdisplay.drivers.backlight.emulator import DeviceEmulator

    frames = comet(frames=3, height=24, width=48)  # the same solve path on fewer pixels: equality is the claim
    folder = tmp_path / "frames"
    folder.mkdir()
    for n, frame in enumerate(frames):
        write_exr(folder / f"frame_{n:03d}.exr", frame)
    assert main(["hdr", "synth", str(folder), "--out", str(tmp_path / "res"), "--quiet"]) == 0
    leds = np.loadtxt(tmp_path / "res" / "leds.csv", delimiter=",", skiprows=1)
    with DeviceEmulator(led_count=leds.shape[1], directory=tmp_path) as device:
        assert main(["hdr", "play", str(folder), "--virtual", "--backlight", device.path]) == 0
        assert device.wait_for(lambda: device.blanked, timeout=5.0)
        shown = [f.levels.astype(np.float64) / 65535 for f in device.frames]
    played = capsys.readouterr().out
    assert "3 frame(s)" in played and "3 of 3 shown" in played and "0 superseded" in played
    assert len(shown) == 3
    for levels, want in zip(shown, leds, strict=True):
        assert np.max(np.abs(levels - want)) <= 1 / 65535
    # an unreachable backlight or no display for live panels: found before the solve, nothing solved
    assert main(["hdr", "play", str(folder), "--virtual", "--backlight", "/dev/ttyDOESNOTEXIST"]) == 1
    captured = capsys.readouterr()
    assert "ttyDOESNOTEXIST" in captured.err and "log-luminance" not in captured.out
    for name in ("DISPLAY", "WAYLAND_DISPLAY"):
        monkeypatch.delenv(name, raising=False)
    proto = tmp_path / "live.toml"
    proto.write_text('[[panels]]\nname = "lcd"\nresolution = [48, 24]\n\n[backlight]\nleds = [8, 4]\n')
    assert main(["hdr", "play", str(folder), "--prototype", str(proto)]) == 1
    captured = capsys.readouterr()
    assert "no display" in captured.err and "log-luminance" not in captured.out
    (folder / "frame_001.exr").unlink()
    assert main(["hdr", "play", str(folder), "--virtual"]) == 2
    assert "gap: no frame 1 between frame_000.exr and frame_002.exr" in capsys.readouterr().err


def test_measured_led_positions_from_the_prototype(tmp_path, capsys):
    xy = np.array([[4.0, 4.0], [28.0, 6.0], [10.0, 20.0], [26.0, 18.0]])
    np.savetxt(tmp_path / "leds.csv", xy, delimiter=",")
    proto = tmp_path / "hdr.toml"
    proto.write_text('[[panels]]\nname = "lcd"\nresolution = [32, 24]\nrefresh_hz = 60\n\n'
                     '[backlight]\nleds = [2, 2]\npositions = "leds.csv"\n')
    from hwdisplay.drivers.prototype import load_prototype

    from hwdisplay.hdr import make_backlight

    spec = load_prototype(proto).backlight
    b = make_backlight(24, 32, spec.leds, spec.psf_sigma, positions=spec.positions)
    np.testing.assert_array_equal(b.positions, [[4, 4], [6, 28], [20, 10], [18, 26]])  # (y, x), wire order
    one = np.zeros(4)
    one[1] = 1.0
    assert np.unravel_index(np.argmax(b.image(one)), (24, 32)) == (6, 28)
    np.savetxt(tmp_path / "leds.csv", xy[:3], delimiter=",")
    with pytest.raises(InputError, match="3 lines"):
        load_prototype(proto)
    np.savetxt(tmp_path / "leds.csv", np.r_[xy[:3], [[40.0, 1.0]]], delimiter=",")
    with pytest.raises(InputError, match="outside"):
        load_prototype(proto)


def test_hdr_synth_for_a_prototype_resamples_to_its_lcd(tmp_path, capsys):
    proto = tmp_path / "hdr.toml"
    proto.write_text('[[panels]]\nname = "lcd"\nresolution = [80, 45]\nrefresh_hz = 60\nbit_depth = 8\n\n'
                     '[backlight]\nleds = [8, 4]\nleakage = 0.002\n')
    out = tmp_path / "res"
    assert main(["hdr", "synth", "builtin:hdr?height=90&width=160", "--out", str(out), "--prototype", str(proto),
                 "--method", "greedy", "--quiet"]) == 0
    record = json.loads((out / "result.json").read_text())
    assert record["lcd_size"] == [80, 45] and record["led_grid"] == [8, 4]
    assert record["display_config"]["lcd_bits"] == 8 and record["display_config"]["leakage"] == 0.002
    assert "resampling 160x90" in capsys.readouterr().err
    assert main(["hdr", "play", str(out), "--prototype", str(proto), "--virtual", "--backlight", "virtual"]) == 0
    assert main(["hdr", "synth", "builtin:hdr", "--out", str(tmp_path / "o"), "--pixel-budget", "2"]) == 2


@pytest.mark.parametrize("sigma", [np.nan, np.inf, 0.0, -1.0])
def test_backlight_refuses_a_psf_sigma_that_is_not_finite_and_positive(sigma):
    with pytest.raises(InputError, match="psf_sigma"):
        Backlight.gaussian(24, 40, 3, 5, sigma)
    with pytest.raises(InputError, match="sigma"):
        gaussian_psf(sigma, 3)


@pytest.mark.parametrize("option, value", [("--psf-sigma", "nan"), ("--psf-sigma", "inf"), ("--psf-sigma", "0"),
                                           ("--sequence-iterations", "0"), ("--sequence-iterations", "-1"),
                                           ("--lcd-bits", "0"), ("--lcd-bits", "17"), ("--iterations", "0"),
                                           ("--leakage", "nan"), ("--power", "inf"), ("--smooth", "nan"),
                                           ("--temporal-weight", "inf")])
def test_hdr_synth_refuses_out_of_range_options(tmp_path, capsys, option, value):
    out = tmp_path / "o"
    assert main(["hdr", "synth", "builtin:comet?frames=2&height=36&width=64", "--out", str(out), "--quiet",
                 option, value]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and option in err[0] and "Traceback" not in err[0], err
    assert not out.exists()


def test_run_hdr_refuses_bad_sequence_settings():
    from hwdisplay.hdr import HDRTarget, make_backlight

    target = HDRTarget(np.full((2, 8, 8, 3), 0.5), 1.0, "test")
    backlight = make_backlight(8, 8, (2, 2))
    with pytest.raises(InputError, match="sequence_iterations"):
        run_hdr(target, backlight, "greedy", sequence_iterations=0)
    with pytest.raises(InputError, match="temporal_weight"):
        run_hdr(target, backlight, "greedy", temporal_weight=float("inf"))


def test_hdr_play_checks_its_options_before_solving(tmp_path, capsys):
    spec = "builtin:comet?frames=1&height=36&width=64"
    for option, value in (("--backlight", "zzz"), ("--backlight", "socket://host:0"), ("--frame-rate", "inf"),
                          ("--frame-rate", "0"), ("--frames", "0")):
        assert main(["hdr", "play", spec, "--virtual", option, value]) == 2
        captured = capsys.readouterr()
        assert option in captured.err and len(captured.err.strip().splitlines()) == 1, captured.err
        assert "hdr adaptive" not in captured.out and "log-luminance PSNR" not in captured.out  # nothing solved


def test_greedy_is_the_loops_own_method_on_every_pixel_of_each_frame():
    from hwdisplay.hdr import HDRTarget, make_backlight

    frames = comet(frames=2, height=24, width=40, speed=0.1).astype(np.float64)
    backlight = make_backlight(24, 40, (5, 3))
    run = run_hdr(HDRTarget(frames, 1.0, "comet"), backlight, "greedy", "filtered")
    for n, frame in enumerate(run.frames):  # greedy frames are neither solved nor tied to each other
        np.testing.assert_array_equal(run.leds[n], greedy_leds(luminance(frames[n]).ravel(), backlight))
        assert frame["pixels_used_fraction"] == 1.0 and frame["psnr_db"] == pytest.approx(frame["psnr_greedy_db"])


def test_the_target_is_one_scene_whose_frames_the_loop_renders_as_they_are():
    from hwdisplay.frame_sequence import FrameScene
    from hwdisplay.io.hdr_targets import HDRTarget, TargetScene

    frames = comet(frames=3, height=12, width=20, speed=0.1).astype(np.float64)
    scene = TargetScene(HDRTarget(frames, 1.0, "comet"))
    frame = FrameScene(scene, 2)
    assert frame.name == "comet#frame=2" and frame.lattice.frames == 1
    np.testing.assert_array_equal(frame.render(np.arange(frame.lattice.size)),
                                  frames[2].reshape(-1, frames.shape[-1]).astype(np.float32))
    assert frame.rays_rendered == frame.lattice.size and scene.rays_rendered == 0


def test_l_bfgs_b_runs_on_one_blas_thread_and_gives_the_one_thread_result():
    """The HDR solve's L-BFGS-B (small vectors of LED levels) runs on one BLAS thread, whatever the process
    was given, and the pools are as given afterwards: the solution is the one-thread solution bit for bit."""
    from threadpoolctl import threadpool_info, threadpool_limits

    from hwdisplay.solvers.lbfgsb import minimize_bounded

    rng = np.random.default_rng(3)
    a, b = rng.random((200, 40)), rng.random(200)
    seen = []

    def least_squares(x):
        seen.append({pool["num_threads"] for pool in threadpool_info() if pool["user_api"] == "blas"})
        r = a @ x - b
        return float(r @ r), 2 * a.T @ r

    with threadpool_limits(1, user_api="blas"):
        alone = minimize_bounded(least_squares, np.full(40, 0.5), 30, 1.0)
    with threadpool_limits(2, user_api="blas"):
        seen.clear()
        given = minimize_bounded(least_squares, np.full(40, 0.5), 30, 1.0)
        after = {pool["num_threads"] for pool in threadpool_info() if pool["user_api"] == "blas"}
    assert seen and all(threads == {1} for threads in seen) and after == {2}
    np.testing.assert_array_equal(given, alone)
