"""Tomographic multilayer display (Eq. 6–7, SART on the sampled rays): numerics at the extremes, outputs."""

import json
import re
import struct

import numpy as np
import pytest
from descent import objective_trace

from hwdisplay.cli import main
from hwdisplay.displays.multilayer import MultilayerDisplay
from hwdisplay.io.images import read_png_levels, write_exr
from hwdisplay.io.transparencies import label_box
from hwdisplay.metrics import psnr
from hwdisplay.rays import RayLattice
from hwdisplay.scenes import open_scene
from hwdisplay.synthesis import SynthesisOptions, synthesize

SCENE = "builtin:planes?views_y=5&views_x=5&height=16&width=24"


def solve_constant(value, layers=4, views=5):
    lattice = RayLattice(views, views, 8, 8)
    display = MultilayerDisplay(lattice, tuple(np.linspace(0.2, -0.2, layers)))
    index = np.arange(lattice.size)
    target = np.full((index.size, 3), value)
    solver = display.default_solver().set_samples(index, target)
    before = solver.objective()
    solver.run(20)
    return display, index, target, before, solver.objective()


@pytest.mark.parametrize("value", [0.0, 0.3, 1.0])
def test_constant_targets_zero_and_saturated(value):
    display, index, target, before, after = solve_constant(value)
    out = display.forward(index)
    assert np.all(np.isfinite(display.attenuation)) and after <= before
    assert display.attenuation.min() >= 0 and display.attenuation.max() <= display.max_attenuation + 1e-12
    floor = display.min_transmittance
    np.testing.assert_allclose(np.maximum(out, floor), max(value, floor), rtol=1e-3)  # zeros reach t_min exactly


@pytest.mark.parametrize("layers", [2, 8])
def test_two_and_eight_layers_fit_the_scene(layers):
    scene = open_scene(SCENE)
    display = MultilayerDisplay.for_scene(scene, layers)
    result = synthesize(scene, display, SynthesisOptions(method="full", solver_iterations=10, max_iterations=2,
                                                         evaluate="final"))
    assert display.layer_count == layers and result.psnr_db > 20
    layers_out = display.layers()
    assert len(layers_out) == layers and all(np.all((v > 0) & (v <= 1)) for v in layers_out.values())


def test_a_single_view_is_an_image_the_stack_reproduces():
    scene = open_scene("builtin:planes?views_y=1&views_x=1&height=16&width=24")
    display = MultilayerDisplay.for_scene(scene, 3)
    result = synthesize(scene, display, SynthesisOptions(method="full", solver_iterations=20, max_iterations=2,
                                                         evaluate="final"))
    assert result.psnr_db > 45  # one view: any split of the attenuation over the layers reproduces it


def test_sart_decreases_the_sampled_objective_on_few_samples():
    scene = open_scene(SCENE)
    display = MultilayerDisplay.for_scene(scene, 4)
    index = np.unique(np.random.default_rng(0).integers(0, scene.lattice.size, 500))
    target = scene.reference(index)
    values = objective_trace(display.default_solver().set_samples(index, target), 5, iterations=2)
    assert values[-1] < 0.2 * values[0] and all(b <= a * (1 + 1e-9) for a, b in zip(values, values[1:], strict=False))
    assert psnr(display.forward(index), target) > 25


@pytest.mark.drawn  # its figures drawn (tests/undrawn.py)
def test_synth_multilayer_writes_layers_transparencies_and_plays(tmp_path):
    out = tmp_path / "ml"
    assert main(["synth", "--display", "multilayer", "--layers", "3", "--scene", SCENE, "--out", str(out), "--quiet",
                 "--samples-per-iteration", "600", "--max-iterations", "4", "--evaluate", "final",
                 "--print-dpi", "300", "--print-dots", "2"]) == 0
    summary = json.loads((out / "result.json").read_text())
    config = summary["display_config"]
    assert summary["display"] == "multilayer" and config["layers"] == 3 and config["rank"] == 1
    h, w = config["layer_shape"]
    sheets = [read_png_levels(out / "transparencies" / f"layer_{n}.png") for n in range(3)]
    border = 30  # 0.1 inch at 300 dpi
    for n, sheet in enumerate(sheets):
        assert sheet.dtype == np.uint16 and sheet.shape == (2 * h + 2 * border, 2 * w + 2 * border, 3)
        layer = read_png_levels(out / "layers" / f"layer_{n}_00.png")
        np.testing.assert_array_equal(sheet[border : border + 2 * h : 2, border : border + 2 * w : 2], layer)
        marks, first = sheet[:border] == 0, sheets[0][:border] == 0
        rows, cols = label_box(2 * h, 2 * w, border)
        marks[rows, cols] = first[rows, cols] = False  # all but the layer's number: the same marks on every sheet
        assert np.array_equal(marks, first) and marks.any()
    data = (out / "transparencies" / "layer_0.png").read_bytes()
    at = data.find(b"pHYs")
    assert struct.unpack(">IIB", data[at + 4 : at + 13]) == (11811, 11811, 1)  # 300 dpi in pixels per metre
    at = data.find(b"gAMA")
    assert struct.unpack(">I", data[at + 4 : at + 8]) == (100000,) and at < data.find(b"IDAT")  # linear values
    assert main(["play", str(out), "--virtual", "--observe", "--frames", "1", "--clock", "simulated"]) == 0
    observed = json.loads((out / "observer.json").read_text())
    assert abs(observed["psnr_db"] - summary["psnr_db"]) < 0.1  # the observer multiplies all N layers


