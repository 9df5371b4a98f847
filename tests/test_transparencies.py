"""Print-ready transparencies: linear data declared (gAMA), DPI (pHYs), orientation and layer marks, bounds."""

import struct
import zlib

import cv2
import numpy as np
import pytest

from hwdisplay.errors import InputError
from hwdisplay.io.images import read_png_levels, write_png
from hwdisplay.io.transparencies import (
    MAX_SHEET_PIXELS,
    check_print,
    label_box,
    label_mark,
    registration_marks,
    sheet_border,
    write_transparency,
)

SIZES = [(32, 48, 16), (33, 47, 17), (48, 48, 30), (20, 200, 60), (8, 8, 1000)]  # (height, width, border)


def chunks(data: bytes) -> list[tuple[bytes, bytes]]:
    """The PNG's chunks as (type, data), each CRC checked."""
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    out, at = [], 8
    while at < len(data):
        (length,) = struct.unpack(">I", data[at : at + 4])
        kind, body = data[at + 4 : at + 8], data[at + 8 : at + 8 + length]
        assert struct.unpack(">I", data[at + 8 + length : at + 12 + length])[0] == zlib.crc32(kind + body)
        out.append((kind, body))
        at += 12 + length
    return out


def decoded(path) -> np.ndarray:
    """The file's 16-bit levels as decoded, RGB (or grey) without any transfer function applied."""
    raw = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    assert raw is not None and raw.dtype == np.uint16
    return raw if raw.ndim == 2 else raw[:, :, ::-1]


def layer(shape=(6, 5, 3), seed=0) -> np.ndarray:
    return np.random.default_rng(seed).uniform(0, 1, shape)


def test_gama_linear_and_phys_come_before_idat_and_the_pixels_decode_unchanged(tmp_path):
    values = layer()
    values[0, 0], values[0, 1], values[1, 0] = 0.0, 1.0, np.nan
    path = tmp_path / "t.png"
    write_transparency(path, values, dpi=300, dots=2)
    found = chunks(path.read_bytes())
    kinds = [kind for kind, _ in found]
    assert kinds[0] == b"IHDR" and kinds[-1] == b"IEND" and kinds.count(b"gAMA") == kinds.count(b"pHYs") == 1
    assert kinds.index(b"gAMA") < kinds.index(b"IDAT") and kinds.index(b"pHYs") < kinds.index(b"IDAT")
    assert not {b"sRGB", b"iCCP", b"cICP", b"PLTE"} & set(kinds)
    body = dict(found)
    assert struct.unpack(">I", body[b"gAMA"]) == (100000,)  # gamma 1.0: linear values
    assert struct.unpack(">IIB", body[b"pHYs"]) == (11811, 11811, 1)  # 300 dpi in pixels per metre
    sheet, border = decoded(path), sheet_border(300)
    assert border == 30 and sheet.shape == (12 + 2 * border, 10 + 2 * border, 3)
    expected = np.rint(np.nan_to_num(values, nan=0.0) * 65535).astype(np.uint16)
    np.testing.assert_array_equal(sheet[border : border + 12, border : border + 10],
                                  np.repeat(np.repeat(expected, 2, axis=0), 2, axis=1))
    assert set(np.unique(sheet[:border])) <= {0, 65535}  # the border: clear film and black marks only


@pytest.mark.parametrize("dtype", [np.float64, np.float32])
def test_the_sheet_holds_the_levels_of_the_layers_own_png(tmp_path, dtype):
    values = np.concatenate([layer((4, 5, 3), 1), [[[-1.0, 2.0, np.nan]] * 5]]).astype(dtype)
    write_png(tmp_path / "layer.png", values, bits=16)
    write_transparency(tmp_path / "sheet.png", values, dpi=100, dots=3)
    border = sheet_border(100)
    sheet = read_png_levels(tmp_path / "sheet.png")
    np.testing.assert_array_equal(sheet[border : border + 15 : 3, border : border + 15 : 3],
                                  read_png_levels(tmp_path / "layer.png"))


