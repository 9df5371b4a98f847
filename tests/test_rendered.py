"""Mitsuba 3 scenes behind the renderer protocol (issue 19): a view rendered ray by ray against Mitsuba's own
sensor render, bit-for-bit reproducible rays whatever their batches, the depth range from the Cornell box's
known geometry, bad scene files and options as one line, a short synthesis on ``builtin:cornell``."""

from __future__ import annotations

import json

import numpy as np
import pytest

from hwdisplay.cli import main
from hwdisplay.scenes import open_scene
from hwdisplay.scenes.mitsuba_backend import load_backend

#: The Cornell box of ``mi.cornell_box()``: the camera at z = 3.9 looking down -z, its horizontal field of view,
#: the back wall at z = -1, the side walls' front edges at z = +1.
CAMERA_Z, FOV, BACK_WALL_Z, FRONT_Z = 3.9, 39.3077, -1.0, 1.0
FOCUS, BASELINE = 4.0, 0.1
SMALL = "builtin:cornell?views_y=3&views_x=3&height=16&width=16"


def sensor_render(mi, view_y: int, view_x: int, views: int, size: int, spp: int, seed: int) -> np.ndarray:
    """One view of the Cornell box through Mitsuba's own ``perspective`` sensor, written from the layout's
    definition: the camera moved by the baseline along right/down per view step, its frustum sheared by a
    principal-point offset (in film widths/heights) so that it frames the central view's rectangle of the plane
    at ``FOCUS``; a box filter, so a pixel is the mean of uniformly jittered samples as on the protocol."""
    nu_y, nu_x = view_y - (views - 1) / 2, view_x - (views - 1) / 2
    window = 2 * FOCUS * np.tan(np.radians(FOV) / 2)  # the rectangle's width (square views)
    x, y = BASELINE * nu_x, -BASELINE * nu_y
    sensor = mi.load_dict({
        "type": "perspective", "fov": FOV, "fov_axis": "x",
        "to_world": mi.ScalarTransform4f().look_at(origin=[x, y, CAMERA_Z], target=[x, y, 0], up=[0, 1, 0]),
        "principal_point_offset_x": -BASELINE * nu_x / window, "principal_point_offset_y": -BASELINE * nu_y / window,
        "film": {"type": "hdrfilm", "width": size, "height": size, "rfilter": {"type": "box"}, "pixel_format": "rgb"},
        "sampler": {"type": "independent", "sample_count": spp},
    })
    return np.array(mi.render(mi.load_dict(mi.cornell_box()), sensor=sensor, spp=spp, seed=seed), dtype=np.float64)


@pytest.mark.parametrize("view", [(1, 1), (0, 2)], ids=["central", "corner"])
def test_a_view_ray_by_ray_matches_mitsubas_own_sensor_within_the_monte_carlo_noise(view):
    """Threshold: the median absolute difference (over pixels and channels) between the protocol's view and
    Mitsuba's render is at most 1.3 times the median absolute difference between Mitsuba's render and two more of
    its own with other seeds, the noise of two independent estimates at this spp (32). Across 12 seeds the ratio
    ran 0.83-1.13 at 16 spp and the noise shrinks with spp; a view shifted by one pixel gives 1.6 or more, a
    mirrored one 3.8 or more. The image means agree within 4 standard errors of a difference of two renders."""
    size, spp = 16, 32
    scene = open_scene(f"{SMALL}&spp={spp}&focus={FOCUS}&baseline={BASELINE}")
    mi, _, _ = load_backend()
    ours = scene.render(scene.lattice.view_indices(0, *view)).reshape(size, size, 3).astype(np.float64)
    theirs = [sensor_render(mi, *view, 3, size, spp, seed) for seed in (1, 2, 3)]
    noise = np.median(np.abs(np.stack(theirs[1:]) - theirs[0]))
    assert np.median(np.abs(ours - theirs[0])) <= 1.3 * noise
    spread = (theirs[1] - theirs[0]).mean(axis=2).std() / np.sqrt(size * size)
    assert abs(ours.mean() - theirs[0].mean()) <= 4 * spread


