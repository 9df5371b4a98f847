"""Print-ready transparencies of attenuation layers: 16-bit PNGs at a given DPI with registration marks.

Tomographic prototypes are printed on transparency film and stacked with spacers (Sec. 5.1, Fig. 6).
Each layer is written as 16-bit grey or RGB, every layer pixel repeated to ``dots`` printer dots (so one
layer pixel spans ``dots / dpi`` inches), inside a white border (clear film) that carries black
registration crosses at the four corners and the middle of each edge, in the same place on every layer,
so the printed sheets can be aligned on top of each other. The PNG's ``pHYs`` chunk records the DPI.
"""

from __future__ import annotations

import struct
import zlib
from pathlib import Path

import numpy as np

from hwdisplay.errors import InputError
from hwdisplay.io.images import write_png


def _with_dpi(path: Path, dpi: float) -> None:
    """Insert a ``pHYs`` chunk (pixels per metre) after the PNG's header chunk."""
    data = path.read_bytes()
    per_metre = int(round(dpi / 0.0254))
    body = b"pHYs" + struct.pack(">IIB", per_metre, per_metre, 1)
    chunk = struct.pack(">I", 9) + body + struct.pack(">I", zlib.crc32(body) & 0xFFFFFFFF)
    end_of_header = 8 + 4 + 4 + 13 + 4  # signature, IHDR length, type, data, CRC
    path.write_bytes(data[:end_of_header] + chunk + data[end_of_header:])


def registration_marks(height: int, width: int, border: int) -> np.ndarray:
    """A mask ``(height + 2 border, width + 2 border)`` of the crosses drawn in the border."""
    mask = np.zeros((height + 2 * border, width + 2 * border), dtype=bool)
    arm, thick = max(2, border // 3), max(1, border // 16)
    centres = [(r, c) for r in (border // 2, height + border + border // 2 - 1) for c in (border // 2, width + border
                                                                                          + border // 2 - 1)]
    centres += [(border // 2, border + width // 2), (height + border + border // 2 - 1, border + width // 2),
                (border + height // 2, border // 2), (border + height // 2, width + border + border // 2 - 1)]
    for r, c in centres:
        mask[max(r - arm, 0) : r + arm + 1, max(c - thick, 0) : c + thick + 1] = True
        mask[max(r - thick, 0) : r + thick + 1, max(c - arm, 0) : c + arm + 1] = True
    return mask


def write_transparency(path: str | Path, layer: np.ndarray, dpi: float = 600.0, dots: int = 4) -> None:
    """Write one layer (transmittance ``(h, w, channels)`` in [0, 1]) as a print-ready 16-bit PNG.

    Parameters
    ----------
    path
        The PNG to write.
    layer
        The layer's transmittance.
    dpi
        Printer resolution recorded in the file.
    dots
        Printer dots per layer pixel (the layer's pitch is ``dots / dpi`` inches).
    """
    if not dpi > 0 or dots < 1:
        raise InputError(f"transparency: dpi must be positive and dots at least 1, got {dpi}, {dots}")
    image = np.repeat(np.repeat(np.asarray(layer, dtype=np.float64), dots, axis=0), dots, axis=1)
    h, w = image.shape[:2]
    border = max(16, int(round(0.1 * dpi)))  # 0.1 inch of clear film around the layer
    sheet = np.ones((h + 2 * border, w + 2 * border, image.shape[2]))
    sheet[border : border + h, border : border + w] = image
    sheet[registration_marks(h, w, border)] = 0.0
    path = Path(path)
    write_png(path, sheet, bits=16)
    _with_dpi(path, dpi)
