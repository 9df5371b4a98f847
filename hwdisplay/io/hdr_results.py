"""The result directory of an HDR run (Sec. 5.4, Eq. 11), written atomically and read back for playback.

Per animation frame ``f`` (a still has one), the LCD transmittance ``ξ_f`` and the LED levels ``ξ_b,f`` of
the dual modulation ``L_f = ξ_f ⊙ (H ξ_b,f)``::

    result.json        the record (:mod:`hwdisplay.io.record`, kind ``hdr``): display "hdr", frames F,
                       lcd_size [width, height], led_grid [cols, rows], log-luminance PSNR (psnr_db), relative
                       error, backlight power, the greedy baseline's, per-frame values, walking-LED metric,
                       timings, configuration
    lcd/lcd_FFF.png    the LCD ξ_f of frame FFF, 16-bit RGB linear transmittance (0 … 65535 ↔ 0 … 1), gAMA 1.0
                       (and lcd_FFF.exr, float)
    leds.csv           a header row (led_0, led_1, …), then one row per frame, one column per LED (row-major
                       from the top-left), in [0, 1] (:mod:`hwdisplay.io.leds`; files without the header are
                       read too)
    views/             tone-mapped target, shown image and backlight per frame (8-bit PNG, log scale)
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from hwdisplay.errors import InputError

if TYPE_CHECKING:
    from hwdisplay.hdr import HDRRun


@dataclass
class HdrResult:
    """An HDR result read from its directory.

    Attributes
    ----------
    lcd
        Per frame, the LCD levels ``(H, W, 3)`` uint16 (``ξ_f × 65535``).
    leds
        ``(F, K)`` LED levels in [0, 1].
    led_grid
        ``(columns, rows)`` if ``result.json`` gives it.
    lcd_size
        ``(width, height)`` of the LCD images.
    meta
        ``result.json``.
    """

    lcd: list[np.ndarray]
    leds: np.ndarray
    led_grid: tuple[int, int] | None
    lcd_size: tuple[int, int]
    meta: dict

    @property
    def frames(self) -> int:
        """Animation frames F."""
        return len(self.lcd)


def _log_tonemap(image: np.ndarray, floor: float = 1e-5) -> np.ndarray:
    """Display units to [0, 1] on a log scale from ``floor`` to 1 (for looking at, not for playback)."""
    return np.clip(np.log10(np.maximum(image, 0.0) + floor) / -np.log10(floor) + 1.0, 0.0, 1.0)


def write_hdr_result(run: HDRRun, out: str | Path, *, command_line: Sequence[str] | None = None,
                     geometry: dict[str, Any] | None = None) -> dict[str, Any]:
    """Write the result directory of ``run`` atomically (layout in the module docstring); return its record.

    ``command_line`` is recorded in ``result.json`` as the command that made it (``None``: none), ``geometry``
    as its ``geometry`` (:func:`hwdisplay.geometry.lcd_geometry`; ``None``: made for no prototype).
    """
    from hwdisplay.io.images import write_exr, write_png
    from hwdisplay.io.leds import write_leds_csv
    from hwdisplay.io.outdir import atomic_directory
    from hwdisplay.io.record import write_record

    summary = {**run.summary(), **({} if geometry is None else {"geometry": geometry})}
    with atomic_directory(out) as work:
        (work / "lcd").mkdir()
        (work / "views").mkdir()
        for n, (lcd, emitted, backlight) in enumerate(zip(run.lcd, run.emitted, run.backlight, strict=True)):
            write_png(work / "lcd" / f"lcd_{n:03d}.png", lcd, bits=16, linear=True)
            write_exr(work / "lcd" / f"lcd_{n:03d}.exr", lcd.astype(np.float32))
            write_png(work / "views" / f"target_{n:03d}.png", _log_tonemap(run.target.frames[n]), bits=8)
            write_png(work / "views" / f"shown_{n:03d}.png", _log_tonemap(emitted), bits=8)
            write_png(work / "views" / f"backlight_{n:03d}.png", _log_tonemap(backlight), bits=8)
        write_leds_csv(work / "leds.csv", np.asarray(run.leds))
        return write_record(work, "hdr", summary, command_line)


def _read_lcd(root: Path, count: int) -> list[np.ndarray]:
    """The ``count`` LCD frames of the result at ``root``, 16-bit and all of one size."""
    from hwdisplay.io.images import read_png_levels

    lcd = []
    for f in range(count):
        path = root / "lcd" / f"lcd_{f:03d}.png"
        levels = read_png_levels(path)
        if levels.dtype != np.uint16:
            raise InputError(f"{path}: an 8-bit PNG; the LCD frames are 16-bit")
        if lcd and levels.shape != lcd[0].shape:
            raise InputError(f"{path} is {levels.shape[1]}x{levels.shape[0]}, "
                             f"lcd_000.png is {lcd[0].shape[1]}x{lcd[0].shape[0]}")
        lcd.append(levels)
    return lcd


def read_hdr_result(result_dir: str | Path) -> HdrResult:
    """Read an HDR result directory (see the module docstring; its record of any format version this
    hwdisplay reads, :mod:`hwdisplay.io.record`).

    Raises
    ------
    InputError
        If a file is missing or malformed, the result is not an HDR result, or the frame counts, image sizes
        or LED counts disagree.
    """
    from hwdisplay.io.leds import read_leds_csv
    from hwdisplay.io.record import check_kind, read_record
    from hwdisplay.io.schema import check_hdr_record

    root = Path(result_dir)
    meta_path = root / "result.json"
    meta = read_record(root)
    count = check_hdr_record(meta, meta_path)
    check_kind(meta, meta_path, "hdr")
    lcd = _read_lcd(root, count)
    h, w = lcd[0].shape[:2]
    size = meta.get("lcd_size")
    if size is not None and list(size) != [w, h]:
        raise InputError(f"{meta_path}: lcd_size {size} but the LCD frames are {w}x{h}")
    leds_path = root / "leds.csv"
    leds = read_leds_csv(leds_path)
    if leds.shape[0] != count:
        raise InputError(f"{leds_path}: {leds.shape[0]} rows, result.json says {count} frames")
    if not np.all(np.isfinite(leds)) or leds.min(initial=0.0) < 0 or leds.max(initial=0.0) > 1:
        raise InputError(f"{leds_path}: LED levels must be finite and in [0, 1]")
    grid = meta.get("led_grid")
    led_grid = None
    if grid is not None:
        led_grid = (grid[0], grid[1])
        if grid[0] * grid[1] != leds.shape[1]:
            raise InputError(f"{leds_path}: {leds.shape[1]} LEDs per row, result.json's led_grid {grid} is "
                             f"{grid[0] * grid[1]}")
    return HdrResult(lcd, leds, led_grid, (w, h), meta)
