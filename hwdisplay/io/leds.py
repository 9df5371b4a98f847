"""LED levels as CSV files: an HDR result's ``leds.csv`` and the record of a played backlight.

``leds.csv`` (written by :func:`~hwdisplay.io.hdr_results.write_hdr_result`, read by
:func:`~hwdisplay.io.hdr_results.read_hdr_result`)::

    led_0,led_1,...,led_K-1      the header: LED k, row-major from the top-left (as on the wire)
    0.125000,0.500000,...        one row per animation frame, levels in [0, 1]

Files written before the header was added (rows of numbers only) are read as well.

The playback record (``hwdisplay hdr play --led-record FILE``, :func:`write_led_record`)::

    shown,frame,time_s,led_0,...,led_K-1
    0,0,12.345678,0.125000,...   one row per shown frame: its number, the animation frame, when its LEDs were
                                 latched (the flip's timestamp, s) and the levels submitted to the backlight
                                 (before the driver's power cap), in [0, 1]

Both open in a spreadsheet or ``pandas.read_csv`` with named columns.
"""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np

from hwdisplay.errors import InputError

#: The first columns of a playback record, before the LEDs.
RECORD_COLUMNS = ("shown", "frame", "time_s")


def led_header(count: int) -> str:
    """The header row of ``count`` LED columns: ``led_0,led_1,…``."""
    return ",".join(f"led_{k}" for k in range(count))


def write_leds_csv(path: str | Path, levels: np.ndarray) -> None:
    """Write ``(F, K)`` LED levels in [0, 1] as ``leds.csv`` (header, then one row per frame, 6 decimals)."""
    levels = np.atleast_2d(np.asarray(levels, dtype=np.float64))
    np.savetxt(path, levels, delimiter=",", fmt="%.6f", header=led_header(levels.shape[1]), comments="")


def read_leds_csv(path: str | Path) -> np.ndarray:
    """Read ``leds.csv``: ``(F, K)`` float64 levels, with or without the header row.

    Raises
    ------
    InputError
        If the file is missing, is not a table of numbers under an optional header, has no rows, or the
        header names another number of columns than the rows have.
    """
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: file not found")
    try:
        first = path.read_text().partition("\n")[0]
    except (OSError, UnicodeDecodeError) as error:
        raise InputError(f"{path}: not a CSV text file ({error})") from None
    names = [name.strip() for name in first.split(",")]
    header = bool(first.strip()) and not _is_number(names[0])
    try:
        with warnings.catch_warnings():  # a header alone: no rows, refused below in one line, not a warning too
            warnings.filterwarnings("ignore", ".*input contained no data", UserWarning)
            levels = np.loadtxt(path, delimiter=",", dtype=np.float64, ndmin=2, skiprows=int(header))
    except ValueError as error:
        raise InputError(f"{path}: not a table of numbers ({error})") from None
    if levels.size == 0:
        raise InputError(f"{path}: no rows of LED levels" + (" under its header" if header else ""))
    if header and levels.size and len(names) != levels.shape[1]:
        raise InputError(f"{path}: the header names {len(names)} columns, the rows have {levels.shape[1]}")
    return levels


def _is_number(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


def check_record_path(path: str | Path) -> None:
    """Raise ``InputError`` unless ``path`` can take a playback record: a new file in an existing folder, or
    an earlier record (its first line is the record header), which is replaced; never another file."""
    path = Path(path)
    if path.is_dir():
        raise InputError(f"led_record {path}: is a directory", field="led_record")
    if path.exists():
        try:
            with path.open("rb") as stream:
                first = stream.readline(256).decode("ascii", errors="replace")
        except OSError as error:
            raise InputError(f"led_record {path}: cannot read it ({error.strerror or error})",
                             field="led_record") from None
        if [name.strip() for name in first.split(",")[:3]] != list(RECORD_COLUMNS):
            raise InputError(f"led_record {path}: exists and is not an LED record; name a new file", field="led_record")
    elif not path.parent.is_dir():
        raise InputError(f"led_record {path}: no folder {path.parent}", field="led_record")


def write_led_record(path: str | Path, shown_frames: list[int], times: list[float], levels: list[np.ndarray]) \
        -> None:
    """Write the playback record (see the module docstring): per shown frame its animation frame, latch time
    and the LED levels submitted."""
    count = levels[0].size if levels else 0
    table = np.column_stack([np.arange(len(shown_frames)), shown_frames, times,
                             np.reshape(levels, (len(shown_frames), count))]) if levels else np.empty((0, 3))
    header = ",".join(RECORD_COLUMNS) + ("," + led_header(count) if count else "")
    np.savetxt(path, table, delimiter=",", fmt=["%d", "%d", "%.6f"] + ["%.6f"] * count, header=header, comments="")
