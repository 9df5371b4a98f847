"""Print-ready transparencies of attenuation layers: 16-bit PNGs at a given DPI with registration marks.

Tomographic prototypes are printed on transparency film and stacked with spacers (Sec. 5.1, Fig. 6).
Each layer is written as 16-bit grey or RGB, every layer pixel repeated to ``dots`` printer dots (so one
layer pixel spans ``dots / dpi`` inches), inside a white border (clear film) of :func:`sheet_border` pixels,
0.1 inch. The border carries black marks, none of which touches the layer's image:

* registration crosses at the four corners and the middle of each edge, mirror-symmetric about both centre
  lines of the sheet and the same on every layer, so the printed sheets can be aligned on top of each other;
* an orientation fiducial, a letter 'L', in the outer quadrant of the top-left corner (between the corner's
  cross and the sheet's edges), the same on every layer: it has no mirror or rotational symmetry and is the
  only mark at that corner, so a sheet turned over, turned 180° or transposed shows it mirrored or in another
  corner;
* optionally the layer's number, drawn as decimal digits in a 3×5 pixel font scaled to the border, in the
  outer quadrant of the top-right corner (:func:`label_box`): the only mark that differs between layers.

:func:`registration_marks` gives the crosses and the fiducial as a mask, :func:`label_mark` the number.
The values are linear transmittance, not sRGB: the PNG's ``gAMA`` chunk says gamma 1.0, its ``pHYs`` chunk
records the DPI. :func:`check_print` bounds the DPI, the dots and the sheet's size before any work.
"""

from __future__ import annotations

import math
import numbers
import struct
from pathlib import Path

import numpy as np

from hwdisplay.errors import InputError
from hwdisplay.io.images import png_levels, write_png_levels

MAX_DPI = 10000.0
"""The highest ``--print-dpi`` accepted."""
MAX_DOTS = 64
"""The most ``--print-dots`` (printer dots per layer pixel) accepted."""
MAX_SHEET_PIXELS = 2**28
"""The most pixels a sheet (layer and border) may have."""

_DIGITS = {  # 3×5 pixel font
    "0": ("###", "#.#", "#.#", "#.#", "###"),
    "1": (".#.", "##.", ".#.", ".#.", "###"),
    "2": ("###", "..#", "###", "#..", "###"),
    "3": ("###", "..#", ".##", "..#", "###"),
    "4": ("#.#", "#.#", "###", "..#", "..#"),
    "5": ("###", "#..", "###", "..#", "###"),
    "6": ("###", "#..", "###", "#.#", "###"),
    "7": ("###", "..#", "..#", ".#.", ".#."),
    "8": ("###", "#.#", "###", "#.#", "###"),
    "9": ("###", "#.#", "###", "..#", "###"),
}


def _one_line(value: object) -> str:
    """``repr(value)`` on one line, at most 40 characters (for error messages)."""
    text = " ".join(repr(value).split())
    return text if len(text) <= 40 else text[:37] + "..."


def sheet_border(dpi: float) -> int:
    """The width in pixels of the clear border around a layer: 0.1 inch at ``dpi``, at least 16 pixels."""
    return max(16, int(round(0.1 * dpi)))


