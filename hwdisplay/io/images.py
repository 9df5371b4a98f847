"""Image files in and out: PNG through OpenCV (:mod:`hwdisplay.io.png`), OpenEXR through the OpenEXR 3.x
bindings (:mod:`hwdisplay.io.exr`), the sRGB transfer function (:mod:`hwdisplay.io.colour`); this module gathers
their public names and checks the values of an image just read (:func:`check_finite_nonnegative`).

Every array handed out or taken in is RGB (never OpenCV's BGR), ``(height, width, channels)``, with
linear values. PNG files hold sRGB-encoded values, so :func:`read_png` decodes them; :func:`write_png`
encodes only when asked, and marks linear files it writes (layers, transparencies) with a ``gAMA`` chunk of
gamma 1.0. EXR files hold linear floats as they are, one part (:func:`write_exr`) or several
(:func:`write_exr_parts`).

Every problem with a file raises :class:`~hwdisplay.errors.InputError` with a one-line message that starts
with the file name.
"""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np

from hwdisplay.errors import InputError
from hwdisplay.io.colour import linear_to_srgb, srgb_to_linear
from hwdisplay.io.exr import read_exr, read_exr_with_attributes, write_exr, write_exr_parts
from hwdisplay.io.png import (
    PNG_LINEAR_GAMMA,
    png_levels,
    png_with_chunks,
    read_png,
    read_png_levels,
    write_png,
    write_png_levels,
)

__all__ = [
    "NEGATIVE_TOLERANCE", "PNG_LINEAR_GAMMA", "check_finite_nonnegative", "linear_to_srgb", "png_levels",
    "png_with_chunks", "read_exr", "read_exr_with_attributes", "read_png", "read_png_levels", "srgb_to_linear",
    "write_exr", "write_exr_parts", "write_png", "write_png_levels",
]


#: Negative values no deeper than this fraction of the median of an image's positive values are noise of
#: lossy compression and colour transforms (a CC0 HDRI of 512 × 1024 pixels held 506 values down to
#: −0.0016 at a median of 0.45): :func:`check_finite_nonnegative` clamps them to zero with a warning.
NEGATIVE_TOLERANCE = 1e-2


def check_finite_nonnegative(array: np.ndarray, path: str | Path) -> None:
    """Check that ``array`` (an image just read from ``path``) is finite and non-negative, clamping in
    place negative values within :data:`NEGATIVE_TOLERANCE` of the median of its positive values to zero,
    with one warning that gives their count and minimum.

    Raises
    ------
    InputError
        Naming ``path``, if ``array`` holds NaN or infinite values, or negative values beyond the tolerance.
    """
    bad = np.count_nonzero(~np.isfinite(array))
    if bad:
        raise InputError(f"{path}: {bad} NaN/Inf values")
    negative = array < 0
    count = np.count_nonzero(negative)
    if not count:
        return
    positive = array[array > 0]
    tolerance = NEGATIVE_TOLERANCE * float(np.median(positive)) if positive.size else 0.0
    lowest = float(array.min())
    if -lowest > tolerance:
        raise InputError(f"{path}: {count} negative values (min {lowest:g}), beyond the noise that compression "
                         f"leaves ({NEGATIVE_TOLERANCE:g} x the median {tolerance / NEGATIVE_TOLERANCE:g} of the "
                         "positive values)")
    array[negative] = 0
    warnings.warn(f"{path}: {count} slightly negative values (min {lowest:g}, within {NEGATIVE_TOLERANCE:g} x the "
                  f"median {tolerance / NEGATIVE_TOLERANCE:g} of the positive values) clamped to 0", stacklevel=2)
