"""Optical pixel sharing (Eq. 13): beats the plain low-resolution display; jumbles; geometry; playback; bad
input."""

import json

import numpy as np
import pytest
from descent import objective_trace
from hwdisplay.drivers.observer import SharingObserver
from hwdisplay.drivers.prototype import Prototype
from hwdisplay.drivers.sequence import SubframeSequence

from hwdisplay.cli import main
from hwdisplay.displays.pixel_sharing import JUMBLES, PixelSharingDisplay, back_pixel_map, jumble_pixels
from hwdisplay.errors import InputError
from hwdisplay.io.images import write_png
from hwdisplay.metrics import chunked_psnr, psnr
from hwdisplay.playback import observe, play_virtual
from hwdisplay.rays import RayLattice
from hwdisplay.scenes import open_scene
from hwdisplay.scenes.lightfield import open_image
from hwdisplay.synthesis import SynthesisOptions, synthesize

FULL = SynthesisOptions(method="full", solver_iterations=20, max_iterations=6, evaluate="final")


def test_jumbling_shares_each_back_pixel_over_every_tile():
    display = PixelSharingDisplay(RayLattice(1, 1, 8, 12), factor=2)
    front, back = display.panel_pixels(np.arange(8 * 12))
    assert display.panel_shape == (4, 6)
    assert np.all(np.bincount(back, minlength=24) == 4) and np.all(np.bincount(front, minlength=24) == 4)
    for block in range(24):  # the four target pixels of a front pixel see four different back pixels
        assert np.unique(back[front == block]).size == 4


