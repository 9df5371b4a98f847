"""Synthesis for a prototype (issue 20, item 1): the [viewing] table, the geometry it gives, targets made for it,
the layers at exactly the panels' resolution, the geometry in result.json and play refusing another one."""

import json
import math
from pathlib import Path

import cv2
import numpy as np
import pytest
from hwdisplay.drivers.prototype import load_prototype

from hwdisplay.cli import main
from hwdisplay.errors import InputError
from hwdisplay.geometry import Viewing, prototype_geometry, view_slope
from hwdisplay.io.images import read_png_levels, write_exr
from hwdisplay.scenes import open_scene
from hwdisplay.scenes.fitted import fit_scene, fitted_spec
from hwdisplay.scenes.lightfield import load_quilt

ROOT = Path(__file__).resolve().parents[1]
PANEL = """
[[panels]]
name = "{name}"
resolution = [{w}, {h}]
pixel_pitch_mm = {pitch}
position_mm = {z}
"""
QUICK = ["--quiet", "--max-iterations", "2", "--samples-per-iteration", "500", "--rank", "2"]


def prototype_file(tmp_path: Path, viewing: str = "viewer_distance_mm = 400\nfov_x_deg = 20\nfov_y_deg = 20\n",
                   back_z: float = 5.0, size=(40, 30), name: str = "p.toml", back_size=None, layers: int = 2) -> Path:
    zs = np.linspace(0.0, back_z, layers)
    names = ["front", "back"] if layers == 2 else [f"l{n}" for n in range(layers)]
    panels = "".join(PANEL.format(name=n, w=(back_size or size)[0] if n == names[-1] else size[0],
                                  h=(back_size or size)[1] if n == names[-1] else size[1], pitch=0.25, z=z)
                     for n, z in zip(names, zs, strict=True))
    path = tmp_path / name
    path.write_text(f"name = 'small'\n[viewing]\n{viewing}{panels}")
    return path


def test_the_geometry_follows_the_documented_formula(tmp_path):
    geometry = prototype_geometry(load_prototype(prototype_file(tmp_path)), (5, 5))
    t = 2 * math.tan(math.radians(10)) / 4  # the outermost of 5 views at ±10°
    assert geometry.slope == pytest.approx(t)
    assert geometry.viewing.display_plane_mm == 2.5  # midway front to back by default
    assert geometry.layer_depths == pytest.approx((2.5 * t / 0.25, -2.5 * t / 0.25))  # offset × tan(step) / pitch
    reach = 2.5 * t / 0.25 * 2  # |d| × (views - 1) / 2 target pixels beyond the target
    assert geometry.margin == (math.ceil(reach), math.ceil(reach))
    assert geometry.target == (30 - 2 * math.ceil(reach), 40 - 2 * math.ceil(reach))
    record = geometry.record()
    assert record["views_span_deg"] == pytest.approx([20.0, 20.0]) and record["layer_shape"] == [30, 40]
    moved = prototype_geometry(load_prototype(prototype_file(tmp_path, "display_plane_mm = 0.0\n")), (1, 9))
    assert moved.layer_depths == pytest.approx((0.0, -5.0 * view_slope(10.0, 9) / 0.25))  # defaults: 10°
    assert moved.margin[0] == 0 and moved.target[0] == 30  # one view row: no vertical margin


def test_viewing_defaults_and_bad_tables(tmp_path):
    assert load_prototype(ROOT / "calibration" / "example-hdr-prototype.toml").viewing == Viewing()
    bare = tmp_path / "bare.toml"
    bare.write_text(PANEL.format(name="front", w=8, h=8, pitch=0.3, z=0))
    assert load_prototype(bare).viewing == Viewing(500.0, 10.0, 10.0, None)
    for text, message in (("fov_x_deg = 180\n", "viewing.fov_x_deg must be in"),
                          ("viewer_distance_mm = -1\n", "viewing.viewer_distance_mm must be positive"),
                          ("distance = 3\n", "unknown key"), ("fov_y_deg = 'wide'\n", "viewing.fov_y_deg must be a")):
        with pytest.raises(InputError, match=message):
            load_prototype(prototype_file(tmp_path, text))