@pytest.mark.parametrize("args, message", [
    (["--layers", "3", "--layer-depths=0.1,-0.1"], "gives 2 depths for --layers 3"),
    (["--layers", "9"], "--layers must be 2-8"),
    (["--layers", "1"], "--layers must be 2-8"),
    (["--relaxation", "2.5"], "--relaxation must be in \\(0, 2\\)"),
    (["--min-transmittance", "0"], "--min-transmittance must be in \\(0, 1\\)"),
    (["--print-dots", "0"], "--print-dots must be an integer in \\[1, 64\\]"),
    (["--print-dpi", "inf"], "--print-dpi"),
    (["--print-dpi", "1e6"], "--print-dpi"),
])
def test_bad_multilayer_options(tmp_path, capsys, args, message):
    out = tmp_path / "o"
    assert main(["synth", "--display", "multilayer", "--scene", SCENE, "--out", str(out), "--quiet", *args]) == 2
    assert re.search(message, capsys.readouterr().err) and not out.exists()


def test_a_light_field_file(tmp_path):
    """The stack on a light field read from disk (views tiled in one EXR), full and adaptive."""
    scene = open_scene("builtin:planes?views_y=5&views_x=5&height=16&width=24")
    lat = scene.lattice
    views = scene.reference(np.arange(lat.size)).reshape(lat.views_y, lat.views_x, lat.height, lat.width, 3)
    tiled = views.transpose(0, 2, 1, 3, 4).reshape(lat.views_y * lat.height, lat.views_x * lat.width, 3)
    write_exr(tmp_path / "lf.exr", tiled, {"views_y": 5, "views_x": 5})
    out = tmp_path / "stack"
    common = ["synth", "--display", "multilayer", "--scene", str(tmp_path / "lf.exr"), "--layer-depths=0.15,0,-0.15",
              "--layers", "3", "--evaluate", "final", "--quiet", "--no-previews"]  # result.json is what is read
    assert main([*common, "--method", "full", "--max-iterations", "2", "--out", str(out)]) == 0
    full = json.loads((out / "result.json").read_text())
    assert full["psnr_db"] > 22 and full["display_config"]["layer_depths"] == [0.15, 0.0, -0.15]
    assert main([*common, "--method", "adaptive", "--ray-budget", "0.3", "--out", str(tmp_path / "adaptive")]) == 0
    adaptive = json.loads((tmp_path / "adaptive" / "result.json").read_text())
    assert adaptive["rays_rendered"] <= 0.3 * adaptive["rays_total"] == 0.3 * 5 * 5 * 16 * 24
    assert adaptive["psnr_db"] > full["psnr_db"] - 1.0


def test_ray_weights_weight_sart_like_repeated_rays():
    # weighted SART: each pixel's step is the w-weighted mean of its rays' residual shares, as if a ray of
    # weight 2 were sampled twice (one SART subset, so that rays share pixels within it)
    scene = open_scene(SCENE)
    rng = np.random.default_rng(3)
    index = np.unique(rng.integers(0, scene.lattice.size, 3000))
    weights = rng.integers(1, 4, index.size).astype(np.float64)
    target = scene.reference(index)
    repeat = np.repeat(np.arange(index.size), weights.astype(int))
    weighted, twice, plain = (MultilayerDisplay.for_scene(scene, 4, subsets=1) for _ in range(3))
    solver = weighted.default_solver().set_samples(index, target, weights)
    twice_solver = twice.default_solver().set_samples(index[repeat], target[repeat])
    solver.run(6)
    twice_solver.run(6)
    np.testing.assert_allclose(weighted.attenuation, twice.attenuation, rtol=1e-9, atol=1e-12)
    assert solver.objective() == pytest.approx(twice_solver.objective())
    plain.default_solver().set_samples(index, target).run(6)
    assert not np.allclose(plain.attenuation, weighted.attenuation, atol=1e-6)
    values = objective_trace(solver, 4, iterations=2)
    assert all(b <= a * (1 + 1e-9) for a, b in zip(values, values[1:], strict=False))