@pytest.mark.parametrize(("factor", "height", "width"), [(2, 8, 12), (3, 18, 27)])
def test_mirror_jumbling_folds_every_odd_tile_and_shares_each_back_pixel_over_every_tile(factor, height, width):
    display = PixelSharingDisplay(RayLattice(1, 1, height, width), factor=factor, jumble="mirror")
    (hb, wb), size = display.panel_shape, height * width // factor**2
    front, back = display.panel_pixels(np.arange(height * width))
    fold = lambda t, n: t % n if (t // n) % 2 == 0 else n - 1 - t % n  # noqa: E731
    expected = [fold(y, hb) * wb + fold(x, wb) for y in range(height) for x in range(width)]
    assert back.tolist() == expected
    assert np.all(np.bincount(back, minlength=size) == factor**2)
    assert np.all(np.bincount(front, minlength=size) == factor**2)
    for block in range(size):  # the factor² target pixels of a front pixel see factor² different back pixels
        assert np.unique(back[front == block]).size == factor**2
    assert back_pixel_map("mirror", height, width, (hb, wb)).ravel().tolist() == expected


def test_a_mirror_fold_inside_a_block_shows_the_fold_row_twice():
    """Where ``factor`` does not divide the panel size (6 rows, factor 2: 3 panel rows), the block of rows
    2 and 3 straddles the fold, and both see back row 2 (documented in the module docstring)."""
    by, _ = jumble_pixels("mirror", np.arange(6), np.zeros(6, dtype=int), (3, 3))
    assert by.tolist() == [0, 1, 2, 2, 1, 0]
    assert jumble_pixels("tile", np.arange(6), np.zeros(6, dtype=int), (3, 3))[0].tolist() == [0, 1, 2, 0, 1, 2]


@pytest.mark.parametrize("jumble", sorted(JUMBLES))
@pytest.mark.parametrize(("factor", "height", "width"), [(2, 16, 24), (2, 15, 21), (3, 15, 21)])
def test_the_observer_shows_the_configured_jumble(jumble, factor, height, width):
    """The GL observer, given the display's map, reads back the numpy forward model (float32 precision),
    and another jumble's map shows something else."""
    display = PixelSharingDisplay(RayLattice(1, 1, height, width), factor=factor, jumble=jumble)
    rng = np.random.default_rng(0)
    display.front[:] = rng.uniform(0.0, 1.0, display.front.shape)
    display.back[:] = rng.uniform(0.0, 1.0, display.back.shape)
    layers, other = display.layers(), next(j for j in JUMBLES if j != jumble)
    expected = display.forward(np.arange(height * width)).reshape(height, width, 3)
    images = {}
    for name, jumble_map in ((jumble, display.back_pixel_map()),
                             (other, back_pixel_map(other, height, width, display.panel_shape))):
        with SharingObserver(display.lattice, factor, layers["front"], layers["back"], jumble_map) as obs:
            (first, seen), = list(obs.views())
        assert first == 0 and seen.shape == (1, height, width, 3)
        images[name] = seen[0]
    np.testing.assert_allclose(images[jumble], expected, atol=1e-6)
    assert np.abs(images[other] - expected).max() > 0.1


@pytest.fixture(scope="module")
def solved_small():
    """``builtin:edges`` at 64 × 48 solved in full with each jumble."""
    out = {}
    for jumble in JUMBLES:
        scene = open_scene("builtin:edges?height=48&width=64")
        display = PixelSharingDisplay(scene.lattice, jumble=jumble)
        out[jumble] = scene, display, synthesize(scene, display, FULL)
    return out


@pytest.mark.parametrize("jumble", sorted(JUMBLES))
def test_played_panels_are_observed_through_the_jumble_of_the_result(solved_small, jumble):
    """Play both time steps on the virtual panel (8 bits), decode, look through the map built from
    ``display_config["jumble"]``: within 0.1 dB of the numpy model; the other jumble's map is far off."""
    scene, display, result = solved_small[jumble]
    sequence = SubframeSequence.from_transmittance(display.layers())
    prototype = Prototype.virtual(sequence.shapes)
    report = play_virtual(sequence, prototype, frames=2, clock="simulated")
    target = lambda index: scene.reference(index) * result.scale  # noqa: E731
    numpy_psnr = chunked_psnr(scene.lattice.chunks(), display.forward, target)
    config = display.config()
    quality = observe(report.last_frame, prototype, scene.lattice, config, target, "pixel-sharing")
    assert result.psnr_db > 25 and abs(quality.psnr_db - numpy_psnr) < 0.1
    other = next(j for j in JUMBLES if j != jumble)
    wrong = observe(report.last_frame, prototype, scene.lattice, {**config, "jumble": other}, target,
                    "pixel-sharing")
    assert wrong.psnr_db < numpy_psnr - 1
    if jumble == "tile":  # a result.json from before the jumble was recorded: the tiled one
        old = {k: v for k, v in config.items() if k != "jumble"}
        assert observe(report.last_frame, prototype, scene.lattice, old, target,
                       "pixel-sharing").psnr_db == quality.psnr_db


@pytest.mark.parametrize("jumble", sorted(JUMBLES))
def test_beats_the_plain_low_resolution_display_on_the_builtin_image(jumble):
    scene = open_scene("builtin:edges")
    display = PixelSharingDisplay(scene.lattice, jumble=jumble)
    result = synthesize(scene, display, FULL)
    e = result.evaluation
    assert result.psnr_db > e["baseline_psnr_db"] + 5  # measured 30.1 (tile), 28.7 (mirror) vs 20.4 dB
    assert e["edge_psnr_db"] > e["baseline_edge_psnr_db"] + 5  # measured 23.5 (tile), 22.0 (mirror) vs 13.6 dB
    for layer in display.layers().values():
        assert np.all(np.isfinite(layer) & (layer >= 0) & (layer <= 1))


def test_beats_it_on_a_high_resolution_image_file(tmp_path):
    planes = open_scene("builtin:planes?views_y=1&views_x=1&height=192&width=256")
    image = planes.reference(np.arange(planes.lattice.size)).reshape(192, 256, 3)
    write_png(tmp_path / "photo.png", image, bits=16, srgb=True)
    scene = open_image(str(tmp_path / "photo.png"))
    result = synthesize(scene, PixelSharingDisplay(scene.lattice), FULL)
    e = result.evaluation
    assert result.psnr_db > e["baseline_psnr_db"] + 2 and e["edge_psnr_db"] > e["baseline_edge_psnr_db"] + 2


def test_companions_are_whole_blocks_also_at_a_ragged_border():
    display = PixelSharingDisplay(RayLattice(1, 1, 5, 7), factor=2)
    solver = display.default_solver()
    assert solver.companions(np.array([0])).tolist() == [0, 1, 7, 8]
    assert solver.companions(np.array([34, 33])).tolist() == [32, 33, 34]  # the last row: blocks of 2 and 1
    front, _ = display.panel_pixels(np.arange(35))
    for pixel in range(35):
        group = solver.companions(np.array([pixel]))
        assert set(group.tolist()) == set(np.flatnonzero(front == front[pixel]).tolist())


@pytest.mark.parametrize("factor", [2, 3])
def test_the_baseline_is_the_mean_of_the_existing_pixels_of_each_ragged_block(factor):
    """15 × 21 is divisible by neither factor everywhere: the border blocks are ragged, and the plain
    low-resolution display averages only the pixels they hold, as the pre-pass does."""
    height, width = 15, 21
    image = np.random.default_rng(1).uniform(0.0, 1.0, (height, width, 3))
    target = lambda index: image.reshape(-1, 3)[index]  # noqa: E731
    display = PixelSharingDisplay(RayLattice(1, 1, height, width), factor=factor)
    expected = np.empty_like(image)
    for y0 in range(0, height, factor):
        for x0 in range(0, width, factor):
            block = (slice(y0, y0 + factor), slice(x0, x0 + factor))
            expected[block] = image[block].reshape(-1, 3).mean(axis=0)
    np.testing.assert_allclose(display.baseline(image), expected, atol=1e-12)
    assert display.evaluation(target)["baseline_psnr_db"] == pytest.approx(psnr(expected, image), abs=1e-9)
    display.default_solver().prepass([np.arange(0, 100), np.arange(100, height * width)], target)
    np.testing.assert_allclose(display.forward(np.arange(height * width)).reshape(image.shape), expected,
                               atol=1e-12)  # what the display shows before any sample


def test_config_records_everything_needed_to_rebuild_the_display():
    lattice = RayLattice(1, 1, 15, 21)
    display = PixelSharingDisplay(lattice, factor=3, jumble="mirror", low_resolution="mean", sparsity=0.25)
    config = json.loads(json.dumps(display.config()))
    assert config == {"rank": 2, "factor": 3, "jumble": "mirror", "layer_shape": [5, 7], "low_resolution": "mean",
                      "sparsity": 0.25}
    options = {k: config[k] for k in ("factor", "jumble", "low_resolution", "sparsity")}
    assert PixelSharingDisplay(lattice, **options).config() == config


def test_the_prepass_sets_the_block_mean_and_samples_drop_it_to_the_block_minimum():
    scene = open_scene("builtin:edges?height=48&width=64")
    display = PixelSharingDisplay(scene.lattice)
    result = synthesize(scene, display, SynthesisOptions(method="adaptive", samples_per_iteration=200, max_iterations=3,
                                                         solver_iterations=5, seed=0))
    image = scene.reference(np.arange(48 * 64)).reshape(24, 2, 32, 2, 3) * result.scale
    mean, low = image.mean(axis=(1, 3)).reshape(-1, 3), image.min(axis=(1, 3)).reshape(-1, 3)
    seen = np.zeros(24 * 32, dtype=bool)
    seen[display.panel_pixels(result.sample_index)[0]] = True
    assert result.prepass_rays == 48 * 64 and result.summary()["prepass_rays"] == 48 * 64
    assert 0 < seen.sum() < seen.size
    np.testing.assert_allclose(display.front[0][seen], low[seen], atol=1e-6)
    np.testing.assert_allclose(display.front[0][~seen], mean[~seen], atol=1e-6)
    assert np.all(display.front[1][~seen] == 0)  # the edge image stays closed where no sample has been


@pytest.mark.parametrize("sparsity", [0.0, 1e-3])
def test_the_update_never_increases_the_sampled_objective(sparsity):
    """The multiplicative updates of Eq. 13's edge image descend ``Σ_S ‖l - f‖² + λ Σ_S Ξ^(f,2)``: after
    the first update (which opens the reached pixels and drops step 1 to the block minimum) every further
    one lowers it or keeps it."""
    scene = open_scene("builtin:edges?height=48&width=64")
    display = PixelSharingDisplay(scene.lattice, sparsity=sparsity)
    solver = display.default_solver()
    solver.prepass([np.arange(scene.lattice.size)], scene.reference)
    rng = np.random.default_rng(4)
    index = solver.companions(rng.choice(scene.lattice.size, 300, replace=False))
    solver.set_samples(index, scene.reference(index)).run(1)
    values = objective_trace(solver, 30)
    assert np.all(np.diff(values) <= 1e-9 * values[0])
    assert values[-1] < 0.9 * values[0]


def test_adaptive_matches_full_within_30_percent_of_the_pixels_and_its_samples_sit_on_edges():
    """Sec. 5.5: within 0.3 dB of the full solve with at most 30 % of the pixels (measured: 30.08 vs
    30.08 dB on 10 % of the pixels; uniform at 31 %: 21.98 dB)."""
    scene = open_scene("builtin:edges")
    full = synthesize(scene, PixelSharingDisplay(scene.lattice), FULL)
    scene = open_scene("builtin:edges")
    options = SynthesisOptions(method="adaptive", samples_per_iteration=5000, chain_length=10, solver_iterations=20,
                               max_iterations=60, sample_budget=0.3, evaluate="final", seed=0)
    result = synthesize(scene, PixelSharingDisplay(scene.lattice), options)
    lat = scene.lattice
    assert result.sample_index.size <= 0.3 * lat.size
    assert result.psnr_db >= full.psnr_db - 0.3
    assert result.evaluation["edge_psnr_db"] > result.evaluation["baseline_edge_psnr_db"] + 5
    image = scene.reference(np.arange(lat.size)).reshape(lat.height, lat.width, 3).mean(axis=2)
    edges = np.hypot(*np.gradient(image)) > 0.1
    density = np.bincount(result.sample_index, minlength=lat.size).reshape(lat.height, lat.width)
    assert density[edges].mean() > 5 * density[~edges].mean()


@pytest.mark.parametrize("value", [0.0, 0.4, 1.0])
def test_flat_images_are_shown_exactly_and_stay_in_bounds(tmp_path, value):
    write_png(tmp_path / "flat.png", np.full((16, 24, 3), value), bits=16, srgb=False)
    for method in ("adaptive", "full"):
        scene = open_image(str(tmp_path / "flat.png"))
        display = PixelSharingDisplay(scene.lattice)
        result = synthesize(scene, display, SynthesisOptions(method=method, samples_per_iteration=100,
                                                             max_iterations=3, evaluate="final", seed=0))
        shown = display.forward(np.arange(scene.lattice.size))
        assert np.all(np.isfinite(shown)) and np.all(shown >= 0) and np.all(shown <= 2)
        target = scene.reference(np.arange(scene.lattice.size)) * result.scale
        np.testing.assert_allclose(shown, target, atol=2e-3)
        for layer in display.layers().values():
            assert np.all((layer >= 0) & (layer <= 1))


@pytest.mark.drawn  # its figures drawn (tests/undrawn.py)
@pytest.mark.parametrize("jumble", ["tile", "mirror"])
def test_synth_writes_both_time_steps_plays_them_in_sequence_and_the_observer_agrees(tmp_path, jumble):
    out, record = tmp_path / "ps", tmp_path / "rec"
    assert main(["synth", "--display", "pixel-sharing", "--scene", "builtin:edges?height=48&width=64", "--method",
                 "full", "--max-iterations", "2", "--jumble", jumble, "--out", str(out), "--quiet"]) == 0
    summary = json.loads((out / "result.json").read_text())  # measured on the whole image without --evaluate
    assert summary["psnr_db"] > summary["baseline_psnr_db"] and "edge_psnr_db" in summary
    assert summary["display_config"]["jumble"] == jumble
    assert main(["play", str(out), "--virtual", "--frames", "2", "--record", str(record), "--clock", "simulated",
                 "--observe"]) == 0
    index = json.loads((record / "index.json").read_text())
    assert [e["subframe"] for e in index] == [0, 1, 0, 1]
    observed = json.loads((out / "observer.json").read_text())  # the GL observer adds the two time steps
    assert abs(observed["psnr_db"] - summary["psnr_db"]) < 0.1
    assert {p.name for p in record.glob("*.png")} == {f"{n}_{i:06d}.png" for n in ("front", "back") for i in range(4)}


def test_bad_input():
    with pytest.raises(InputError, match="pixel sharing shows an image"):
        PixelSharingDisplay(RayLattice(3, 3, 8, 8))
    with pytest.raises(InputError, match="factor must be 2-8"):
        PixelSharingDisplay(RayLattice(1, 1, 8, 8), factor=1)
    with pytest.raises(InputError, match="not a PNG or EXR image"):
        open_image("picture.tiff")
    with pytest.raises(InputError, match="low_resolution must be one of min, mean"):
        PixelSharingDisplay(RayLattice(1, 1, 8, 8), low_resolution="median")
    for sparsity in (np.inf, np.nan, -1.0):
        with pytest.raises(InputError, match="sparsity must be finite and >= 0"):
            PixelSharingDisplay(RayLattice(1, 1, 8, 8), sparsity=sparsity)
    for shape, factor in (((1, 1), 2), ((1, 40), 2), ((40, 1), 2), ((3, 3), 8), ((7, 9), 8)):
        with pytest.raises(InputError, match=f"factor {factor} needs an image of at least {factor}x{factor}"):
            PixelSharingDisplay(RayLattice(1, 1, *shape), factor=factor)
    PixelSharingDisplay(RayLattice(1, 1, 2, 2), factor=2)  # one block is enough
    with pytest.raises(InputError, match="jumble must be one of tile, mirror"):
        PixelSharingDisplay(RayLattice(1, 1, 8, 8), jumble="spiral")
    with pytest.raises(RuntimeError, match="prepass"):  # the edge image needs step 1 first
        display = PixelSharingDisplay(RayLattice(1, 1, 8, 8))
        display.default_solver().set_samples(np.arange(4), np.zeros((4, 3))).run(1)


def test_cli_refuses_bad_pixel_sharing_options_with_one_line(tmp_path, capsys):
    for args, message in ((["--low-resolution", "median"], "invalid choice"),
                          (["--jumble", "spiral"], "invalid choice"),
                          (["--accepted-only", "--all-proposals"], "not allowed with"),
                          (["--sample-budget", "0"], "--sample-budget is a fraction")):
        out = tmp_path / "never"
        try:  # argparse exits; the option checks return
            code = main(["synth", "--display", "pixel-sharing", "--scene", "builtin:edges", "--out", str(out), *args])
        except SystemExit as stop:
            code = stop.code
        err = capsys.readouterr().err
        assert code == 2 and len(err.strip().splitlines()) == 1 and message in err and not out.exists()


def test_dryrun_from_an_image_file_and_replay_reopen_it(tmp_path):
    scene = open_scene("builtin:edges?height=96&width=128")  # (a tiny image is fitted to the 8-bit limit)
    write_png(tmp_path / "edges.png", scene.reference(np.arange(scene.lattice.size)).reshape(96, 128, 3), bits=16,
              srgb=True)
    out = tmp_path / "dry"
    assert main(["dryrun", "--display", "pixel-sharing", "--scene", str(tmp_path / "edges.png"), "--method", "full",
                 "--max-iterations", "2", "--out", str(out), "--quiet", "--frames", "1", "--clock", "simulated"]) == 0
    first = json.loads((out / "observer.json").read_text())
    assert abs(first["psnr_db"] - first["numpy_psnr_db"]) < 0.1
    assert main(["play", str(out), "--virtual", "--observe", "--frames", "1", "--clock", "simulated"]) == 0
    assert json.loads((out / "observer.json").read_text())["psnr_db"] == pytest.approx(first["psnr_db"], abs=1e-6)


@pytest.mark.parametrize("jumble", ["tile", "mirror"])
def test_the_error_over_the_whole_image_is_kept_from_the_prepass_and_the_samples(jumble):
    # what the loop reports at every iteration without reading the image again equals a pass over it
    scene = open_scene("builtin:edges?height=45&width=61")  # ragged blocks at the border too
    display = PixelSharingDisplay(scene.lattice, jumble=jumble)
    result = synthesize(scene, display, SynthesisOptions(samples_per_iteration=400, sample_budget=0.3,
                                                         max_iterations=6, seed=2))
    index = np.arange(scene.lattice.size)
    brute = np.sum((display.forward(index) - scene.reference(index) * result.scale) ** 2)
    kept = display.default_solver().total_error(result.sample_index,
                                                scene.reference(result.sample_index) * result.scale)
    assert 0 < result.sample_index.size < 0.5 * index.size and kept == pytest.approx(brute, rel=1e-9)