def test_the_same_rays_in_other_batches_and_orders_give_identical_radiance():
    spec = f"{SMALL}&spp=4"
    lattice = open_scene(spec).lattice
    order = np.random.default_rng(5).permutation(lattice.size)[: lattice.size // 2]
    once = open_scene(spec)
    whole = once.render(order)
    again = open_scene(spec)
    pieces = np.concatenate([again.render(part) for part in np.array_split(order[::-1], 7)])[::-1]
    assert np.array_equal(whole, pieces)
    uncached = open_scene(spec).reference(order[::-1])[::-1]  # rendered as one batch in reverse
    assert np.array_equal(whole, uncached)
    assert not np.array_equal(whole, open_scene(f"{spec}&seed=1").render(order))  # the seed is used
    assert once.rays_rendered == order.size and once.metadata["samples_traced"] == 4 * order.size
    assert once.peak() == pytest.approx(float(np.quantile(whole, 0.999)))  # the peak from the rendered rays


def test_the_depth_range_is_the_cornell_boxs_from_its_back_wall_to_its_nearest_walls():
    scene = open_scene(f"{SMALL}&spp=1&focus={FOCUS}&baseline={BASELINE}")
    near, far = scene.depth_range()

    def disparity(z: float) -> float:  # pixels per view step of a point at depth z (the lattice's convention)
        return BASELINE * 16 * (1 / z - 1 / FOCUS) / (2 * np.tan(np.radians(FOV) / 2))

    assert far == pytest.approx(disparity(CAMERA_Z - BACK_WALL_Z), abs=1e-4)
    assert disparity(CAMERA_Z - 0.5) < near <= disparity(CAMERA_Z - FRONT_Z)
    assert scene.metadata["depth_range"] == [near, far] and scene.depth_range_source == "scene"
    assert scene.rays_rendered == 0 and scene.peak() is None  # found by intersection alone


BAD_XML = '<scene version="3.0.0">\n  <shape type="sphere"\n</scene>\n'
NO_MESH = ('<scene version="3.0.0"><shape type="obj"><string name="filename" value="meshes/gone.obj"/></shape>'
           '</scene>\n')
NO_TEXTURE = ('<scene version="3.0.0"><shape type="sphere"><bsdf type="diffuse"><texture name="reflectance" '
              'type="bitmap"><string name="filename" value="gone.png"/></texture></bsdf></shape></scene>\n')


@pytest.mark.parametrize("content, names", [(BAD_XML, "Parsing of XML file"), (NO_MESH, '"gone.obj"'),
                                            (NO_TEXTURE, '"gone.png"')], ids=["unparsable", "mesh", "texture"])
def test_a_bad_scene_file_is_one_line_naming_it_and_leaves_no_output(tmp_path, capsys, content, names):
    path = tmp_path / "scene.xml"
    path.write_text(content)
    out = tmp_path / "out"
    assert main(["synth", "--scene", str(path), "--out", str(out), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"hwdisplay synth: error: --scene {path}: Mitsuba cannot load it: ")
    assert err.count("\n") == 1 and names in err and str(path) in err.split("cannot load it: ")[1]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["scene.xml"]


@pytest.mark.parametrize("options, message", [
    ("spp=0", "option spp must be a positive integer, got 0"),
    ("spp=4&colour=red", "unknown option 'colour' for a Mitsuba scene (accepted: views_y, views_x, height, width, "
                         "spp, fov, baseline, focus, seed, view_slope)"),
    ("fov=180", "option fov must be at least 0.01 and below 180 degrees, got 180"),
    ("baseline=-1", "option baseline must be in [1e-06, 1e+06] scene units, got '-1'"),
    ("focus=1e-6&baseline=1e6", "baseline 1e+06, focus 1e-06 and fov 39.3077 give disparities up to 4.47999e+13 px per "
                                "view step, beyond ±1e+06"),
])
def test_a_bad_option_is_one_line_naming_it_and_leaves_no_output(tmp_path, capsys, options, message):
    spec = f"builtin:cornell?{options}"
    assert main(["synth", "--scene", spec, "--out", str(tmp_path / "out"), "--quiet"]) == 2
    assert capsys.readouterr().err == f"hwdisplay synth: error: --scene {spec}: {message}\n"
    assert not any(tmp_path.iterdir())


def test_a_scene_whose_integrator_traces_no_single_rays_is_one_line(tmp_path, capsys):
    path = tmp_path / "scene.xml"
    path.write_text('<scene version="3.0.0"><integrator type="ptracer"/><sensor type="perspective"/>'
                    '<shape type="sphere"/></scene>\n')
    assert main(["synth", "--scene", str(path), "--out", str(tmp_path / "out"), "--quiet"]) == 2
    assert capsys.readouterr().err == (f"hwdisplay synth: error: --scene {path}: its integrator "
                                       "ParticleTracerIntegrator traces no single rays (use a sampling integrator "
                                       "such as path)\n")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["scene.xml"]


def test_synth_on_the_cornell_box_reaches_a_sensible_psnr_and_reports_its_rendering(tmp_path, capsys):
    out = tmp_path / "out"
    spec = f"{SMALL}&spp=4"
    assert main(["synth", "--scene", spec, "--out", str(out), "--quiet", "--ray-budget", "0.5",
                 "--evaluate", "final"]) == 0
    result = json.loads((out / "result.json").read_text())
    assert result["scene"] == spec and result["psnr_db"] > 25
    assert 0 < result["rays_rendered"] <= result["rays_total"] and result["render_s"] > 0
    meta = result["scene_metadata"]
    assert meta["samples_traced"] == 4 * result["rays_rendered"] and meta["spp"] == 4
    assert meta["variant"] in ("llvm_ad_rgb", "cuda_ad_rgb")
