"""The content's depth range (issue 18): known to a built-in scene, read from an HCI folder's parameters.cfg,
estimated from the views of folders the program did not make and of a Mitsuba render, the default with a
warning where the views show no reliable parallax, and --layer-depths winning over a range it disagrees with."""

from __future__ import annotations

import json
import warnings
from pathlib import Path

import numpy as np
import pytest

from benchmarks.placement import CARDS_OPTIONS, FOLDER_SCENE, write_cards, write_hci
from hwdisplay.cli import main
from hwdisplay.errors import DeviceError
from hwdisplay.scenes import open_scene
from hwdisplay.scenes.depth import ESTIMATE_SHARE, FIRST_SHARE, STABILITY, _stable, content_range, estimate_range
from hwdisplay.scenes.lightfield import LightFieldScene


def within(found: tuple[float, float], truth: tuple[float, float], tolerance: float = 0.15) -> bool:
    """Each end of ``found`` (nearest, farthest) within ``tolerance`` of the true end's magnitude."""
    return all(abs(f - t) <= tolerance * abs(t) for f, t in zip(found, truth, strict=True))


@pytest.fixture(scope="module")
def folders(tmp_path_factory) -> dict[float, Path]:
    """HCI folders (8-bit sRGB PNGs) of builtin:planes at three disparities; only ±0.8's cfg gives its range."""
    root = tmp_path_factory.mktemp("hci")
    out = {}
    for depth, with_range in ((0.3, False), (0.8, True), (1.6, False)):
        source = open_scene(FOLDER_SCENE.format(depth=depth))
        out[depth] = write_hci(source, root / f"planes-{depth:g}", source.depth_range() if with_range else None)
    return out


def test_a_builtin_scene_and_a_folder_cfg_give_the_range_outright(folders):
    builtin = content_range(open_scene("builtin:planes?depth=0.4"))
    assert (builtin.near, builtin.far, builtin.source, builtin.rays) == (0.4, -0.4, "scene", 0)
    scene = open_scene(str(folders[0.8]))
    found = content_range(scene)
    assert (found.near, found.far, found.source, found.rays, scene.rays_rendered) == (0.8, -0.8, "file", 0, 0)


@pytest.mark.parametrize("depth", [0.3, 0.8, 1.6])
def test_the_range_estimated_from_8bit_views_is_within_15_percent(folders, depth):
    scene = open_scene(str(folders[depth]))
    found = estimate_range(scene)
    assert found.source == "estimated" and within((found.near, found.far), (depth, -depth)), found
    assert 0.2 < found.confidence <= 1
    assert found.rays == scene.rays_rendered <= ESTIMATE_SHARE * scene.lattice.size + scene.lattice.views * 64


def test_the_estimate_takes_more_lines_only_while_its_halves_disagree(folders, monkeypatch):
    """The ±1.6 and ±0.3 folders' first stage of lines gives a stable range (about 1.4 % of the rays); held to
    half the tolerance, the ±0.3 folder's halves (its near plane crossed by few of the first lines) disagree, so it
    goes on to the last stage; within 15 % of the truth either way."""
    quick, first = (estimate_range(open_scene(str(folders[depth]))) for depth in (1.6, 0.3))
    size = open_scene(str(folders[0.3])).lattice.size
    assert max(quick.rays, first.rays) <= 2 * FIRST_SHARE * size
    monkeypatch.setattr("hwdisplay.scenes.depth.STABILITY", STABILITY / 2)
    slow = estimate_range(open_scene(str(folders[0.3])))
    assert 2 * FIRST_SHARE * size < slow.rays <= ESTIMATE_SHARE * size + 9 * 64
    for found, depth in ((quick, 1.6), (first, 0.3), (slow, 0.3)):
        assert within((found.near, found.far), (depth, -depth)), (found, depth)


def test_a_range_is_stable_where_both_halves_of_the_lines_give_its_ends():
    halves = np.random.default_rng(0).uniform(-1, 1, (2, 500))
    assert _stable(halves.ravel(), tuple(halves), 2000)
    shy = np.clip(halves[1], -1, 0.5)  # one half of the lines never sees the near end
    assert not _stable(np.concatenate([halves[0], shy]), (halves[0], shy), 2000)
    few = halves[:, :40]  # fewer than MIN_PIXELS in each half
    assert not _stable(few.ravel(), tuple(few), 200)


