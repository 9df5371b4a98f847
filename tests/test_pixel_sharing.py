"""Optical pixel sharing (Eq. 13): beats the plain low-resolution display; geometry; playback; bad input."""

import json

import numpy as np
import pytest

from hwdisplay.cli import main
from hwdisplay.displays.pixel_sharing import PixelSharingDisplay
from hwdisplay.errors import InputError
from hwdisplay.io.images import write_png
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


def test_beats_the_plain_low_resolution_display_on_the_builtin_image():
    scene = open_scene("builtin:edges")
    display = PixelSharingDisplay(scene.lattice)
    result = synthesize(scene, display, FULL)
    e = result.evaluation
    assert result.psnr_db > e["baseline_psnr_db"] + 5  # measured 30.1 vs 20.4 dB
    assert e["edge_psnr_db"] > e["baseline_edge_psnr_db"] + 5  # measured 23.5 vs 13.6 dB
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
    assert display.companions(np.array([0])).tolist() == [0, 1, 7, 8]
    assert display.companions(np.array([34, 33])).tolist() == [32, 33, 34]  # the last row: blocks of 2 and 1
    front, _ = display.panel_pixels(np.arange(35))
    for pixel in range(35):
        group = display.companions(np.array([pixel]))
        assert set(group.tolist()) == set(np.flatnonzero(front == front[pixel]).tolist())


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


def test_adaptive_matches_full_on_a_tenth_of_the_pixels_and_its_samples_sit_on_edges():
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


def test_synth_writes_both_time_steps_plays_them_in_sequence_and_the_observer_agrees(tmp_path):
    out, record = tmp_path / "ps", tmp_path / "rec"
    assert main(["synth", "--display", "pixel-sharing", "--scene", "builtin:edges?height=48&width=64", "--method",
                 "full", "--max-iterations", "2", "--evaluate", "final", "--out", str(out), "--quiet"]) == 0
    summary = json.loads((out / "result.json").read_text())
    assert summary["psnr_db"] > summary["baseline_psnr_db"] and "edge_psnr_db" in summary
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
    with pytest.raises(InputError, match="--factor must be 2-8"):
        PixelSharingDisplay(RayLattice(1, 1, 8, 8), factor=1)
    with pytest.raises(InputError, match="not a PNG or EXR image"):
        open_image("picture.tiff")
    with pytest.raises(InputError, match="--low-resolution must be one of min, mean"):
        PixelSharingDisplay(RayLattice(1, 1, 8, 8), low_resolution="median")
    with pytest.raises(RuntimeError, match="prepass"):  # the edge image needs step 1 first
        display = PixelSharingDisplay(RayLattice(1, 1, 8, 8))
        display.update(display.prepare(np.arange(4)), np.zeros((4, 3)), 1)


def test_cli_refuses_bad_pixel_sharing_options_with_one_line(tmp_path, capsys):
    for args, message in ((["--low-resolution", "median"], "invalid choice"),
                          (["--accepted-only", "--all-proposals"], "not allowed with"),
                          (["--sample-budget", "0"], "--sample-budget is a fraction")):
        out = tmp_path / "never"
        try:  # argparse exits; the option checks return
            code = main(["synth", "--display", "pixel-sharing", "--scene", "builtin:edges", "--out", str(out), *args])
        except SystemExit as stop:
            code = stop.code
        err = capsys.readouterr().err
        last = err.strip().splitlines()[-1]  # (argparse prints its usage above)
        assert code == 2 and message in last and "Traceback" not in err and not out.exists()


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
