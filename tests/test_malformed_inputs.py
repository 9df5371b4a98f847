"""Every bad input is one line (issue 17): the audit's cases of nested TOML, overflowing depths, tampered
results and over-long paths, and a seeded generator of malformed inputs across EXR, PNG, light-field folders,
TOML, options and tampered results.

The generated cases run in one subprocess (:func:`run_cases`), each through ``hwdisplay.cli.main`` with file
descriptors 1 and 2 captured (where libraries write past ``sys.stderr``), under an address-space limit well
above the memory budget it sets: a size check that failed to fire would end in a ``MemoryError``, not in the
budget's line. Every case must exit 2 with one ``hwdisplay …: error: …`` line, no traceback, and leave the tree
of inputs as it was (nothing added, nothing removed, nothing rewritten).
"""

import json
import os
import re
import shutil
import struct
import subprocess
import sys
import warnings
import zlib
from pathlib import Path

import cv2
import numpy as np
import OpenEXR
import pytest

from hwdisplay.cli import main

SEED = 17
#: The runner's address-space limit (RLIMIT_AS) and the memory budget it runs with.
ADDRESS_SPACE = 4 << 30
BUDGET = "1G"
SCENE = "builtin:planes?views_y=3&views_x=3&height=8&width=8"
HDR_SCENE = "builtin:hdr?height=8&width=8"
ERROR_LINE = r"^hwdisplay(?: [a-z]+){0,2}: error: \S.*$"


# -- the audit's cases, in-process ---------------------------------------------------------------------------
def one_line(capfd, argv, code=2) -> str:
    try:
        status = main(argv)
    except SystemExit as exit_:  # argparse's usage errors
        status = exit_.code
    err = capfd.readouterr().err
    assert status == code and len(err.splitlines()) == 1 and "Traceback" not in err, err
    return err.strip()


@pytest.fixture(scope="module")
def lf_result(tmp_path_factory) -> Path:
    """A light-field result written by ``synth`` (one iteration on a 3 × 3 × 8 × 8 scene)."""
    out = tmp_path_factory.mktemp("lf") / "result"
    assert main(["synth", "--scene", SCENE, "--out", str(out), "--quiet", "--max-iterations", "1",
                 "--samples-per-iteration", "200"]) == 0
    return out


@pytest.fixture(scope="module")
def hdr_result(tmp_path_factory) -> Path:
    """An HDR result written by ``hdr synth`` (greedy, 8 × 8 pixels, 2 × 2 LEDs)."""
    out = tmp_path_factory.mktemp("hdr") / "result"
    assert main(["hdr", "synth", HDR_SCENE, "--leds", "2x2", "--method", "greedy", "--quiet", "--out", str(out)]) == 0
    return out


@pytest.mark.parametrize("text", ["a = " + "[" * 100_000 + "]" * 100_000,
                                  "a = " + "{b = " * 100_000 + "1" + "}" * 100_000])
def test_deeply_nested_toml_is_one_line(tmp_path, capfd, lf_result, text):
    (tmp_path / "p.toml").write_text(text + "\n")
    err = one_line(capfd, ["play", str(lf_result), "--virtual", "--prototype", str(tmp_path / "p.toml")])
    assert err == f"hwdisplay play: error: {tmp_path / 'p.toml'}: arrays or tables nested too deeply to parse (a " \
                  "prototype or profile needs a few levels)"


def test_overflowing_depths_are_one_line(tmp_path, capfd):
    err = one_line(capfd, ["synth", "--scene", SCENE, "--out", str(tmp_path / "o"), "--layer-depths=1e308,-1e308"])
    assert "--layer-depths 1e+308,-1e+308 with --layer-scale 1 make each layer inf x inf pixels" in err
    err = one_line(capfd, ["synth", "--scene", SCENE + "&depth=1e308", "--out", str(tmp_path / "o"),
                           "--display", "multilayer"])
    assert "option depth=1e308 is beyond ±1e+06" in err
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("edit, message", [
    ({"layer_shape": 5}, "display_config.layer_shape must be [height, width], two integers >= 1, got 5"),
    ({"layer_shape": [14]}, "display_config.layer_shape must be [height, width], two integers >= 1, got [14]"),
    ({"margin": [-5, -5]}, "display_config.margin must be [y, x], two integers >= 0, got [-5, -5]"),
    ({"margin": [2, 2]}, "display_config.margin is [2, 2], but its lattice and layer geometry give [1, 1]"),
    ({"layer_scale": 0}, "display_config.layer_scale must be a number in (0, 16], got 0"),
])
def test_a_tampered_display_config_is_refused_before_playing(tmp_path, capfd, lf_result, edit, message):
    copy = shutil.copytree(lf_result, tmp_path / "r")
    record = json.loads((copy / "result.json").read_text())
    record["display_config"].update(edit)
    (copy / "result.json").write_text(json.dumps(record))
    before = sorted(p.relative_to(copy) for p in copy.rglob("*"))
    for extra in ([], ["--observe"]):
        err = one_line(capfd, ["play", str(copy), "--virtual", "--frames", "1", *extra])
        assert err == f"hwdisplay play: error: {copy / 'result.json'}: {message}" or message in err
    assert sorted(p.relative_to(copy) for p in copy.rglob("*")) == before  # no timing.json, no observer.json


def animation_of(lf: Path, target: Path, frames: object, folders: tuple[str, ...]) -> Path:
    """An animation result made by hand of copies of the light-field result ``lf`` in ``frames/FOLDER`` and
    a ``result.json`` saying ``frames``."""
    record = json.loads((lf / "result.json").read_text())
    (target / "frames").mkdir(parents=True)
    for folder in folders:
        shutil.copytree(lf, target / "frames" / folder)
    (target / "result.json").write_text(json.dumps({"display": record["display"], "scene": SCENE, "frames": frames,
                                                    "display_config": record["display_config"]}))
    return target