def test_a_folder_without_a_range_is_estimated_through_content_range(folders):
    found = content_range(open_scene(str(folders[1.6])))
    assert found.source == "estimated" and within((found.near, found.far), (1.6, -1.6))


def test_a_mitsuba_render_is_estimated_within_15_percent_of_its_first_hits(tmp_path):
    spec = f"{write_cards(tmp_path / 'cards.xml')}?{CARDS_OPTIONS}"
    try:
        scene = open_scene(spec)
    except DeviceError as error:  # no Mitsuba backend on this machine
        pytest.skip(str(error))
    found = estimate_range(scene)
    assert found.source == "estimated" and within((found.near, found.far), scene.depth_range()), found


def test_views_with_no_consistent_parallax_take_the_default_with_one_warning():
    noise = np.random.default_rng(0).random((9, 9, 32, 48, 3), dtype=np.float32)  # every view its own image
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        found = estimate_range(LightFieldScene(noise, "noise"))
    assert (found.near, found.far, found.source) == (0.5, -0.5, "default")
    assert len(caught) == 1 and str(caught[0].message).startswith(
        f"noise: the depth range could not be estimated (only {100 * found.confidence:.1f}% of the sampled pixels")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        flat = estimate_range(LightFieldScene(np.full((5, 5, 16, 16, 3), 0.4, np.float32), "flat"))
    assert flat.source == "default" and not caught  # nothing to see parallax in: no placement is better


def test_layer_depths_win_over_a_range_they_disagree_with_in_one_warning_line(folders, tmp_path, capsys):
    out = tmp_path / "out"
    code = main(["synth", "--scene", str(folders[1.6]), "--out", str(out), "--quiet", "--layer-depths", "4,-4",
                 "--ray-budget", "0.1", "--max-iterations", "1"])
    err = capsys.readouterr().err.splitlines()
    assert code == 0 and len(err) == 1
    assert err[0].startswith("hwdisplay: warning: --layer-depths 4,-4 disagrees with the content's depth range 1.6")
    record = json.loads((out / "result.json").read_text())
    assert record["display_config"]["layer_depths"] == [4.0, -4.0] and record["layer_depths_source"] == "option"
    assert record["depth_range_source"] == "estimated" and within(record["depth_range"], (1.6, -1.6))
    assert record["depth_range_estimate"]["rays"] <= record["rays_rendered"]


def test_a_malformed_cfg_range_is_one_line_exit_2(folders, tmp_path, capsys):
    folder = write_hci(open_scene("builtin:planes?views_y=3&views_x=3&height=8&width=8"), tmp_path / "bad")
    (folder / "parameters.cfg").write_text("[extrinsics]\nnum_cams_x = 3\nnum_cams_y = 3\n[meta]\ndisp_min = 2\n"
                                           "disp_max = 1\n")
    assert main(["synth", "--scene", str(folder), "--out", str(tmp_path / "out"), "--quiet"]) == 2
    err = capsys.readouterr().err.splitlines()
    assert err == [f"hwdisplay synth: error: {folder / 'parameters.cfg'}: [meta] disp_min = '2', disp_max = '1': "
                   "expected finite numbers with disp_min <= disp_max"]
    assert not (tmp_path / "out").exists()


def test_a_small_two_row_folder_says_why_no_range_and_layer_depths_silence_the_advice(tmp_path, capsys):
    """Too few pixels for an estimate is said as such (not as a share of distinct matches); the sweep over
    2 view rows leaks no numpy RuntimeWarning; with --layer-depths the estimate only checks them, so its
    advice to give them is not printed."""
    folder = write_hci(open_scene("builtin:planes?views_y=2&views_x=3&height=8&width=12"), tmp_path / "small")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        found = estimate_range(open_scene(str(folder)))
    assert found.source == "default" and [issubclass(w.category, UserWarning) for w in caught] == [True]
    assert caught[0].message.fields == ("layer_depths",)  # the command line advises --layer-depths
    assert "fewer than the 64 an estimate needs" in str(caught[0].message), caught[0].message
    assert "% of the sampled pixels" not in str(caught[0].message)
    out = tmp_path / "out"
    assert main(["synth", "--scene", str(folder), "--out", str(out), "--quiet", "--layer-depths", "0.5,-0.5",
                 "--max-iterations", "1"]) == 0
    assert capsys.readouterr().err == ""
    assert json.loads((out / "result.json").read_text())["depth_range_source"] == "option"