def test_geometry_is_refused_where_the_model_cannot_hold_it(tmp_path):
    with pytest.raises(InputError, match=r"view steps of .* one disparity for both axes"):
        prototype_geometry(load_prototype(prototype_file(tmp_path)), (3, 5))
    with pytest.raises(InputError, match="'back' is 20x30 .* share resolution and pixel pitch"):
        prototype_geometry(load_prototype(prototype_file(tmp_path, back_size=(20, 30))), (5, 5))
    with pytest.raises(InputError, match="leave no target inside the margin"):
        prototype_geometry(load_prototype(prototype_file(tmp_path, size=(6, 6), back_z=50.0)), (5, 5))
    bare = tmp_path / "bare.toml"
    bare.write_text(PANEL.format(name="front", w=8, h=8, pitch=0.3, z=0) + "[[panels]]\nname='back'\n"
                    "resolution=[8, 8]\n")
    with pytest.raises(InputError, match="panel 'back' has no pixel_pitch_mm and no position_mm"):
        prototype_geometry(load_prototype(bare), (5, 5))


@pytest.mark.slow
def test_the_example_prototype_gives_layers_of_exactly_its_panels(tmp_path):
    """The shipped 1920 x 1080 prototype, its layers and record only (--no-previews: the previews of 6.2 M
    rays, which this test does not read, took longer to write than the solve)."""
    out = tmp_path / "example"
    assert main(["synth", "--scene", "builtin:planes?views_y=1&views_x=3", "--out", str(out), "--prototype",
                 str(ROOT / "calibration" / "example-prototype.toml"), "--quiet", "--max-iterations", "1",
                 "--samples-per-iteration", "2000", "--rank", "1", "--validation-rays", "256", "--no-previews"]) == 0
    for name in ("front", "back"):
        assert read_png_levels(out / "layers" / f"{name}_00.png").shape[:2] == (1080, 1920)
    assert not any((out / name).exists() for name in ("views", "density.png", "convergence.png"))
    record = json.loads((out / "result.json").read_text())
    assert record["display_config"]["layer_shape"] == [1080, 1920]
    assert record["geometry"]["layer_depths"] == record["display_config"]["layer_depths"]
    assert record["lattice"]["height"] == 1080 and record["lattice"]["width"] == 1920 - 2 * record["geometry"][
        "margin"][1]