def test_a_bad_led_grid_is_its_error_alone(tmp_path, capfd):
    """``hdr synth`` refuses an LED grid finer than the target before it warns that the target clips."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        err = one_line(capfd, ["hdr", "synth", HDR_SCENE, "--exposure", "100", "--leds", "9x9", "--out",
                               str(tmp_path / "o")])
    assert err == "hwdisplay hdr synth: error: an LED grid of 9x9 is finer than the 8x8 image"
    assert [str(w.message) for w in caught] == [] and list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("frames, folders, message", [
    (5, ("000", "001"), "frames is 5, but {dir} holds 2 frame folder(s)"),
    (1, ("000", "001"), "frames is 1, but {dir} holds 2 frame folder(s)"),
    (2, ("000", "002"), "frames is 2, but {dir} holds 002, not only the frame folders 000 to 001"),
    ("2", ("000", "001"), 'frames must be an integer >= 1, got "2"'),
])
def test_an_animation_whose_frames_disagree_with_its_folders_is_refused(tmp_path, capfd, lf_result, frames,
                                                                        folders, message):
    result = animation_of(lf_result, tmp_path / "a", frames, folders)
    before = sorted(p.relative_to(result) for p in result.rglob("*"))
    err = one_line(capfd, ["play", str(result), "--virtual", "--frames", "1"])
    assert err == f"hwdisplay play: error: {result / 'result.json'}: " + message.format(dir=result / "frames")
    assert sorted(p.relative_to(result) for p in result.rglob("*")) == before


def test_an_animation_whose_frames_agree_with_its_folders_is_read(tmp_path, lf_result):
    """The check refuses no animation that says its folders right (a hand-made one of copies, read whole)."""
    from hwdisplay.drivers.sequence import read_result_layers

    one = read_result_layers(lf_result)
    sequence = read_result_layers(animation_of(lf_result, tmp_path / "a", 3, ("000", "001", "002")))
    assert sequence.names == one.names and all(sequence.layers[n].shape == (3, *one.layers[n].shape[1:])
                                               for n in one.names)
    assert all(np.array_equal(sequence.layers[n][2], one.layers[n][0]) for n in one.names)


def test_long_paths_name_their_option(tmp_path, capfd):
    name = "n" * 5000
    err = one_line(capfd, ["synth", "--scene", str(tmp_path / name), "--out", str(tmp_path / "o")])
    assert err == f"hwdisplay synth: error: --scene {str(tmp_path / name)[:40]}…: a file name of 5000 bytes, " \
                  "longer than the 255 a file system takes"
    err = one_line(capfd, ["synth", "--scene", SCENE, "--out", str(tmp_path / name)])
    assert err.startswith("hwdisplay synth: error: --out ") and "a file name of 5000 bytes" in err
    err = one_line(capfd, ["play", str(tmp_path / ("d/" * 3000)), "--virtual"])
    assert err.startswith("hwdisplay play: error: RESULT_DIR ") and "a path of" in err
    assert list(tmp_path.iterdir()) == []


def test_a_png_of_only_a_signature_or_width_zero_is_our_one_line(tmp_path, capfd):
    (tmp_path / "sig.png").write_bytes(b"\x89PNG\r\n\x1a\n")
    (tmp_path / "w0.png").write_bytes(png_file(0, 4, 8, 2, b""))
    err = one_line(capfd, ["synth", "--display", "pixel-sharing", "--scene", str(tmp_path / "sig.png"),
                           "--out", str(tmp_path / "o")])
    assert err.endswith("sig.png: a PNG file without a whole IHDR header chunk first (8 bytes; truncated?)")
    err = one_line(capfd, ["synth", "--display", "pixel-sharing", "--scene", str(tmp_path / "w0.png"),
                           "--out", str(tmp_path / "o")])
    assert err.endswith("w0.png: the PNG header gives 0 x 4 pixels (each side must be 1-2147483647)")


def test_export_writes_over_no_file_it_did_not_write(tmp_path, capfd, lf_result):
    """A quilt exported into a folder replaces an earlier quilt, never another program's file of its name, a
    folder or a link (item 1's rule for a single file)."""
    name = "perceived_qs3x1a1.png"
    (tmp_path / name).write_text("theirs\n")
    assert one_line(capfd, ["export", str(lf_result), "--quilt", "--out", str(tmp_path)]) == \
        f"hwdisplay export: error: --out {tmp_path / name}: exists and is not a PNG image; not overwritten"
    assert (tmp_path / name).read_text() == "theirs\n"
    (tmp_path / "mine").mkdir()
    assert main(["export", str(lf_result), "--quilt", "--out", str(tmp_path / "mine")]) == 0
    assert main(["export", str(lf_result), "--quilt", "--out", str(tmp_path / "mine")]) == 0  # its own: replaced
    (tmp_path / "f_qs3x1a1.png").mkdir()
    (tmp_path / "l_qs3x1a1.png").symlink_to(tmp_path / name)
    capfd.readouterr()
    for stem, kind in (("f", "folder"), ("l", "link")):
        assert one_line(capfd, ["export", str(lf_result), "--quilt", "--out", str(tmp_path / f"{stem}.png")]) == \
            f"hwdisplay export: error: --out {tmp_path / f'{stem}_qs3x1a1.png'}: is a {kind}; not overwritten"
    assert (tmp_path / name).read_text() == "theirs\n" and sorted(p.name for p in (tmp_path / "mine").iterdir()) \
        == [name]


# -- writing malformed inputs --------------------------------------------------------------------------------
def chunk(kind: bytes, data: bytes) -> bytes:
    return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))


