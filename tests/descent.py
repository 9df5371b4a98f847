"""Test helper: the sampled objective of a display model along repeated solver updates."""

from __future__ import annotations

import numpy as np


def objective_trace(display, design, target: np.ndarray, steps: int, iterations: int = 1) -> np.ndarray:
    """``display.objective`` before and after each of ``steps`` calls of ``update(design, target,
    iterations)``: ``steps + 1`` values (Algorithm 2, line 8, repeated on one sample set)."""
    values = [display.objective(design, target)]
    for _ in range(steps):
        display.update(design, target, iterations)
        values.append(display.objective(design, target))
    return np.asarray(values)
