"""PNG files: read as sRGB-decoded linear RGB or as integer levels, written as 8 or 16 bit (linear ones marked).

Every array handed out or taken in is RGB (never OpenCV's BGR), ``(height, width, channels)``. PNG files hold
sRGB-encoded values, so :func:`read_png` decodes them; :func:`write_png` encodes only when asked, and marks
linear files it writes (layers, transparencies) with a ``gAMA`` chunk of gamma 1.0. A file's header is checked
(PNG spec, Sec. 5.2-5.3, 11.2.2) and its pixels against the memory budget before any decoder sees it; files are
decoded from memory and written from memory, so any file name works.
"""

from __future__ import annotations

import warnings
import zlib
from collections.abc import Sequence
from pathlib import Path

import cv2
import numpy as np

from hwdisplay.errors import InputError
from hwdisplay.io.colour import as_float, linear_to_srgb, srgb_to_linear
from hwdisplay.io.image_files import captured_output, grey_or_rgb, require_file
from hwdisplay.memory import check_allocation

_PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
#: Bit depths allowed per PNG colour type (PNG spec, Sec. 11.2.2, Table 11.1) and the channels OpenCV decodes
#: it to (a palette to BGR or BGRA, grey + alpha to BGRA).
_PNG_COLOUR_TYPES = {0: ((1, 2, 4, 8, 16), 1), 2: ((8, 16), 3), 3: ((1, 2, 4, 8), 4), 4: ((8, 16), 4),
                     6: ((8, 16), 4)}
#: The largest PNG width or height (PNG spec, Sec. 11.2.2: 2^31 - 1).
_PNG_MAX_SIDE = (1 << 31) - 1


def _png_header(data: bytes, path: Path) -> tuple[int, int, int, int]:
    """``(width, height, bit_depth, decoded_channels)`` from the IHDR chunk of PNG ``data``, checked as the PNG
    spec (Sec. 5.2-5.3, 11.2.2) defines it, before any decoder sees the file.

    Raises
    ------
    InputError
        If ``data`` does not start with the signature and a whole, CRC-checked 13-byte IHDR chunk, or the
        header's size, bit depth, colour type, compression, filter or interlace method is not one PNG allows.
    """
    if not data.startswith(_PNG_SIGNATURE):
        raise InputError(f"{path}: not a PNG file (its first bytes are {data[:4]!r})")
    chunk = data[len(_PNG_SIGNATURE):len(_PNG_SIGNATURE) + 25]
    if len(chunk) < 25 or chunk[:8] != (13).to_bytes(4, "big") + b"IHDR":
        raise InputError(f"{path}: a PNG file without a whole IHDR header chunk first ({len(data)} bytes; "
                         "truncated?)")
    if zlib.crc32(chunk[4:21]) != int.from_bytes(chunk[21:25], "big"):
        raise InputError(f"{path}: the PNG header chunk (IHDR) fails its CRC: the file is corrupt")
    width, height = int.from_bytes(chunk[8:12], "big"), int.from_bytes(chunk[12:16], "big")
    depth, colour, compression, filtering, interlace = chunk[16:21]
    if not (1 <= width <= _PNG_MAX_SIDE and 1 <= height <= _PNG_MAX_SIDE):
        raise InputError(f"{path}: the PNG header gives {width} x {height} pixels (each side must be "
                         f"1-{_PNG_MAX_SIDE})")
    if colour not in _PNG_COLOUR_TYPES or depth not in _PNG_COLOUR_TYPES[colour][0]:
        raise InputError(f"{path}: the PNG header gives bit depth {depth} with colour type {colour}, which PNG "
                         "does not define")
    if (compression, filtering) != (0, 0) or interlace not in (0, 1):
        raise InputError(f"{path}: the PNG header gives compression {compression}, filter {filtering}, interlace "
                         f"{interlace} (PNG defines 0, 0, 0 or 1)")
    return width, height, depth, _PNG_COLOUR_TYPES[colour][1]


def _decode_levels(path: Path, working: int) -> np.ndarray:
    """The image file ``path`` decoded by OpenCV, unchanged (BGR order); a PNG's header checked first
    (:func:`_png_header`) and its decoded size, plus ``working`` bytes per pixel the caller needs, against the
    memory budget. The decoder's own messages become the error (or warnings), never lines of its own."""
    require_file(path)
    data = path.read_bytes()  # then decoded from memory: any file name, UTF-8 or not, reaches the decoder
    if path.suffix.lower() == ".png" or data.startswith(_PNG_SIGNATURE):
        width, height, depth, channels = _png_header(data, path)
        check_allocation(f"{path}: a PNG of {width} x {height} pixels",
                         width * height * (channels * (2 if depth == 16 else 1) + working))
    with captured_output() as messages:
        raw = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED) if data else None
    if raw is None:
        reason = next((m for m in reversed(messages) if "libpng error" in m), messages[-1] if messages else "")
        raise InputError(f"{path}: not a readable image file" + (f" ({reason})" if reason else ""))
    for message in messages:
        warnings.warn(f"{path}: {message}", stacklevel=3)
    return raw


def read_png_levels(path: str | Path) -> np.ndarray:
    """Read an 8- or 16-bit PNG as its integer levels, RGB, without any decoding.

    Grey images are repeated to three channels, alpha is dropped.

    Returns
    -------
    ndarray of uint8 or uint16, shape (H, W, 3)

    Raises
    ------
    InputError
        If the file is missing, unreadable or not 8/16 bit, its PNG header is malformed, or its pixels take more
        than the memory budget (:mod:`hwdisplay.memory`).
    """
    return _rgb_levels(Path(path), 6)  # the RGB copy, 16 bit


