"""Image-quality metrics on rays."""

from __future__ import annotations

from collections.abc import Callable, Iterable

import numpy as np


def mse(estimate: np.ndarray, target: np.ndarray) -> float:
    """Mean squared error over rays and channels, in float64."""
    diff = np.asarray(estimate, dtype=np.float64) - np.asarray(target, dtype=np.float64)
    return float(np.mean(diff * diff)) if diff.size else 0.0


def psnr_from_mse(error: float, peak: float = 1.0) -> float:
    """PSNR in dB, ``10 log10(peak² / MSE)``; ``inf`` for a perfect match."""
    return float("inf") if error <= 0 else float(10.0 * np.log10(peak * peak / error))


def psnr_standard_error(errors: np.ndarray) -> float:
    """Standard error in dB of a PSNR estimated from the squared errors of ``n`` random rays, ``(n, …)``:
    by the delta method, ``10 / ln 10 · se(MSE) / MSE`` with ``se(MSE) = std / √n`` of the per-ray means.
    NaN for fewer than two rays or a zero MSE."""
    if len(errors) < 2:
        return float("nan")
    per_ray = np.asarray(errors, dtype=np.float64).reshape(len(errors), -1).mean(axis=1)
    if not per_ray.mean() > 0:
        return float("nan")
    return float(10.0 / np.log(10.0) * per_ray.std(ddof=1) / np.sqrt(per_ray.size) / per_ray.mean())


def psnr(estimate: np.ndarray, target: np.ndarray, peak: float = 1.0) -> float:
    """PSNR in dB of ``estimate`` against ``target`` (same shape)."""
    return psnr_from_mse(mse(estimate, target), peak)


def squared_difference(estimate: np.ndarray, target: np.ndarray) -> np.ndarray:
    """``(estimate - target)²`` elementwise, in float64."""
    diff = np.asarray(estimate, dtype=np.float64) - target
    return diff * diff


def chunked_psnr(chunks: Iterable[np.ndarray], estimate: Callable[[np.ndarray], np.ndarray],
                 target: Callable[[np.ndarray], np.ndarray], peak: float = 1.0,
                 error: Callable[[np.ndarray, np.ndarray], np.ndarray] = squared_difference) -> float:
    """PSNR over all rays given in chunks, never holding more than one chunk (for huge lattices).

    ``error(estimate, target)`` gives the squared error per element (linear by default).
    """
    total, count = 0.0, 0
    for index in chunks:
        e = error(estimate(index), target(index))
        total += float(np.sum(e))
        count += e.size
    return psnr_from_mse(total / max(count, 1), peak)
