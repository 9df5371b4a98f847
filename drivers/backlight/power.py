"""The backlight's power cap: float LED levels in 0…1 to uint16 drive levels that no frame exceeds."""

from __future__ import annotations

import numpy as np

FULL_SCALE = 65535
"""The uint16 drive level of an LED at its peak."""


def power_cap(levels: np.ndarray, led_count: int, max_total: float = 1.0, max_per_led: float = 1.0) -> np.ndarray:
    """Float levels in 0…1 → uint16 drive levels that respect the power cap.

    Each LED is clipped at ``max_per_led`` of its peak, then the whole frame is scaled down uniformly if its
    sum exceeds ``max_total`` of all LEDs at peak. The caps are applied in integer drive units (floors), so
    no returned frame exceeds them. Values outside 0…1 are clipped.

    Raises
    ------
    ValueError
        If ``levels`` is not of shape ``(led_count,)`` or holds NaN or infinity.
    """
    return capped_levels(levels, led_count, max_total, max_per_led)[0]


def capped_levels(levels: np.ndarray, led_count: int, max_total: float, max_per_led: float) -> tuple[np.ndarray, bool]:
    """:func:`power_cap` and whether the total cap scaled the frame down."""
    a = np.asarray(levels)
    if a.shape != (led_count,):
        raise ValueError(f"backlight frame of shape {a.shape}: expected ({led_count},), one level per LED")
    if not np.issubdtype(a.dtype, np.number) or np.issubdtype(a.dtype, np.complexfloating):
        raise ValueError(f"backlight frame of dtype {a.dtype}: expected float levels in 0…1")
    a = a.astype(np.float64)
    if not np.isfinite(a).all():
        raise ValueError("backlight frame holds NaN or infinite levels")
    per_led = int(np.floor(max_per_led * FULL_SCALE))
    total = int(np.floor(max_total * FULL_SCALE * led_count))
    q = np.minimum(np.rint(np.clip(a, 0.0, 1.0) * FULL_SCALE).astype(np.int64), per_led)
    s = int(q.sum())
    if s > total:
        q = q * total // s  # exact integers: the sum of floors is at most total
    return q.astype(np.uint16), s > total
