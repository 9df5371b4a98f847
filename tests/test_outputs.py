"""Result files that other tools read: the multi-part layer EXR (read back by the OpenEXR library), the gAMA 1.0
chunk of linear PNGs (parsed by hand from the PNG spec, and by Pillow), the perceived light field re-opened as a
scene, ``leds.csv`` with its header (and without, as older results have it) and the virtual backlight's record."""

from __future__ import annotations

import json
import zlib
from pathlib import Path

import cv2
import numpy as np
import OpenEXR
import pytest

from hwdisplay.displays.dual_layer import DualLayerDisplay
from hwdisplay.errors import InputError
from hwdisplay.io.hdr_results import read_hdr_result
from hwdisplay.io.results import write_result
from hwdisplay.scenes import open_scene
from hwdisplay.synthesis import SynthesisOptions, synthesize

SCENE = "builtin:planes?views_y=3&views_x=3&height=16&width=20"
SLICE = "builtin:planes?views_y=1&views_x=5&height=1&width=20"  # a 2D slice: the epipolar layout
HDR = "builtin:comet?frames=2&height=36&width=64"


def solve(spec: str, out: Path):
    scene = open_scene(spec)
    display = DualLayerDisplay.for_scene(scene, seed=0)
    options = SynthesisOptions(method="adaptive", samples_per_iteration=400, solver_iterations=5, max_iterations=3,
                               evaluate="final", seed=0)
    result = synthesize(scene, display, options)
    return result, write_result(result, out)


@pytest.fixture(scope="module")
def solved(tmp_path_factory):
    return solve(SCENE, tmp_path_factory.mktemp("outputs") / "result")


def png_chunks(path: Path) -> list[tuple[bytes, bytes, int]]:
    """``(type, data, crc)`` of every chunk of a PNG file, parsed from the PNG spec (Sec. 5.2-5.3)."""
    data = path.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    chunks, at = [], 8
    while at < len(data):
        length = int.from_bytes(data[at : at + 4], "big")
        kind, body = data[at + 4 : at + 8], data[at + 8 : at + 8 + length]
        chunks.append((kind, body, int.from_bytes(data[at + 8 + length : at + 12 + length], "big")))
        at += 12 + length
    return chunks


def assert_linear_png(path: Path) -> None:
    """gAMA of 100000 (gamma 1.0) before the first IDAT, every chunk's CRC valid; Pillow reads gamma 1.0."""
    chunks = png_chunks(path)
    kinds = [kind for kind, _, _ in chunks]
    assert kinds[0] == b"IHDR" and kinds[-1] == b"IEND" and kinds.count(b"gAMA") == 1
    assert kinds.index(b"gAMA") < kinds.index(b"IDAT")
    assert all(zlib.crc32(kind + body) == crc for kind, body, crc in chunks)
    assert int.from_bytes(chunks[kinds.index(b"gAMA")][1], "big") == 100000
    from PIL import Image

    with Image.open(path) as image:
        assert image.info["gamma"] == pytest.approx(1.0)


def test_the_layers_are_one_multipart_exr_equal_to_the_layer_files(solved):
    result, out = solved
    layers = result.display.parameters()
    with OpenEXR.File(str(out / "layers" / "layers.exr"), separate_channels=True) as exr:
        parts = {part.name(): {name: c.pixels.copy() for name, c in part.channels.items()} for part in exr.parts}
    assert list(parts) == ["front", "back"] == list(layers)
    for name, frames in layers.items():
        assert sorted(parts[name]) == sorted(f"s{m:02d}.{c}" for m in range(len(frames)) for c in "RGB")
        for m in range(len(frames)):
            stacked = np.stack([parts[name][f"s{m:02d}.{c}"] for c in "RGB"], axis=2)
            with OpenEXR.File(str(out / "layers" / f"{name}_{m:02d}.exr"), separate_channels=True) as single:
                assert np.array_equal(stacked, np.stack([single.channels()[c].pixels for c in "RGB"], axis=2))
            png = cv2.imread(str(out / "layers" / f"{name}_{m:02d}.png"), cv2.IMREAD_UNCHANGED)[:, :, ::-1]
            assert png.dtype == np.uint16
            assert np.abs(png / 65535.0 - stacked).max() <= 0.5 / 65535 + 1e-7


def test_linear_pngs_say_gamma_1_and_the_srgb_previews_do_not(solved, tmp_path):
    from hwdisplay.io.transparencies import write_transparency

    _, out = solved
    for path in sorted((out / "layers").glob("*.png")):
        assert_linear_png(path)
    write_transparency(tmp_path / "sheet.png", np.full((4, 6, 3), 0.5), dpi=300, dots=1)
    assert_linear_png(tmp_path / "sheet.png")
    assert b"pHYs" in [kind for kind, _, _ in png_chunks(tmp_path / "sheet.png")]
    preview = next((out / "views").glob("perceived_*.png"))
    assert b"gAMA" not in [kind for kind, _, _ in png_chunks(preview)]