def check_print(dpi: float, dots: int, layer_shape: tuple[int, ...]) -> None:
    """Check the print settings for a layer before any work (nothing is allocated).

    Parameters
    ----------
    dpi
        Printer resolution (``--print-dpi``): finite, in (0, :data:`MAX_DPI`].
    dots
        Printer dots per layer pixel (``--print-dots``): an integer in [1, :data:`MAX_DOTS`].
    layer_shape
        The layer's shape, ``(height, width)`` or ``(height, width, channels)``.

    Raises
    ------
    InputError
        With a one-line message naming the field ``print_dpi`` or ``print_dots``, if one is out of bounds or the
        sheet (layer and border) would have more than :data:`MAX_SHEET_PIXELS` pixels; naming the shape if the
        layer has fewer than two axes or no pixels.
    """
    if isinstance(dpi, bool) or not isinstance(dpi, numbers.Real) or not (math.isfinite(dpi) and 0 < dpi <= MAX_DPI):
        raise InputError(f"print_dpi must be a finite number in (0, {MAX_DPI:g}], got {_one_line(dpi)}",
                         field="print_dpi")
    if isinstance(dots, bool) or not isinstance(dots, numbers.Integral) or not 1 <= dots <= MAX_DOTS:
        raise InputError(f"print_dots must be an integer in [1, {MAX_DOTS}], got {_one_line(dots)}", field="print_dots")
    shape = tuple(layer_shape)
    if len(shape) < 2 or not all(isinstance(n, numbers.Integral) and n > 0 for n in shape[:2]):
        raise InputError(f"transparency: a layer needs a height and a width of at least 1, got shape {shape}")
    border = sheet_border(float(dpi))
    height, width = (int(n) * int(dots) + 2 * border for n in shape[:2])
    if height * width > MAX_SHEET_PIXELS:
        raise InputError(f"print_dpi {float(dpi):g} with print_dots {int(dots)}: the sheet would be {width} x "
                         f"{height} pixels ({width / dpi:.1f} x {height / dpi:.1f} in), over the limit of "
                         f"{MAX_SHEET_PIXELS} (2**28) pixels", field=("print_dpi", "print_dots"))


def _geometry(border: int) -> tuple[int, int, int, int, int]:
    """Offsets in a border of ``border`` pixels: cross centre, arm, half thickness, margin, corner box side.

    The corner box (for the fiducial and the label) lies ``margin`` pixels from the sheet's edges and from the
    corner's cross.
    """
    centre, arm, thick = border // 2, max(2, border // 3), max(1, border // 16)
    margin = thick
    return centre, arm, thick, margin, centre - thick - 2 * margin