def test_a_grey_layer_gives_a_grey_sheet(tmp_path):
    values = layer((4, 3))
    write_transparency(tmp_path / "g.png", values, dpi=150, dots=1, label=2)
    sheet, border = decoded(tmp_path / "g.png"), sheet_border(150)
    assert sheet.ndim == 2 and sheet.shape == (4 + 2 * border, 3 + 2 * border)
    np.testing.assert_array_equal(sheet[border:-border, border:-border], np.rint(values * 65535))
    assert dict(chunks((tmp_path / "g.png").read_bytes()))[b"gAMA"] == struct.pack(">I", 100000)


@pytest.mark.parametrize("height, width, border", SIZES)
def test_the_fiducial_breaks_every_symmetry_the_crosses_have(height, width, border):
    mask = registration_marks(height, width, border)
    assert mask.shape == (height + 2 * border, width + 2 * border)
    turned = {"left-right": mask[:, ::-1], "up-down": mask[::-1], "180": mask[::-1, ::-1]}
    if height == width:
        turned |= {"transposed": mask.T, "90": np.rot90(mask), "270": np.rot90(mask, -1),
                   "anti-transposed": mask[::-1, ::-1].T}
    for name, other in turned.items():
        assert not np.array_equal(mask, other), name
    for other in (mask[:, ::-1], mask[::-1], mask[::-1, ::-1]):  # what breaks the symmetry: the top-left corner only
        rows, cols = np.nonzero(mask & ~other)
        assert rows.size and rows.max() < border // 2 and cols.max() < border // 2
    assert not mask[border : border + height, border : border + width].any()


@pytest.mark.parametrize("height, width, border", SIZES)
def test_the_label_is_clear_of_the_other_marks_and_the_layer(height, width, border):
    rows, cols = label_box(height, width, border)
    marks = registration_marks(height, width, border)
    assert not marks[rows, cols].any()
    assert rows.stop <= border and cols.start >= width + border  # in the top-right corner of the border
    shapes = []
    for label in range(10):
        mark = label_mark(height, width, border, label)
        inside = np.zeros_like(mark)
        inside[rows, cols] = mark[rows, cols]
        assert mark.any() and np.array_equal(mark, inside) and not (mark & marks).any()
        shapes.append(mark[rows, cols].tobytes())
    assert len(set(shapes)) == 10  # every digit drawn differently


def test_two_layers_differ_only_in_the_label_region(tmp_path):
    values, dpi, dots = layer((10, 16, 3)), 200, 2
    border, h, w = sheet_border(dpi), 20, 32
    sheets = {}
    for label in (None, 0, 1, 7):
        write_transparency(tmp_path / f"{label}.png", values, dpi=dpi, dots=dots, label=label)
        sheets[label] = decoded(tmp_path / f"{label}.png")
    rows, cols = label_box(h, w, border)
    outside = np.ones(sheets[None].shape[:2], dtype=bool)
    outside[rows, cols] = False
    for label in (0, 1, 7):
        assert np.array_equal(sheets[label][outside], sheets[None][outside])
        assert not np.array_equal(sheets[label][rows, cols], sheets[0 if label else 1][rows, cols])
        np.testing.assert_array_equal((sheets[label] == 0).all(axis=2), registration_marks(h, w, border)
                                      | label_mark(h, w, border, label))  # black exactly on the marks
    assert (sheets[None][rows, cols] == 65535).all()  # no label: clear film there
    expected = np.repeat(np.repeat(np.rint(values * 65535), dots, axis=0), dots, axis=1)
    for sheet in sheets.values():
        np.testing.assert_array_equal(sheet[border : border + h, border : border + w], expected)


def test_a_black_layer_keeps_the_marks_apart_from_it(tmp_path):
    write_transparency(tmp_path / "b.png", np.zeros((3, 4, 3)), dpi=160, dots=4, label=5)
    sheet, border = decoded(tmp_path / "b.png"), sheet_border(160)
    np.testing.assert_array_equal(sheet[border:-border, border:-border], 0)
    marks = registration_marks(12, 16, border) | label_mark(12, 16, border, 5)
    np.testing.assert_array_equal((sheet == 0).all(axis=2), marks | np.pad(np.ones((12, 16), bool), border))


