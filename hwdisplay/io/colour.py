"""The sRGB transfer function (IEC 61966-2-1): sRGB-encoded values to linear ones and back."""

from __future__ import annotations

import numpy as np


def as_float(a: np.ndarray) -> np.ndarray:
    """``a`` as a floating array (integers become float64, float types are kept)."""
    a = np.asarray(a)
    return a if np.issubdtype(a.dtype, np.floating) else a.astype(np.float64)


def srgb_to_linear(a: np.ndarray) -> np.ndarray:
    """Decode sRGB values in [0, 1] to linear values (IEC 61966-2-1).

    Parameters
    ----------
    a
        sRGB-encoded values, any shape.

    Returns
    -------
    ndarray
        Linear values, same shape; float dtype of ``a`` kept (integers give float64).
    """
    a = as_float(a)
    curve = ((np.maximum(a, 0.04045) + 0.055) / 1.055) ** 2.4
    return np.where(a <= 0.04045, a / 12.92, curve).astype(a.dtype, copy=False)


def linear_to_srgb(a: np.ndarray) -> np.ndarray:
    """Encode linear values in [0, 1] as sRGB values (IEC 61966-2-1).

    Parameters
    ----------
    a
        Linear values, any shape.

    Returns
    -------
    ndarray
        sRGB-encoded values, same shape; float dtype of ``a`` kept (integers give float64).
    """
    a = as_float(a)
    curve = 1.055 * np.maximum(a, 0.0031308) ** (1.0 / 2.4) - 0.055
    return np.where(a <= 0.0031308, a * 12.92, curve).astype(a.dtype, copy=False)
