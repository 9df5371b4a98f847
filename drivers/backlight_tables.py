"""The measured keys of a prototype's ``[backlight]`` table (``drivers/prototype.py``): the LED ``positions`` and
``gains`` CSVs, and a calibration profile's ``[backlight]`` table (``hwdisplay calibrate --steps backlight``), whose
``psf``, ``psf_sigma``, ``positions`` and ``gains`` replace the prototype's, their paths relative to the profile.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from hwdisplay.errors import InputError
from hwdisplay.io.config import read_csv

if TYPE_CHECKING:
    from hwdisplay.drivers.prototype import PanelSpec

#: The ``[backlight]`` keys a calibration profile may give.
PROFILE_BACKLIGHT_KEYS = {"psf", "psf_sigma", "positions", "gains"}


def led_positions(table: dict[str, Any], where: str, path: Path, count: int, panel: PanelSpec) -> np.ndarray:
    """The ``positions`` CSV of the ``[backlight]`` table: ``count`` lines of ``x,y`` inside the LCD."""
    file = table["positions"]
    if not isinstance(file, str) or not file:
        raise InputError(f"{where}.positions must be the path of a CSV file, got {file!r}")
    csv = path.parent / file
    xy = read_csv(csv, f"{where}.positions")
    if xy.shape != (count, 2):
        raise InputError(f"{where}.positions {csv}: {xy.shape[0]} lines of {xy.shape[1]} values, expected {count} "
                         "lines of x,y (one per LED)")
    inside = (xy[:, 0] >= -0.5) & (xy[:, 0] < panel.width - 0.5) & (xy[:, 1] >= -0.5) & (xy[:, 1] < panel.height - 0.5)
    if not np.all(np.isfinite(xy)) or not inside.all():
        raise InputError(f"{where}.positions {csv}: {np.count_nonzero(~inside)} LED(s) outside the "
                         f"{panel.width}x{panel.height} LCD")
    return xy


def led_gains(table: dict[str, Any], where: str, path: Path, count: int) -> np.ndarray:
    """The ``gains`` CSV of the ``[backlight]`` table: ``count`` lines of one positive gain."""
    file = table["gains"]
    if not isinstance(file, str) or not file:
        raise InputError(f"{where}.gains must be the path of a CSV file, got {file!r}")
    gains = read_csv(path.parent / file, f"{where}.gains").reshape(-1)
    if gains.shape != (count,) or not np.all(np.isfinite(gains)) or gains.min() <= 0:
        raise InputError(f"{where}.gains {path.parent / file}: expected {count} positive numbers, one per LED")
    return gains


def profile_backlight(data: dict[str, Any], profile: dict[str, Any], profile_path: Path) -> None:
    """Replace the prototype's ``[backlight]`` keys by the profile's (its paths resolved against the profile)."""
    table = profile.pop("backlight")
    where = f"{profile_path}: [backlight]"
    if (not isinstance(table, dict) or set(table) - PROFILE_BACKLIGHT_KEYS
            or not isinstance(data.get("backlight"), dict)):
        raise InputError(f"{where}: a table of {', '.join(sorted(PROFILE_BACKLIGHT_KEYS))}, for a prototype with a "
                         "[backlight] table")
    paths = {k: str(profile_path.parent / v) for k, v in table.items() if k != "psf_sigma" and v != "gaussian"}
    data["backlight"] = {**data["backlight"], **table, **paths}