def png_file(width: int, height: int, depth: int, colour: int, idat: bytes, extra: bytes = b"") -> bytes:
    """A PNG written by hand: signature, IHDR (any values), ``extra`` chunks, one IDAT, IEND."""
    ihdr = struct.pack(">IIBBBBB", width, height, depth, colour, 0, 0, 0)
    return b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + extra + chunk(b"IDAT", idat) + chunk(b"IEND", b"")


def good_png(rng, size=8) -> bytes:
    ok, data = cv2.imencode(".png", rng.integers(0, 256, (size, size, 3), dtype=np.uint8))
    return data.tobytes()


def idat_end(png: bytes) -> int:
    """The offset just past the last IDAT chunk (a cut or a flipped bit before it breaks the image)."""
    position, end = 8, 8
    while position < len(png):
        length, kind = struct.unpack(">I4s", png[position:position + 8])
        position += 12 + length
        if kind == b"IDAT":
            end = position
    return end


def exr_file(path: Path, channels: dict, **header) -> Path:
    OpenEXR.File({"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage, **header},
                 channels).write(str(path))
    return path


def patched_box(data: bytes, name: bytes, values: tuple[int, int, int, int]) -> bytes:
    """EXR bytes with the box2i attribute ``name`` set to ``values`` (x_min, y_min, x_max, y_max)."""
    at = data.index(name + b"\x00box2i\x00") + len(name) + 7 + 4
    return data[:at] + struct.pack("<4i", *values) + data[at + 16:]


def hci_folder(folder: Path, cfg: str | bytes | None, views: dict[str, bytes]) -> Path:
    folder.mkdir(parents=True)
    if cfg is not None:
        (folder / "parameters.cfg").write_bytes(cfg if isinstance(cfg, bytes) else cfg.encode())
    for name, data in views.items():
        (folder / name).write_bytes(data)
    return folder


class Cases:
    """The generated cases: ``argv`` per case id, each expected to exit 2; inputs written under ``root``."""

    def __init__(self, root: Path, rng: np.random.Generator) -> None:
        self.root, self.rng, self.cases = root, rng, []
        (root / "out").mkdir()

    def add(self, name: str, argv: list[str]) -> None:
        self.cases.append({"id": f"{len(self.cases):03d}-{name}", "argv": [str(a) for a in argv]})

    def out(self) -> str:
        return str(self.root / "out" / f"o{len(self.cases)}")

    def file(self, folder: str, name: str, data: bytes) -> Path:
        path = self.root / folder / name
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_bytes(data)
        return path

    # PNG: each malformed image as a pixel-sharing target, the second view of an HCI folder or of a grid
    def png(self, name: str, data: bytes) -> None:
        n, good = len(self.cases), good_png(self.rng)
        context = ("image", "hci", "grid")[n % 3]
        if context == "image":
            scene = self.file("png", f"{n}.png", data)
            self.add(f"png-{name}-image", ["synth", "--display", "pixel-sharing", "--scene", scene, "--out",
                                           self.out()])
        elif context == "hci":
            folder = hci_folder(self.root / "png" / f"hci{n}", "num_cams_x = 2\nnum_cams_y = 1\n",
                                {"input_Cam000.png": good, "input_Cam001.png": data})
            self.add(f"png-{name}-hci", ["synth", "--scene", folder, "--out", self.out()])
        else:
            self.file(f"png/grid{n}", "v_0_0.png", good)
            self.file(f"png/grid{n}", "v_0_1.png", data)
            self.add(f"png-{name}-grid", ["synth", "--scene", self.root / "png" / f"grid{n}" / "v_{y}_{x}.png",
                                          "--out", self.out()])

    # EXR: each malformed file as a pixel-sharing target, a tiled light field, an HDR target or a grid view
    def exr(self, name: str, path: Path, contexts=("image", "tiled", "hdr", "grid")) -> None:
        context = contexts[len(self.cases) % len(contexts)]
        if context == "image":
            argv = ["synth", "--display", "pixel-sharing", "--scene", path]
        elif context == "tiled":
            argv = ["synth", "--scene", f"{path}?views_y=1&views_x=1"]
        elif context == "hdr":
            argv = ["hdr", "synth", path, "--quiet"]
        else:
            folder = self.root / "exr" / f"grid{len(self.cases)}"
            folder.mkdir(parents=True)
            exr_file(folder / "v_0_0.exr", {"RGB": np.full((8, 8, 3), 0.5, np.float32)})
            shutil.copyfile(path, folder / "v_0_1.exr")
            argv = ["synth", "--scene", folder / "v_{y}_{x}.exr"]
        self.add(f"exr-{name}-{context}", [*argv, "--out", self.out()])


def png_cases(c: Cases) -> None:
    rng, sig = c.rng, b"\x89PNG\r\n\x1a\n"
    raw = zlib.compress(b"".join(b"\x00" + bytes(24) for _ in range(8)))  # a valid 8 x 8 RGB IDAT
    fixed = {
        "empty": b"", "signature": sig, "half-ihdr": sig + chunk(b"IHDR", bytes(13))[:15],
        "width0": png_file(0, 8, 8, 2, raw), "height0": png_file(8, 0, 8, 2, raw),
        "width2^31": png_file(1 << 31, 8, 8, 2, raw), "depth3": png_file(8, 8, 3, 2, raw),
        "colour5": png_file(8, 8, 8, 5, raw), "palette16": png_file(8, 8, 16, 3, raw),
        "compression1": sig + chunk(b"IHDR", struct.pack(">IIBBBBB", 8, 8, 8, 2, 1, 0, 0)) + chunk(b"IEND", b""),
        "filter1": sig + chunk(b"IHDR", struct.pack(">IIBBBBB", 8, 8, 8, 2, 0, 1, 0)) + chunk(b"IEND", b""),
        "interlace2": sig + chunk(b"IHDR", struct.pack(">IIBBBBB", 8, 8, 8, 2, 0, 0, 2)) + chunk(b"IEND", b""),
        "ihdr-crc": png_file(8, 8, 8, 2, raw)[:29] + b"\x00\x00\x00\x00" + png_file(8, 8, 8, 2, raw)[33:],
        "idat-first": sig + chunk(b"IDAT", raw) + chunk(b"IEND", b""),
        "no-idat": sig + chunk(b"IHDR", struct.pack(">IIBBBBB", 8, 8, 8, 2, 0, 0, 0)) + chunk(b"IEND", b""),
        "garbage-idat": png_file(8, 8, 8, 2, b"garbage"), "short-idat": png_file(8, 8, 8, 2, zlib.compress(b"\0" * 20)),
        "text": b"this is not an image\n", "jpeg-bytes": b"\xff\xd8\xff\xe0" + bytes(60),
        "huge-declared": png_file(1 << 30, 1 << 30, 8, 2, raw), "huge-16bit": png_file(40000, 40000, 16, 6, raw),
    }
    for name, data in fixed.items():
        c.png(name, data)
    for i in range(40):  # cut anywhere before the end of the image data
        good = good_png(rng)
        c.png(f"cut{i}", good[:int(rng.integers(0, idat_end(good)))])
    for i in range(30):  # one bit flipped in the header or the image data (CRCs catch it)
        data = bytearray(good_png(rng))
        at = int(rng.integers(8, idat_end(data)))
        data[at] ^= 1 << int(rng.integers(0, 8))
        c.png(f"flip{i}", bytes(data))


def exr_cases(c: Cases) -> None:
    rng, folder = c.rng, c.root / "exr"
    folder.mkdir(exist_ok=True)
    rgb = {"RGB": np.full((8, 8, 3), 0.5, np.float32)}
    good = exr_file(folder / "good.exr", rgb).read_bytes()
    big = exr_file(folder / "display-huge.exr", {"RGB": np.ones((4, 4, 3), np.float32)},
                   displayWindow=((0, 0), (99999, 99999)))
    c.exr("display-window-huge", big)
    for name, box in (("data-window-huge", (0, 0, 99999, 99999)), ("data-window-empty", (5, 0, 2, 7))):
        path = folder / f"{name}.exr"
        path.write_bytes(patched_box(good, b"dataWindow", box))
        c.exr(name, path)
    path = folder / "display-window-empty.exr"
    path.write_bytes(patched_box(good, b"displayWindow", (0, 0, -5, 7)))
    c.exr("display-window-empty", path)
    for name, value in (("nan", np.nan), ("inf", np.inf), ("negative", -1.0)):
        image = np.full((8, 8, 3), 0.5, np.float32)
        image[3, 4, 1] = value
        c.exr(name, exr_file(folder / f"{name}.exr", {"RGB": image}), ("image", "tiled"))
    plane = np.full((8, 8), 0.5, np.float32)
    c.exr("no-rgb", exr_file(folder / "z.exr", {"Z": plane}))
    c.exr("chroma", exr_file(folder / "chroma.exr", {"Y": plane, "RY": plane, "BY": plane}))
    c.exr("two-layers", exr_file(folder / "layers.exr", {f"{layer}.{k}": plane for layer in "ab" for k in "RGB"}))
    parts = [OpenEXR.Part({"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}, rgb, name)
             for name in ("left", "right")]
    OpenEXR.File(parts).write(str(folder / "parts.exr"))
    c.exr("multi-part", folder / "parts.exr")
    c.add("exr-no-grid-size", ["synth", "--scene", folder / "good.exr", "--out", c.out()])
    c.add("exr-grid-does-not-split", ["synth", "--scene", f"{folder / 'good.exr'}?views_y=3&views_x=1",
                                      "--out", c.out()])
    for name, data in (("empty", b""), ("text", b"not an exr\n"), ("png-bytes", good_png(rng))):
        c.exr(name, c.file("exr", f"{name}.exr", data))
    for i in range(24):
        c.exr(f"cut{i}", c.file("exr", f"cut{i}.exr", good[:int(rng.integers(0, len(good)))]))


def folder_cases(c: Cases) -> None:
    rng = c.rng
    view, other = good_png(rng), good_png(rng, 9)
    grid = "num_cams_x = 2\nnum_cams_y = 1\n"
    two = {"input_Cam000.png": view, "input_Cam001.png": view}
    folders = {
        "no-cfg": (None, two), "cfg-garbage": ("this is not [ini\n= =\n", two),
        "cfg-no-y": ("num_cams_x = 2\n", two), "cams-0": ("num_cams_x = 0\nnum_cams_y = 1\n", two),
        "cams-negative": ("num_cams_x = -2\nnum_cams_y = 1\n", two),
        "cams-word": ("num_cams_x = two\nnum_cams_y = 1\n", two),
        "cams-float": ("num_cams_x = 2.5\nnum_cams_y = 1\n", two),
        "view-missing": (grid, {"input_Cam000.png": view}),
        "view-beyond": (grid, {**two, "input_Cam007.png": view}),
        "view-twice": (grid, {**two, "input_CAM001.png": view}),
        "sizes-differ": (grid, {"input_Cam000.png": view, "input_Cam001.png": other}),
        "cfg-utf16-bad": ("num_cams_x = x\nnum_cams_y = 1\n".encode("utf-16"), two),
        "cfg-binary": (bytes(rng.integers(0, 256, 200, dtype=np.uint8)), two),
        "empty": (None, {}), "unrelated": (None, {"notes.txt": b"hello"}),
    }
    for name, (cfg, views) in folders.items():
        folder = hci_folder(c.root / "hci" / name, cfg, views)
        c.add(f"hci-{name}", ["synth", "--scene", folder, "--out", c.out()])
    c.add("hci-options", ["synth", "--scene", f"{c.root / 'hci' / 'view-missing'}?views_y=2", "--out", c.out()])
    lf = c.root / "grid"
    lf.mkdir()
    for name in ("v_0_0.png", "v_0_1.png"):
        (lf / name).write_bytes(view)
    for name, pattern in (("y-only", "v_{y}.png"), ("no-files", "w_{y}_{x}.png"), ("unbalanced", "v_{y_{x}.png"),
                          ("wide-field", "v_{y}_{x:>300}.png"), ("bad-spec", "v_{y:q}_{x}.png"),
                          ("conversion", "v_{y!z}_{x}.png"), ("index", "v_{0}_{x}.png")):
        c.add(f"grid-{name}", ["synth", "--scene", lf / pattern, "--out", c.out()])
    for name, query in (("views-0", "views_y=0"), ("views-word", "views_x=abc"), ("unknown", "frames=2"),
                        ("twice", "views_y=1&views_y=1"), ("malformed", "views_y")):
        c.add(f"grid-{name}", ["synth", "--scene", f"{lf / 'v_{y}_{x}.png'}?{query}", "--out", c.out()])


def toml_cases(c: Cases, lf: Path) -> None:
    rng = c.rng
    h, w = json.loads((lf / "result.json").read_text())["display_config"]["layer_shape"]
    panels = [f'[[panels]]\nname = "{n}"\nresolution = [{w}, {h}]\n' for n in ("front", "back")]
    bad = {"resolution": ["[0, 10]", "[10]", "[10, 10, 10]", '"10x10"', "[1.5, 2]", "[-3, 4]", "true",
                          "[100000, 100000]", f"[{w + 1}, {h}]"],
           "refresh_hz": ["0", "-60", '"60"', "nan", "inf", "true"], "bit_depth": ["0", "9", "8.0", '"8"', "true"],
           "name": ['""', "5", "[]"], "fullscreen": ['"yes"', "1"], "window_position": ["[0]", '"0,0"', "[0.5, 0]"],
           "pixel_pitch_mm": ["0", "-1", '"x"', "nan"], "monitor": ["true", "1.5", "[]"], "colour": ["1"]}
    texts = {}
    for key, values in bad.items():
        for i, value in enumerate(values):
            head = panels[0] if key in ("resolution", "name") else panels[0] + f"{key} = {value}\n"
            if key in ("resolution", "name"):
                head = panels[0].replace(f"resolution = [{w}, {h}]" if key == "resolution" else 'name = "front"',
                                         f"{key} = {value}")
            texts[f"{key}{i}"] = (head + panels[1]).encode()
    texts |= {"no-panels": b'name = "x"\n', "panels-number": b"panels = 5\n", "unknown-top": b"colour = 1\n",
              "layout": b'layout = "weird"\n' + "".join(panels).encode(),
              "calibration-missing": b'calibration = "missing.toml"\n' + "".join(panels).encode(),
              "one-panel": panels[0].encode(), "duplicate-key": b"name = 1\nname = 2\n",
              "syntax": b"[[panels]\nname = \n", "utf16": "".join(panels).encode("utf-16"),
              "arrays-deep": b"a = " + b"[" * 100_000 + b"]" * 100_000 + b"\n",
              "tables-deep": b"a = " + b"{b = " * 50_000 + b"1" + b"}" * 50_000 + b"\n",
              "arrays-3000": b"a = " + b"[" * 3000 + b"]" * 3000 + b"\n"}
    for i in range(6):
        texts[f"random{i}"] = bytes(rng.integers(0, 256, 300, dtype=np.uint8))
    for name, data in texts.items():
        path = c.file("toml", f"{name}.toml", data)
        c.add(f"toml-{name}", ["play", lf, "--virtual", "--frames", "1", "--prototype", path])
    for name in ("arrays-deep", "tables-deep", "resolution7", "random0"):
        c.add(f"toml-{name}-hdr", ["hdr", "synth", HDR_SCENE, "--prototype", c.root / "toml" / f"{name}.toml",
                                   "--out", c.out()])


def option_cases(c: Cases, lf: Path, hdr: Path) -> None:
    synth = ["synth", "--scene", SCENE, "--quiet"]
    for option in (["--rank", "0"], ["--rank", "-1"], ["--rank", "x"], ["--samples-per-iteration", "0"],
                   ["--chain-length", "0"], ["--solver-iterations", "0"], ["--max-iterations", "0"],
                   ["--ray-budget", "0"], ["--ray-budget", "2"], ["--time-budget", "-1"], ["--sigma", "1,2"],
                   ["--sigma", "x"], ["--strata", "0,1,1,1"], ["--strata", "1,1"], ["--uniform-share", "2"],
                   ["--layer-depths", "1"], ["--layer-depths", "x"], ["--layer-depths=nan,1"],
                   ["--layer-depths=inf,1"], ["--layer-depths=1e308,-1e308"], ["--layer-depths=1e300,-1e300"],
                   ["--layer-scale", "0"], ["--layer-scale", "-1"], ["--layer-scale", "17"],
                   ["--layer-scale", "nan"], ["--dtype", "float16"], ["--method", "x"], ["--sampler", "x"],
                   ["--evaluate", "sometimes"], ["--seed", "x"], ["--max-memory", "0"], ["--max-memory", "lots"],
                   ["--display", "multilayer", "--layers", "9"], ["--display", "multilayer", "--layers", "1"],
                   ["--display", "multilayer", "--layer-depths=1,2"], ["--display", "pixel-sharing"],
                   ["--display", "x"], ["--bogus"]):
        c.add("opt-synth" + "".join(option), [*synth, *option, "--out", c.out()])
    edges = ["synth", "--display", "pixel-sharing", "--scene", "builtin:edges?height=16&width=16", "--quiet"]
    for option in (["--factor", "1"], ["--factor", "9"], ["--jumble", "x"], ["--low-resolution", "x"]):
        c.add("opt-sharing" + "".join(option), [*edges, *option, "--out", c.out()])
    builtin = {"planes": ("synth", ["views_y", "views_x", "height", "width", "channels"], "depth"),
               "slice2d": ("synth", ["views", "width", "channels"], "depth"),
               "edges": ("pixel", ["height", "width", "channels"], None),
               "moving": ("animate", ["frames", "views_y", "views_x", "height", "width", "channels"], "speed")}
    for name, (command, ints, real) in builtin.items():
        values = ["0", "x", "1.5"]
        cases = [(key, v) for key in ints for v in values] + [("channels", "2"), ("bogus", "1")]
        cases += [(real, v) for v in ("nan", "inf", "1e308", "x")] if real else []
        for key, value in cases:
            spec = f"builtin:{name}?{key}={value}"
            argv = (["synth", "--display", "pixel-sharing"] if command == "pixel" else [command]) + ["--scene", spec]
            c.add(f"builtin-{name}-{key}={value}", [*argv, "--quiet", "--out", c.out()])
    for spec in ("builtin:nothing", "builtin:planes?&&=", "builtin:planes?depth=1&depth=2",
                 "builtin:planes?height=1000000000", "builtin:planes?views_y=1000000000"):
        c.add(f"builtin-{spec}", ["synth", "--scene", spec, "--quiet", "--out", c.out()])
    large = "builtin:planes?views_y=2&views_x=2&height=20000&width=20000"  # the budget's line, no MemoryError
    for option in ([], ["--display", "multilayer"], ["--method", "full", "--layer-scale", "0.1"], ["--rank", "auto"]):
        c.add("budget-large-lattice" + "".join(option), ["synth", "--scene", large, *option, "--out", c.out()])
    c.add("budget-large-animation", ["animate", "--scene", "builtin:moving?frames=2&height=20000&width=20000",
                                     "--out", c.out()])
    hdr_synth = ["hdr", "synth", HDR_SCENE, "--quiet"]
    for leds in ("9x9", "40x1"):  # finer than the 8 x 8 target, which clips: the error alone, no warning first
        c.add(f"opt-hdr-leds-{leds}-clipping", [*hdr_synth, "--exposure", "100", "--leds", leds, "--out", c.out()])
    for option in (["--pixel-budget", "0"], ["--pixel-budget", "1.5"], ["--iterations", "0"], ["--lcd-bits", "0"],
                   ["--lcd-bits", "17"], ["--psf-sigma", "0"], ["--psf-sigma", "nan"], ["--leakage", "1"],
                   ["--leakage", "-0.1"], ["--power", "-1"], ["--smooth", "nan"], ["--temporal-weight", "-1"],
                   ["--leds", "0x0"], ["--leds", "1000x1000"], ["--leds", "axb"], ["--sequence-iterations", "0"],
                   ["--method", "x"], ["--temporal", "x"]):
        c.add("opt-hdr" + "".join(option), [*hdr_synth, *option, "--out", c.out()])
    for spec in ("builtin:hdr?height=4", "builtin:hdr?frames=2", "builtin:comet?frames=0", "builtin:hdr?height=x",
                 "builtin:hdr?height=100000&width=100000", "builtin:comet?frames=100000", "builtin:sun"):
        c.add(f"hdr-{spec}", ["hdr", "synth", spec, "--quiet", "--out", c.out()])
    play = ["play", lf]
    for option in (["--frames", "0", "--virtual"], ["--observe"], ["--clock", "simulated"], [],
                   ["--virtual", "--clock", "x"], ["--virtual", "--record", lf / "result.json"],
                   ["--virtual", "--timing", lf / "result.json"]):
        c.add("opt-play" + "".join(str(o) for o in option), [*play, *option])
    for option in (["--frames", "0"], ["--frame-rate", "0"], ["--frame-rate", "-1"], ["--protocol", "bogus"],
                   ["--backlight", "ftp://127.0.0.1/x"]):
        c.add("opt-hdr-play" + "".join(option), ["hdr", "play", hdr, "--virtual", *option])
    c.add("opt-hdr-play-no-device", ["hdr", "play", hdr])
    animate = ["animate", "--scene", "builtin:moving?frames=2&views_y=3&views_x=3&height=8&width=8", "--quiet"]
    for option in (["--filter", "bogus"], ["--filter", "box:0"], ["--filter", "exp:-1"], ["--still-weight", "-1"],
                   ["--warm-prior", "nan"], ["--rank", "0"], ["--temporal", "x"]):
        c.add("opt-animate" + "".join(option), [*animate, *option, "--out", c.out()])
    c.add("opt-dryrun-frames", ["dryrun", "--scene", SCENE, "--frames", "0", "--out", c.out()])
    out = c.out()
    c.add("opt-dryrun-record-in-out", ["dryrun", "--scene", SCENE, "--out", out, "--record", f"{out}/rec"])
    c.add("opt-demo-scene", ["demo", "--scene", "builtin:nothing", "--out", c.out()])
    long_name, long_path = "n" * 300, "d/" * 2100
    for name in (long_name, long_path):
        where = c.root / name
        for argv in (["synth", "--scene", where, "--out", c.out()], ["synth", "--scene", SCENE, "--out", where],
                     ["play", where, "--virtual"], ["play", lf, "--virtual", "--prototype", where],
                     ["play", lf, "--virtual", "--record", where], ["play", lf, "--virtual", "--timing", where],
                     ["hdr", "synth", where, "--out", c.out()], ["hdr", "play", where, "--virtual"]):
            c.add(f"long-{len(name)}-{argv[0]}-{len(c.cases)}", argv)


#: Per field of a light-field record, values the schema must refuse.
TAMPERED = {
    ("display_config", "layer_shape"): [5, [14], [10], [0, 10], [10, 10, 10], "10x10", [11, 10]],
    ("display_config", "margin"): [[-5, -5], [2, 1], 1, [1], [1.5, 1]],
    ("display_config", "layer_scale"): [0, -1, 17, "1", None, float("nan"), True],
    ("display_config", "rank"): [0, -1, 1.5, True, "3", None],
    ("display_config", "layer_depths"): [[1], [], "x", [1e308, -1e308], [float("nan"), 0], None, [0.15]],
    ("display", None): ["hdr", "x", None, 5, "multilayer", "pixel-sharing"],
    ("display_config", None): [None, [], "x"],
    ("lattice", None): [None, [], {"views_y": 3}],
    ("lattice", "height"): [0, "8", -1, 9, None], ("lattice", "views_x"): [0, 101, 1.0],
    ("format_version", None): [2, 10**9, "1", -1, True, None, 1.0], ("kind", None): ["hdr", "animation", "x", None, 5],
    ("hwdisplay_version", None): [None, 1, ["0.1.0"]], ("command_line", None): ["hwdisplay synth", [1], {"a": 1}],
}


def tampered_cases(c: Cases, lf: Path, hdr: Path) -> None:
    rng = c.rng
    record = json.loads((lf / "result.json").read_text())

    def copy(name: str, text: str | bytes | None = None) -> Path:
        target = c.root / "tampered" / name
        shutil.copytree(lf, target, ignore=shutil.ignore_patterns("*.exr", "views", "convergence.png", "density.png"))
        if text is not None:
            (target / "result.json").write_bytes(text if isinstance(text, bytes) else text.encode())
        return target

    def edited(field: tuple, value) -> str:
        copy_ = json.loads(json.dumps(record))
        top, key = field
        if key is None:
            copy_[top] = value
        else:
            copy_[top][key] = value
        return json.dumps(copy_)

    fields = list(TAMPERED)
    edits = [(field, value) for field in fields for value in TAMPERED[field]]
    for _ in range(20):  # and some drawn at random
        field = fields[int(rng.integers(0, len(fields)))]
        values = TAMPERED[field]
        edits.append((field, values[int(rng.integers(0, len(values)))]))
    text = json.dumps(record)
    for i, (field, value) in enumerate(edits):
        target = copy(f"edit{i}", edited(field, value))
        c.add(f"result-{'.'.join(filter(None, field))}={json.dumps(value)}",
              ["play", target, "--virtual", "--frames", "1", *(["--observe"] if i % 2 else [])])
    whole = {"deep": "[" * 100_000 + "]" * 100_000, "list": "[]", "number": "5", "string": '"x"', "empty": "",
             "not-utf8": b"\xff\xfe\x00{", "nan": "NaN"}
    whole |= {f"cut{i}": text[:int(rng.integers(0, len(text)))] for i in range(15)}
    for name, content in whole.items():
        c.add(f"result-json-{name}", ["play", copy(f"json-{name}", content), "--virtual", "--frames", "1"])
    for i, (frames, folders) in enumerate(((5, ("000", "001")), (1, ("000", "001")), (2, ("000", "002")),
                                           (3, ()), (0, ("000",)), (10**12, ("000",)))):
        target = animation_of(lf, c.root / "tampered" / f"animation{i}", frames, folders)
        c.add(f"animation-frames={frames}-{'+'.join(folders)}", ["play", target, "--virtual", "--frames", "1"])
    target = copy("missing-subframe")
    (target / "layers" / "back_01.png").unlink()
    c.add("result-missing-subframe", ["play", target, "--virtual"])
    target = copy("small-subframe")
    (target / "layers" / "front_00.png").write_bytes(good_png(rng, 9))
    c.add("result-small-subframe", ["play", target, "--virtual"])
    target = copy("extra-layer")
    shutil.copyfile(target / "layers" / "front_00.png", target / "layers" / "middle_00.png")
    c.add("result-extra-layer", ["play", target, "--virtual"])
    target = copy("signature-subframe")
    (target / "layers" / "front_01.png").write_bytes(b"\x89PNG\r\n\x1a\n")
    c.add("result-signature-subframe", ["play", target, "--virtual"])
    target = copy("no-layers")
    shutil.rmtree(target / "layers")
    c.add("result-no-layers", ["play", target, "--virtual"])
    meta = json.loads((hdr / "result.json").read_text())
    edits = {"frames": [0, -1, "1", True, None, 2], "lcd_size": [[9, 8], [0, 8], "8x8", [8]],
             "led_grid": [[3, 3], [1], [0, 2]], "display": ["dual-layer", None]}
    for key, values in edits.items():
        for i, value in enumerate(values):
            target = c.root / "tampered-hdr" / f"{key}{i}"
            shutil.copytree(hdr, target)
            (target / "result.json").write_text(json.dumps({**meta, key: value}))
            c.add(f"hdr-result-{key}={json.dumps(value)}", ["hdr", "play", target, "--virtual"])
    for name, content in (("garbage", "a,b\nx,y\n"), ("rows", "0.5,0.5,0.5,0.5\n" * 2), ("range", "2,0,0,0\n"),
                          ("nan", "nan,0,0,0\n"), ("header-only", "led_0,led_1,led_2,led_3\n"), ("empty", "")):
        target = c.root / "tampered-hdr" / f"leds-{name}"
        shutil.copytree(hdr, target)
        (target / "leds.csv").write_text(content)
        c.add(f"hdr-result-leds-{name}", ["hdr", "play", target, "--virtual"])
    for name, content in (("8bit", good_png(rng)), ("signature", b"\x89PNG\r\n\x1a\n")):
        target = c.root / "tampered-hdr" / f"lcd-{name}"
        shutil.copytree(hdr, target)
        (target / "lcd" / "lcd_000.png").write_bytes(content)
        c.add(f"hdr-result-lcd-{name}", ["hdr", "play", target, "--virtual"])


# -- the runner, in its own process ---------------------------------------------------------------------------
def listing(root: str, found: dict | None = None, recursive: bool = True) -> dict[str, tuple | None]:
    """Every file under ``root`` (directly in it where not ``recursive``) with its size and modification time,
    and every folder (``None``: a lock file made and removed beside ``--out`` changes its folder's time, not
    what it holds)."""
    found = {} if found is None else found
    with os.scandir(root) as entries:
        for entry in entries:
            if entry.is_dir(follow_symlinks=False):
                found[entry.path] = None
                if recursive:
                    listing(entry.path, found)
            else:
                status = entry.stat(follow_symlinks=False)
                found[entry.path] = (status.st_size, status.st_mtime_ns)
    return found


def case_scope(argv: list[str], root: str) -> list[tuple[str, bool]]:
    """The folders under ``root`` that a case's command line names, as (folder, recursive): a folder named
    whole, and the folder holding each path named (a file, a pattern, an ``--out`` yet to be made) with what
    lies directly in it (files written beside an input or a lock file beside ``--out``)."""
    scope = set()
    for token in argv:
        for text in (token, token.partition("=")[2]):
            path = text.partition("?")[0]
            if not path.startswith(root + os.sep):
                continue
            if os.path.isdir(path) and not os.path.islink(path):
                scope.add((path, True))
            parent = os.path.dirname(path)
            while not os.path.isdir(parent):
                parent = os.path.dirname(parent)
            scope.add((parent, False))
    return sorted(scope)


def scope_listing(scope: list[tuple[str, bool]]) -> dict[str, tuple | None]:
    found: dict[str, tuple | None] = {}
    for folder, recursive in scope:
        listing(folder, found, recursive)
    return found


def run_cases(cases_file: str, results_file: str, root: str) -> None:
    """Run every case of ``cases_file`` through ``hwdisplay.cli.main`` in this process, under an address-space
    limit; write per case the exit status, what reached file descriptors 1 and 2, and what changed in the
    folders its command line names (:func:`case_scope`), and, after all cases, what changed anywhere under
    ``root`` that no case's folders showed.

    The cases share one argument parser (``main`` builds the same one for every case; argparse keeps no state
    between parses), and the tree under ``root`` is listed whole only before the first case and after the last.
    """
    import resource
    import tempfile

    resource.setrlimit(resource.RLIMIT_AS, (ADDRESS_SPACE, ADDRESS_SPACE))
    from hwdisplay import cli

    parser = cli.build_parser()
    cli.build_parser = lambda: parser
    results, first, seen = [], listing(root), set()
    for case in json.loads(Path(cases_file).read_text()):
        scope = case_scope(case["argv"], root)
        before = scope_listing(scope)
        saved = [os.dup(1), os.dup(2)]
        with tempfile.TemporaryFile() as err, tempfile.TemporaryFile() as out:
            sys.stdout.flush()
            sys.stderr.flush()
            os.dup2(out.fileno(), 1)
            os.dup2(err.fileno(), 2)
            try:
                code = cli.main(case["argv"])
            except SystemExit as exit_:
                code = exit_.code
            except BaseException as error:  # noqa: BLE001 - reported per case (MemoryError among them)
                code = f"raised {type(error).__name__}: {error}"[:300]
            finally:
                sys.stdout.flush()
                sys.stderr.flush()
                for fd, copy in enumerate(saved, start=1):
                    os.dup2(copy, fd)
                    os.close(copy)
            err.seek(0)
            out.seek(0)
            text, printed = err.read().decode(errors="replace"), out.read().decode(errors="replace")
        after = scope_listing(scope)
        changed = sorted(k for k in before.keys() | after.keys() if before.get(k) != after.get(k))
        seen.update(changed)
        results.append({**case, "code": code, "stderr": text, "stdout": printed,
                        "changed": [os.path.relpath(k, root) for k in changed]})
    last = listing(root)
    unseen = sorted(os.path.relpath(k, root) for k in first.keys() | last.keys()
                    if first.get(k) != last.get(k) and k not in seen)
    Path(results_file).write_text(json.dumps({"cases": results, "changed_elsewhere": unseen}))


def test_generated_malformed_inputs_are_each_one_line(tmp_path_factory, lf_result, hdr_result):
    root = tmp_path_factory.mktemp("malformed")
    (root / "inputs").mkdir()
    cases = Cases(root / "inputs", np.random.default_rng(SEED))
    png_cases(cases)
    exr_cases(cases)
    folder_cases(cases)
    toml_cases(cases, lf_result)
    option_cases(cases, lf_result, hdr_result)
    tampered_cases(cases, lf_result, hdr_result)
    assert len(cases.cases) >= 300
    (root / "cases.json").write_text(json.dumps(cases.cases))
    env = {**os.environ, "HWDISPLAY_MAX_MEMORY": BUDGET}
    script = (f"import sys; sys.path.insert(0, {str(Path(__file__).parent)!r}); "
              "from test_malformed_inputs import run_cases; run_cases(*sys.argv[1:])")
    done = subprocess.run([sys.executable, "-c", script, str(root / "cases.json"), str(root / "results.json"),
                           str(root / "inputs")], env=env, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-3000:]
    results = json.loads((root / "results.json").read_text())
    assert results["changed_elsewhere"] == [], "changed by some case, outside the folders it names"
    failures = []
    for r in results["cases"]:
        lines = r["stderr"].splitlines()
        if r["code"] != 2 or len(lines) != 1 or not re.match(ERROR_LINE, lines[0]) or r["stdout"] or r["changed"]:
            failures.append(f"{r['id']}: exit {r['code']}, stderr {r['stderr'][-400:]!r}, stdout "
                            f"{r['stdout'][-200:]!r}, changed {r['changed'][:5]}")
    assert not failures, f"{len(failures)} of {len(cases.cases)} cases:\n" + "\n".join(failures)