@pytest.mark.parametrize("spec", [SCENE, SLICE])
def test_the_perceived_light_field_reopens_as_a_scene(solved, tmp_path, spec):
    result, out = solved if spec == SCENE else solve(spec, tmp_path / "slice")
    path = out / "views" / "perceived.exr"
    assert any((out / "views").glob("perceived_*.png"))  # beside the previews
    scene = open_scene(str(path))
    lat = result.scene.lattice
    assert scene.lattice.shape == lat.shape
    forward = result.display.forward(np.arange(lat.size))
    assert np.abs(scene.reference(np.arange(lat.size)) - forward).max() <= 1e-6


@pytest.fixture(scope="module")
def hdr_result(tmp_path_factory):
    from hwdisplay.cli import main

    out = tmp_path_factory.mktemp("hdr") / "result"
    assert main(["hdr", "synth", HDR, "--leds", "8x4", "--method", "greedy", "--quiet", "--out", str(out)]) == 0
    return out


def test_leds_csv_has_a_header_and_is_read_with_or_without_it(hdr_result, tmp_path):
    lines = (hdr_result / "leds.csv").read_text().splitlines()
    assert lines[0] == ",".join(f"led_{k}" for k in range(32)) and len(lines) == 3
    levels = np.loadtxt(hdr_result / "leds.csv", delimiter=",", skiprows=1)
    assert np.array_equal(read_hdr_result(hdr_result).leds, levels)
    assert_linear_png(hdr_result / "lcd" / "lcd_000.png")
    old = tmp_path / "old"  # a result written before the header: rows of numbers only
    old.mkdir()
    for name in ("result.json", "lcd"):
        (old / name).symlink_to(hdr_result / name)
    np.savetxt(old / "leds.csv", levels, delimiter=",", fmt="%.6f")
    assert np.array_equal(read_hdr_result(old).leds, levels)
    (old / "leds.csv").write_text("led_0,led_1\n" + "\n".join(lines[1:]) + "\n")
    with pytest.raises(InputError) as error:
        read_hdr_result(old)
    assert str(error.value) == f"{old / 'leds.csv'}: the header names 2 columns, the rows have 32"


def test_the_virtual_backlight_writes_the_levels_it_was_sent(hdr_result, tmp_path, capsys):
    from hwdisplay.cli import main

    record = tmp_path / "played.csv"
    assert main(["hdr", "play", str(hdr_result), "--virtual", "--frames", "3", "--led-record", str(record)]) == 0
    assert f"LED record -> {record}" in capsys.readouterr().out
    lines = record.read_text().splitlines()
    assert lines[0] == "shown,frame,time_s," + ",".join(f"led_{k}" for k in range(32))
    rows = np.array([[float(v) for v in line.split(",")] for line in lines[1:]])
    leds = np.loadtxt(hdr_result / "leds.csv", delimiter=",", skiprows=1)
    assert rows[:, :2].tolist() == [[0, 0], [1, 1], [2, 0]]  # shown frame, animation frame (wrapping)
    assert np.all(np.diff(rows[:, 2]) > 0)
    assert np.array_equal(rows[:, 3:], leds[[0, 1, 0]])
    assert main(["hdr", "play", str(hdr_result), "--virtual", "--frames", "1", "--led-record", str(record)]) == 0
    assert len(record.read_text().splitlines()) == 2  # an earlier record is replaced
    other = tmp_path / "notes.csv"
    other.write_text("keep me\n")
    assert main(["hdr", "play", str(hdr_result), "--virtual", "--led-record", str(other)]) == 2
    assert capsys.readouterr().err == (f"hwdisplay hdr play: error: --led-record {other}: exists and is not an LED "
                                       "record; name a new file\n")
    assert other.read_text() == "keep me\n"


def test_hdr_play_of_a_result_records_into_it_by_default(hdr_result, capsys):
    from hwdisplay.cli import main

    assert main(["hdr", "play", str(hdr_result), "--virtual", "--frames", "2"]) == 0
    assert json.loads((hdr_result / "result.json").read_text())["display"] == "hdr"
    lines = (hdr_result / "leds_played.csv").read_text().splitlines()
    assert len(lines) == 3 and lines[0].startswith("shown,frame,time_s,led_0,")


def test_a_perceived_light_field_over_the_limit_is_left_to_the_previews(tmp_path, monkeypatch):
    import hwdisplay.io.results as results

    monkeypatch.setattr(results, "MAX_PERCEIVED_BYTES", 1024)  # the slice is 5 × 20 × 3 float32: 1200 bytes
    with pytest.warns(UserWarning, match=r"views/perceived\.exr not written: the perceived light field is 0\.0 GiB "
                                         r"of float32, more than 0 MiB \(the previews are written\)"):
        _, out = solve(SLICE, tmp_path / "slice")
    assert not (out / "views" / "perceived.exr").exists() and (out / "views" / "perceived_epi.png").is_file()