def _rgb_levels(path: Path, working: int) -> np.ndarray:
    """:func:`read_png_levels` with ``working`` bytes per pixel of the caller's on top in the memory check."""
    raw = _decode_levels(path, working)
    if raw.dtype not in (np.uint8, np.uint16):
        raise InputError(f"{path}: unsupported sample type {raw.dtype} (need 8 or 16 bit)")
    if raw.ndim == 2:
        raw = raw[:, :, None]
    if raw.shape[2] <= 2:  # grey, grey + alpha
        return np.repeat(raw[:, :, :1], 3, axis=2)
    return np.ascontiguousarray(raw[:, :, 2::-1])  # BGR, BGRA


def read_png(path: str | Path) -> np.ndarray:
    """Read an 8- or 16-bit PNG as linear RGB.

    Grey images are repeated to three channels, alpha is dropped, values are sRGB-decoded.

    Parameters
    ----------
    path
        The PNG file.

    Returns
    -------
    ndarray of float32, shape (H, W, 3)
        Linear RGB in [0, 1].

    Raises
    ------
    InputError
        If the file is missing, unreadable or not 8/16 bit.
    """
    rgb = _rgb_levels(Path(path), 6 + 12)  # the RGB copy and the float32 image
    top = np.iinfo(rgb.dtype).max  # a table of the levels: as decoding each value, without float64 images
    return srgb_to_linear(np.arange(top + 1) / float(top)).astype(np.float32)[rgb]


def write_png(path: str | Path, rgb: np.ndarray, bits: int = 16, srgb: bool = False, linear: bool = False) -> None:
    """Write an RGB or grey image in [0, 1] as an 8- or 16-bit PNG.

    Parameters
    ----------
    path
        The file to write.
    rgb
        Values, shape (H, W, 3), (H, W) or (H, W, 1); clipped to [0, 1] (NaN written as 0).
    bits
        16 or 8.
    srgb
        Encode with :func:`linear_to_srgb` before quantising (for linear input); otherwise the values
        are written as they are.
    linear
        The values written are linear (transmittances, not sRGB): mark the file with a ``gAMA`` chunk of
        gamma 1.0 (:func:`write_png_levels`), so that readers do not decode it as sRGB. Not with ``srgb``.

    Raises
    ------
    InputError
        If the image has an unsupported shape or the file cannot be written.
    """
    if srgb and linear:
        raise ValueError("a PNG is either sRGB-encoded or linear, not both")
    write_png_levels(path, png_levels(rgb, bits, srgb, Path(path)), linear=linear)


def png_levels(rgb: np.ndarray, bits: int = 16, srgb: bool = False, path: Path = Path("image")) -> np.ndarray:
    """The integer levels :func:`write_png` writes for ``rgb``: (H, W) grey or (H, W, 3), uint8 or uint16.

    Values are clipped to [0, 1] (NaN taken as 0), sRGB-encoded if ``srgb``, and rounded to the nearest level;
    ``path`` only names the image in errors.
    """
    if bits not in (8, 16):
        raise ValueError(f"PNG bit depth must be 8 or 16, got {bits}")
    a = np.clip(np.nan_to_num(as_float(grey_or_rgb(rgb, path)), nan=0.0), 0.0, 1.0)
    if srgb:
        a = linear_to_srgb(a)
    dtype = np.uint8 if bits == 8 else np.uint16
    return np.rint(a * np.iinfo(dtype).max).astype(dtype)


#: The ``gAMA`` value of a linear PNG: the file gamma × 100000, 1.0 for linear samples (PNG spec, Sec. 11.3.3.2).
PNG_LINEAR_GAMMA = 100_000


def png_with_chunks(png: bytes, chunks: Sequence[tuple[bytes, bytes]]) -> bytes:
    """``png`` with ancillary chunks ``(type, data)`` inserted, in this order, right after ``IHDR``: so before
    ``PLTE`` and ``IDAT``, as ``gAMA`` and ``pHYs`` must come (PNG spec, Sec. 5.6). Each chunk is its length,
    type, data and the CRC-32 of type and data (Sec. 5.3)."""
    ihdr_end = len(_PNG_SIGNATURE) + 8 + 13 + 4  # IHDR: length and type, 13 data bytes, CRC
    inserted = b"".join(len(data).to_bytes(4, "big") + kind + data + zlib.crc32(kind + data).to_bytes(4, "big")
                        for kind, data in chunks)
    return png[:ihdr_end] + inserted + png[ihdr_end:]


def write_png_levels(path: str | Path, levels: np.ndarray, linear: bool = False,
                     chunks: Sequence[tuple[bytes, bytes]] = ()) -> None:
    """Write integer levels (uint8 or uint16, H×W×3 RGB or H×W grey) as a PNG, unchanged; ``linear`` adds a
    ``gAMA`` chunk of gamma 1.0 (the levels are linear, not sRGB), then come the ancillary ``chunks``
    ``(type, data)`` (:func:`png_with_chunks`; OpenCV writes neither)."""
    path = Path(path)
    a = grey_or_rgb(levels, path)
    if a.dtype not in (np.uint8, np.uint16):
        raise ValueError(f"PNG levels must be uint8 or uint16, got {a.dtype}")
    if a.ndim == 3:
        a = np.ascontiguousarray(a[:, :, ::-1])
    encoded, data = cv2.imencode(".png", a)
    if not encoded:
        raise InputError(f"{path}: cannot encode PNG file")
    png = data.tobytes()
    extra = [(b"gAMA", PNG_LINEAR_GAMMA.to_bytes(4, "big"))] if linear else []
    path.write_bytes(png_with_chunks(png, [*extra, *chunks]))  # from memory: any file name, UTF-8 or not