@pytest.fixture(scope="module")
def small_result(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("proto")
    proto = prototype_file(tmp)
    out = tmp / "result"
    assert main(["synth", "--scene", "builtin:planes?views_y=5&views_x=5", "--out", str(out), "--prototype",
                 str(proto), *QUICK, "--no-previews"]) == 0  # its tests read result.json and play it
    return proto, out


def test_synth_records_the_geometry_and_play_refuses_another(small_result, tmp_path, capsys):
    proto, out = small_result
    record = json.loads((out / "result.json").read_text())
    geometry = prototype_geometry(load_prototype(proto), (5, 5))
    assert record["geometry"]["layer_depths"] == pytest.approx(list(geometry.layer_depths))
    assert record["display_config"]["layer_shape"] == [30, 40] and record["display_config"]["layer_scale"] == 1.0
    assert "depth=" in record["scene"]  # the built-in scene's planes at the panels' depths
    timing = ["--virtual", "--frames", "1", "--clock", "simulated", "--timing", str(tmp_path / "t.json")]
    assert main(["play", str(out), "--prototype", str(proto), *timing]) == 0
    other = prototype_file(tmp_path, back_z=7.0, name="other.toml")
    capsys.readouterr()
    assert main(["play", str(out), "--prototype", str(other), *timing]) == 2
    err = capsys.readouterr().err
    assert "made for another geometry" in err and "again with --prototype (" in err
    assert "panels.back.position_mm: result 5.0, prototype 7.0;" in err
    wider = prototype_file(tmp_path, "fov_x_deg = 24\nfov_y_deg = 24\n", name="wider.toml")
    assert main(["play", str(out), "--prototype", str(wider), *timing]) == 2
    assert "viewing.fov_x_deg: result 20.0, prototype 24.0" in capsys.readouterr().err


def test_explicit_layer_options_conflict_with_the_prototype(small_result, tmp_path, capsys):
    proto, _ = small_result
    base = ["synth", "--scene", "builtin:planes?views_y=5&views_x=5", "--out", str(tmp_path / "x"), "--prototype",
            str(proto), *QUICK]
    for extra, names in ((["--layer-depths", "0.5,-0.5"], ("--layer-depths 0.5,-0.5", "--prototype")),
                         (["--layer-scale", "2"], ("--layer-scale 2", "--prototype")),
                         (["--display", "pixel-sharing"], ("--prototype", "pixel-sharing"))):
        capsys.readouterr()
        assert main(base + extra) == 2
        err = capsys.readouterr().err
        assert all(n in err for n in names), err
    assert main(["synth", "--scene", "builtin:planes?views_y=5&views_x=5&height=20", "--out", str(tmp_path / "x"),
                 "--prototype", str(proto), *QUICK]) == 2
    assert "option height=20 and --prototype (which gives height=" in capsys.readouterr().err
    assert not (tmp_path / "x").exists()


def test_a_light_field_from_files_is_resampled_to_the_panels(tmp_path):
    rng = np.random.default_rng(0)
    views = rng.random((5, 5, 48, 64, 3)).astype(np.float32)
    (tmp_path / "lf").mkdir()
    for y in range(5):
        for x in range(5):
            write_exr(tmp_path / "lf" / f"view_{y}_{x}.exr", views[y, x])
    spec = str(tmp_path / "lf" / "view_{y}_{x}.exr")
    geometry = prototype_geometry(load_prototype(prototype_file(tmp_path)), (5, 5))
    with pytest.warns(UserWarning, match="changes its aspect ratio"):  # 64x48 onto 36x26
        fitted = fit_scene(open_scene(spec), geometry)
    h, w = geometry.target
    assert (fitted.lattice.height, fitted.lattice.width) == (h, w)
    expected = cv2.resize(views[1, 3], (w, h), interpolation=cv2.INTER_AREA)
    np.testing.assert_allclose(fitted.views[1, 3], expected, atol=1e-6)
    assert fitted.metadata["resampled"]["interpolation"] == "cv2.INTER_AREA"
    out = tmp_path / "files"
    with pytest.warns(UserWarning, match="changes its aspect ratio"):
        assert main(["synth", "--scene", spec, "--out", str(out), "--prototype", str(prototype_file(tmp_path)),
                     *QUICK, "--no-previews"]) == 0  # result.json is what is read
    assert json.loads((out / "result.json").read_text())["display_config"]["layer_shape"] == [30, 40]


def test_a_resampled_light_field_reopens_at_the_prototype_resolution(tmp_path, capsys):
    """result.json's scene names the resample (height, width), so that export and play --observe reopen the
    target at the panels' resolution, not the files'."""
    rng = np.random.default_rng(1)
    views = rng.random((5, 5, 39, 54, 3)).astype(np.float32)  # 54x39: the 36x26 target's aspect ratio
    (tmp_path / "lf").mkdir()
    for y in range(5):
        for x in range(5):
            write_exr(tmp_path / "lf" / f"view_{y}_{x}.exr", views[y, x])
    spec, proto, out = str(tmp_path / "lf" / "view_{y}_{x}.exr"), prototype_file(tmp_path), tmp_path / "files"
    assert main(["synth", "--scene", spec, "--out", str(out), "--prototype", str(proto), *QUICK]) == 0
    geometry = prototype_geometry(load_prototype(proto), (5, 5))
    h, w = geometry.target
    record = json.loads((out / "result.json").read_text())
    assert record["scene"] == f"{spec}?height={h}&width={w}"
    reopened = open_scene(record["scene"])
    assert (reopened.lattice.height, reopened.lattice.width) == (h, w)
    expected = cv2.resize(views[2, 4], (w, h), interpolation=cv2.INTER_AREA)
    np.testing.assert_allclose(reopened.views[2, 4], expected, atol=1e-6)
    quilt = tmp_path / "target.exr"
    assert main(["export", str(out), "--quilt", "--source", "target", "--out", str(quilt)]) == 0
    assert load_quilt(next(tmp_path.glob("target_qs*.exr"))).views.shape[2:4] == (h, w)
    assert main(["play", str(out), "--prototype", str(proto), "--virtual", "--observe", "--frames", "1", "--clock",
                 "simulated", "--timing", str(tmp_path / "t.json")]) == 0
    assert np.shape(json.loads((out / "observer.json").read_text())["view_psnr_db"]) == (5, 5)
    with pytest.raises(InputError, match="option height=20 and prototype"):  # a resample the prototype does not give
        fit_scene(open_scene(f"{spec}?height=20&width={w}"), geometry)
    with pytest.raises(InputError, match="both options height and width"):
        open_scene(f"{spec}?height=20")


def test_a_resampled_light_fields_bad_options_are_named(tmp_path, capsys):
    """An unknown option lists height and width among those accepted; a bad height= is written as --scene's."""
    (tmp_path / "lf").mkdir()
    for y in range(2):
        for x in range(2):
            write_exr(tmp_path / "lf" / f"view_{y}_{x}.exr", np.full((6, 8, 3), 0.5, np.float32))
    spec = str(tmp_path / "lf" / "view_{y}_{x}.exr")
    accepted = "accepted: aspect, columns, height, layer, rows, views_x, views_y, width"
    with pytest.raises(InputError, match=f"unknown light-field option\\(s\\) frames; {accepted}$"):
        open_scene(f"{spec}?frames=2&height=3&width=4")
    with pytest.raises(InputError, match="option height must be a positive integer, got 'tall'") as bad:
        open_scene(f"{spec}?height=tall&width=4")
    assert bad.value.fields == ("scene",)
    assert main(["synth", "--scene", f"{spec}?height=0&width=4", "--out", str(tmp_path / "out"), *QUICK]) == 2
    assert f"--scene {spec}?height=0&width=4: option height must be a positive integer, got '0'" in \
        capsys.readouterr().err


def test_a_rendered_scene_is_framed_for_the_viewer(tmp_path):
    geometry = prototype_geometry(load_prototype(prototype_file(tmp_path)), (5, 5))
    spec = fitted_spec("builtin:cornell?spp=4", geometry)
    options = dict(part.split("=") for part in spec.partition("?")[2].split("&"))
    h, w = geometry.target
    assert (int(options["height"]), int(options["width"])) == (h, w)
    assert float(options["view_slope"]) == pytest.approx(geometry.slope)
    assert float(options["fov"]) == pytest.approx(math.degrees(2 * math.atan(w * 0.25 / (2 * 400))))
    with pytest.raises(InputError, match="baseline and prototype") as error:
        fitted_spec("builtin:cornell?baseline=0.1", geometry)
    assert error.value.fields == ("scene", "prototype")  # synth writes them as --scene and --prototype
    out = tmp_path / "cornell"  # rendered by Mitsuba for that cone and resolution
    assert main(["synth", "--scene", "builtin:cornell?spp=1&views_y=5&views_x=5", "--out", str(out), "--prototype",
                 str(prototype_file(tmp_path)), *QUICK, "--no-previews"]) == 0  # result.json is what is read
    record = json.loads((out / "result.json").read_text())
    meta = record["scene_metadata"]
    assert meta["baseline"] == pytest.approx(meta["focus"] * geometry.slope)
    assert meta["fov_deg"] == pytest.approx(float(options["fov"]))
    assert record["display_config"]["layer_shape"] == [30, 40]


def test_multilayer_takes_one_layer_per_panel(tmp_path):
    proto = prototype_file(tmp_path, layers=3, back_z=4.0)
    out = tmp_path / "multi"
    assert main(["synth", "--display", "multilayer", "--scene", "builtin:planes?views_y=5&views_x=5", "--out",
                 str(out), "--prototype", str(proto), "--quiet", "--max-iterations", "2",
                 "--samples-per-iteration", "500", "--no-previews"]) == 0  # result.json is what is read
    config = json.loads((out / "result.json").read_text())["display_config"]
    assert config["layer_shape"] == [30, 40] and len(config["layer_depths"]) == 3
    assert config["layer_depths"][1] == pytest.approx(0.0)  # the middle panel on the display plane


def test_animate_and_dryrun_take_the_prototype(tmp_path, capsys):
    proto = prototype_file(tmp_path)
    anim = tmp_path / "anim"
    assert main(["animate", "--scene", "builtin:moving?frames=2&views_y=5&views_x=5", "--out", str(anim),
                 "--prototype", str(proto), *QUICK]) == 0
    frame = json.loads((anim / "frames" / "000" / "result.json").read_text())
    assert frame["display_config"]["layer_shape"] == [30, 40] and frame["geometry"]["prototype"] == "small"
    capsys.readouterr()
    other = prototype_file(tmp_path, back_z=6.0, name="other.toml")
    assert main(["play", str(anim), "--prototype", str(other), "--virtual", "--frames", "1", "--clock",
                 "simulated", "--timing", str(tmp_path / "t.json")]) == 2
    assert "made for another geometry" in capsys.readouterr().err
    dry = tmp_path / "dry"
    assert main(["dryrun", "--scene", "builtin:planes?views_y=5&views_x=5", "--out", str(dry), "--prototype",
                 str(proto), "--frames", "1", "--clock", "simulated", *QUICK]) == 0
    record = json.loads((dry / "result.json").read_text())
    assert record["display_config"]["layer_shape"] == [30, 40] and "geometry" in record


def test_hdr_synth_records_the_lcd_it_was_made_for(tmp_path):
    proto = tmp_path / "hdr.toml"
    proto.write_text("[viewing]\nviewer_distance_mm = 700\n" + PANEL.format(name="lcd", w=80, h=45, pitch=0.3, z=0)
                     + "[backlight]\nleds = [8, 4]\n")
    command = ["hdr", "synth", "builtin:hdr?height=90&width=160", "--method", "greedy", "--quiet"]
    assert main([*command, "--out", str(tmp_path / "hdr"), "--prototype", str(proto)]) == 0
    geometry = json.loads((tmp_path / "hdr" / "result.json").read_text())["geometry"]
    assert geometry["layer_shape"] == [45, 80] and geometry["viewing"]["viewer_distance_mm"] == 700.0
    assert geometry["panels"] == [{"name": "lcd", "resolution": [80, 45], "pixel_pitch_mm": 0.3, "position_mm": 0.0}]


def test_hdr_play_refuses_a_result_made_for_another_lcd(tmp_path, capsys):
    lcd = PANEL.format(name="lcd", w=80, h=45, pitch=0.3, z=0)
    backlight = "[backlight]\nleds = [8, 4]\nurl = 'virtual'\n"
    proto, other = tmp_path / "hdr.toml", tmp_path / "other.toml"
    proto.write_text(lcd + backlight)
    other.write_text(lcd.replace("0.3", "0.25") + backlight)
    assert main(["hdr", "synth", "builtin:hdr?height=90&width=160", "--method", "greedy", "--quiet", "--out",
                 str(tmp_path / "hdr"), "--prototype", str(proto)]) == 0
    play = ["hdr", "play", str(tmp_path / "hdr"), "--virtual", "--frames", "1"]
    assert main([*play, "--prototype", str(proto)]) == 0
    capsys.readouterr()
    assert main([*play, "--prototype", str(other)]) == 2
    err = capsys.readouterr().err
    assert "made for another geometry" in err and "again with --prototype (" in err
    assert "(panels.lcd.pixel_pitch_mm: result 0.3, prototype 0.25)" in err