def _crosses(height: int, width: int, border: int) -> np.ndarray:
    """The registration crosses, mirror-symmetric about both centre lines of the sheet."""
    rows, cols = height + 2 * border, width + 2 * border
    centre, arm, thick, _, _ = _geometry(border)
    mask = np.zeros((rows, cols), dtype=bool)
    # centres doubled, so that the middle of an even edge (a half pixel) is an integer
    down, across = (2 * centre, rows - 1, 2 * (rows - 1 - centre)), (2 * centre, cols - 1, 2 * (cols - 1 - centre))
    centres = [(r, c) for r in down for c in across if (r, c) != (rows - 1, cols - 1)]  # all but the sheet's centre

    def span(doubled: int, half: int, size: int) -> slice:
        """The pixels within ``half`` of the centre ``doubled / 2``."""
        return slice(max(-((2 * half - doubled) // 2), 0), min((doubled + 2 * half) // 2 + 1, size))

    for r, c in centres:
        mask[span(r, arm, rows), span(c, thick, cols)] = True
        mask[span(r, thick, rows), span(c, arm, cols)] = True
    return mask


def registration_marks(height: int, width: int, border: int) -> np.ndarray:
    """The marks that are the same on every layer: registration crosses and the orientation fiducial.

    Parameters
    ----------
    height, width
        The layer's size on the sheet, in printer dots.
    border
        The border's width in pixels (:func:`sheet_border`).

    Returns
    -------
    ndarray of bool, shape (height + 2 border, width + 2 border)
        True where the sheet is black; False over the whole layer area.
    """
    mask = _crosses(height, width, border)
    _, _, _, margin, side = _geometry(border)
    stroke, foot = max(1, side // 4), side - side // 3
    box = mask[margin : margin + side, margin : margin + side]  # top-left corner, outside the cross
    box[:, :stroke] = True  # the letter L: its stem
    box[side - stroke :, :foot] = True  # and its foot
    return mask


def label_box(height: int, width: int, border: int) -> tuple[slice, slice]:
    """Rows and columns of the sheet where :func:`label_mark` draws the layer's number (top-right corner)."""
    _, _, _, margin, side = _geometry(border)
    right = width + 2 * border - margin
    return slice(margin, margin + side), slice(right - side, right)


def label_mark(height: int, width: int, border: int, label: int) -> np.ndarray:
    """The layer's number as decimal digits in a 3×5 pixel font, scaled to fill :func:`label_box`.

    Parameters
    ----------
    height, width, border
        As for :func:`registration_marks`.
    label
        The number, at least 0.

    Returns
    -------
    ndarray of bool, shape (height + 2 border, width + 2 border)
        True on the digits, which lie inside :func:`label_box`, centred.

    Raises
    ------
    ValueError
        If ``label`` is not an integer at least 0, or its digits do not fit in the box at one pixel per font pixel.
    """
    if isinstance(label, bool) or not isinstance(label, numbers.Integral) or label < 0:
        raise ValueError(f"a transparency's label must be an integer at least 0, got {_one_line(label)}")
    text = str(int(label))
    glyphs = [np.array([[ch == "#" for ch in row] for row in _DIGITS[d]]) for d in text]
    gap = np.zeros((5, 1), dtype=bool)
    strip = np.hstack([part for g in glyphs for part in (g, gap)][:-1])  # 5 × (4 digits - 1)
    rows, cols = label_box(height, width, border)
    side = rows.stop - rows.start
    scale = min(side // strip.shape[0], side // strip.shape[1])
    if scale < 1:
        raise ValueError(f"label {label}: {len(text)} digits do not fit in a {border}-pixel border")
    digits = np.repeat(np.repeat(strip, scale, axis=0), scale, axis=1)
    top, left = rows.start + (side - digits.shape[0]) // 2, cols.start + (side - digits.shape[1]) // 2
    mask = np.zeros((height + 2 * border, width + 2 * border), dtype=bool)
    mask[top : top + digits.shape[0], left : left + digits.shape[1]] = digits
    return mask


def write_transparency(path: str | Path, layer: np.ndarray, dpi: float = 600.0, dots: int = 4,
                       label: int | None = None) -> None:
    """Write one layer (transmittance ``(h, w, channels)`` in [0, 1]) as a print-ready 16-bit PNG.

    The layer's values are quantised as :func:`hwdisplay.io.images.write_png` does
    (:func:`~hwdisplay.io.images.png_levels`), so the sheet's layer area holds the same levels as the layer's own
    16-bit PNG, each repeated ``dots`` × ``dots``.

    Parameters
    ----------
    path
        The PNG to write.
    layer
        The layer's transmittance, shape (h, w), (h, w, 1) or (h, w, 3).
    dpi
        Printer resolution recorded in the file, in (0, 10000].
    dots
        Printer dots per layer pixel (the layer's pitch is ``dots / dpi`` inches), 1 to 64.
    label
        The layer's number, drawn in the border's top-right corner (:func:`label_mark`); None draws none.

    Raises
    ------
    InputError
        If :func:`check_print` refuses ``dpi``, ``dots`` or the sheet's size, the layer has an unsupported shape,
        or the file cannot be written.
    ValueError
        If ``label`` is not an integer at least 0.
    """
    layer = np.asarray(layer)
    check_print(dpi, dots, layer.shape)
    levels = png_levels(layer, 16, path=Path(path))
    h, w = levels.shape[0] * dots, levels.shape[1] * dots
    border = sheet_border(dpi)
    marks = registration_marks(h, w, border)
    if label is not None:
        marks |= label_mark(h, w, border, label)
    sheet = np.full((h + 2 * border, w + 2 * border, *levels.shape[2:]), 65535, dtype=np.uint16)  # clear film
    sheet[border : border + h, border : border + w] = np.repeat(np.repeat(levels, dots, axis=0), dots, axis=1)
    sheet[marks] = 0
    per_metre = int(round(dpi / 0.0254))
    write_png_levels(path, sheet, linear=True, chunks=[(b"pHYs", struct.pack(">IIB", per_metre, per_metre, 1))])


def write_transparencies(display, folder: str | Path, print_dpi: float = 600.0, print_dots: int = 4) -> None:
    """A stacked display's own files in its result directory ``folder`` (the multilayer registry entry's
    ``files``): ``transparencies/LAYER.png``, one print-ready sheet per layer (its first subframe), numbered
    front first (:func:`write_transparency`)."""
    sheets = Path(folder) / "transparencies"
    sheets.mkdir()
    for n, (name, frames) in enumerate(display.parameters().items()):
        write_transparency(sheets / f"{name}.png", frames[0], print_dpi, print_dots, label=n)