@pytest.mark.parametrize("label", [-1, True, 1.0, "3"])
def test_a_bad_label_is_refused(tmp_path, label):
    with pytest.raises(ValueError, match="label"):
        write_transparency(tmp_path / "x.png", layer(), dpi=300, dots=2, label=label)
    assert not (tmp_path / "x.png").exists()


def test_a_label_too_long_for_the_border_is_refused():
    label_mark(8, 8, 16, 9)
    with pytest.raises(ValueError, match="do not fit"):
        label_mark(8, 8, 16, 10)  # a 16-pixel border has room for one 3×5 digit


@pytest.mark.parametrize("dpi", [float("inf"), float("-inf"), float("nan"), 0, 0.0, -300, 10000.5, 1e10, "600", True,
                                 None, np.array([300.0, 600.0])])
def test_a_bad_print_dpi_is_refused_in_one_line(tmp_path, dpi):
    with pytest.raises(InputError, match="^print_dpi must be a finite number in \\(0, 10000\\]") as error:
        check_print(dpi, 4, (10, 10, 3))
    assert "\n" not in str(error.value)
    with pytest.raises(InputError, match="print_dpi"):
        write_transparency(tmp_path / "x.png", layer(), dpi=dpi, dots=2)
    assert not (tmp_path / "x.png").exists()


@pytest.mark.parametrize("dots", [0, -1, 65, 10**12, 2.0, 4.5, "4", True, None])
def test_bad_print_dots_are_refused_in_one_line(tmp_path, dots):
    with pytest.raises(InputError, match="^print_dots must be an integer in \\[1, 64\\]") as error:
        check_print(600, dots, (10, 10, 3))
    assert "\n" not in str(error.value)
    with pytest.raises(InputError, match="print_dots"):
        write_transparency(tmp_path / "x.png", layer(), dpi=600, dots=dots)
    assert not (tmp_path / "x.png").exists()


def test_the_bounds_are_inclusive():
    check_print(10000, 1, (4, 4))
    check_print(1e-3, 64, (4, 4, 3))
    check_print(np.float32(600), np.int64(4), (np.int64(4), 4, 3))
    side = 2**14 - 2 * 16  # with a 16-pixel border: exactly 2**28 pixels
    check_print(100, 1, (side, side, 3))
    with pytest.raises(InputError, match="16385 x 16384 pixels \\(163.8 x 163.8 in\\)"):
        check_print(100, 1, (side, side + 1, 3))


def test_a_sheet_too_big_is_refused_before_anything_is_allocated(tmp_path):
    huge = np.broadcast_to(np.float64(0.5), (10000, 10000, 3))  # a view: no memory behind it
    message = ("^print_dpi 600 with print_dots 64: the sheet would be 640120 x 640120 pixels "
               "\\(1066.9 x 1066.9 in\\), over the limit of 268435456 \\(2\\*\\*28\\) pixels$")
    with pytest.raises(InputError, match=message):
        check_print(600, 64, huge.shape)
    with pytest.raises(InputError, match=message):
        write_transparency(tmp_path / "x.png", huge, dpi=600, dots=64)
    assert not (tmp_path / "x.png").exists() and MAX_SHEET_PIXELS == 2**28


@pytest.mark.parametrize("shape", [(0, 5, 3), (5, 0), (5,), ()])
def test_a_layer_without_pixels_is_refused(shape):
    with pytest.raises(InputError, match="a layer needs a height and a width"):
        check_print(600, 4, shape)


def test_a_layer_with_two_or_four_channels_is_refused(tmp_path):
    with pytest.raises(InputError, match="cannot write an image of shape"):
        write_transparency(tmp_path / "x.png", np.zeros((4, 4, 2)), dpi=300, dots=1)
