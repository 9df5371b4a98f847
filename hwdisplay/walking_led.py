"""The walking-LED metric of HDR animations (Sec. 5.4): how much the backlight changes where the target does not.

A backlight that follows a moving object switches LEDs on and off in its halo, where the image itself is
still: the "walking LED" artefact. :func:`walking_led` is the RMS frame-to-frame change of log10 backlight
over the pixels where the target did not change (:func:`static_pixels`), which is also where the temporal
term of Eq. 12 (:mod:`hwdisplay.hdr`) ties a frame's backlight to its neighbours'.
"""

from __future__ import annotations

import numpy as np
from scipy import ndimage

from hwdisplay.displays.hdr import luminance

#: Luminance change (log10) below which a pixel counts as static between frames, and the dilation (pixels)
#: of the changed region: the walking-LED metric and the temporal term look only where nothing moved.
STATIC_CHANGE, STATIC_MARGIN = 0.01, 3


def walking_led(backlights: np.ndarray, frames: np.ndarray, floor: float = 1e-5) -> float:
    """The walking-LED metric: RMS over frame transitions and static pixels (target luminance unchanged by
    more than ``STATIC_CHANGE`` decades, ``STATIC_MARGIN`` pixels away from any change) of the change of
    ``log10(B + δ)``; 0 for a single frame."""
    values = []
    for t in range(1, len(backlights)):
        static = static_pixels(frames[t - 1], frames[t], floor)
        change = np.log10(backlights[t] + floor) - np.log10(backlights[t - 1] + floor)
        if static.any():
            values.append(float(np.mean(change[static] ** 2)))
    return float(np.sqrt(np.mean(values))) if values else 0.0


def static_pixels(previous: np.ndarray, current: np.ndarray, floor: float = 1e-5) -> np.ndarray:
    """Where the target's luminance did not change between two frames ``(H, W, C)``: boolean ``(H, W)``."""
    change = np.abs(np.log10(luminance(current) + floor) - np.log10(luminance(previous) + floor))
    return ~ndimage.binary_dilation(change > STATIC_CHANGE, iterations=STATIC_MARGIN)
