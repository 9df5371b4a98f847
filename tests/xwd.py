"""A reader for X Window Dump files (what ``xwd`` writes), for the window tests' screenshots.

The format (``X11/XWDFile.h``): a header of 25 big-endian CARD32 fields, then the window name (the
header's ``header_size`` counts it), then ``ncolors`` colormap entries of 12 bytes (also big-endian),
then ``pixmap_height`` rows of ``bytes_per_line`` bytes in the image's own ``byte_order``. Only what
TrueColor/DirectColor screens give is read: ZPixmap with 24 or 32 bits per pixel, channels taken from
the header's red, green and blue masks.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass

import numpy as np

FIELDS = ("header_size", "file_version", "pixmap_format", "pixmap_depth", "pixmap_width", "pixmap_height",
          "xoffset", "byte_order", "bitmap_unit", "bitmap_bit_order", "bitmap_pad", "bits_per_pixel",
          "bytes_per_line", "visual_class", "red_mask", "green_mask", "blue_mask", "bits_per_rgb",
          "colormap_entries", "ncolors", "window_width", "window_height", "window_x", "window_y",
          "window_bdrwidth")
XWD_FILE_VERSION = 7
Z_PIXMAP = 2
MSB_FIRST = 1
COLOR_ENTRY_BYTES = 12  # CARD32 pixel, CARD16 red, green, blue, CARD8 flags, CARD8 pad
TRUE_COLOR, DIRECT_COLOR = 4, 5


@dataclass
class XwdImage:
    """A decoded dump: ``rgb`` (height × width × 3, uint8), the window name and the raw header."""

    rgb: np.ndarray
    name: str
    header: dict[str, int]


def _channel(pixels: np.ndarray, mask: int) -> np.ndarray:
    """The bits of ``mask`` in ``pixels``, scaled to 0…255."""
    if mask == 0:
        raise ValueError("XWD: a colour mask is zero")
    shift = (mask & -mask).bit_length() - 1
    bits = bin(mask).count("1")
    if mask >> shift != (1 << bits) - 1:
        raise ValueError(f"XWD: colour mask {mask:#x} is not contiguous")
    value = (pixels >> np.uint32(shift)) & np.uint32((1 << bits) - 1)
    if bits == 8:
        return value.astype(np.uint8)
    return np.rint(value.astype(np.float64) * 255.0 / ((1 << bits) - 1)).astype(np.uint8)


def parse_xwd(data: bytes) -> XwdImage:
    """Decode the bytes of an XWD file (see the module docstring); ``ValueError`` if it is not one this reads."""
    if len(data) < 4 * len(FIELDS):
        raise ValueError(f"XWD: {len(data)} bytes is shorter than the header")
    header = dict(zip(FIELDS, struct.unpack(">25I", data[: 4 * len(FIELDS)]), strict=True))
    if header["file_version"] != XWD_FILE_VERSION:
        raise ValueError(f"XWD: file version {header['file_version']}, expected {XWD_FILE_VERSION}")
    if header["pixmap_format"] != Z_PIXMAP:
        raise ValueError(f"XWD: pixmap format {header['pixmap_format']}, only ZPixmap ({Z_PIXMAP}) is read")
    if header["visual_class"] not in (TRUE_COLOR, DIRECT_COLOR):
        raise ValueError(f"XWD: visual class {header['visual_class']}, only TrueColor/DirectColor are read")
    bpp, stride = header["bits_per_pixel"], header["bytes_per_line"]
    width, height = header["pixmap_width"], header["pixmap_height"]
    if bpp not in (24, 32):
        raise ValueError(f"XWD: {bpp} bits per pixel, only 24 and 32 are read")
    name = data[4 * len(FIELDS) : header["header_size"]].split(b"\0", 1)[0].decode(errors="replace")
    start = header["header_size"] + header["ncolors"] * COLOR_ENTRY_BYTES
    end = start + height * stride
    if len(data) < end or stride < width * bpp // 8:
        raise ValueError(f"XWD: {len(data)} bytes, the header needs {end} ({height} rows of {stride} bytes)")
    rows = np.frombuffer(data, dtype=np.uint8, count=height * stride, offset=start).reshape(height, stride)
    if bpp == 32:
        order = ">u4" if header["byte_order"] == MSB_FIRST else "<u4"
        pixels = rows[:, : 4 * width].copy().view(order).astype(np.uint32).reshape(height, width)
    else:
        b = rows[:, : 3 * width].reshape(height, width, 3).astype(np.uint32)
        if header["byte_order"] == MSB_FIRST:
            pixels = (b[..., 0] << 16) | (b[..., 1] << 8) | b[..., 2]
        else:
            pixels = (b[..., 2] << 16) | (b[..., 1] << 8) | b[..., 0]
    rgb = np.stack([_channel(pixels, header[f"{c}_mask"]) for c in ("red", "green", "blue")], axis=-1)
    return XwdImage(rgb, name, header)
