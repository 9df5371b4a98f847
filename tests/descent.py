"""Test helper: the sampled objective of a solver along repeated solver runs."""

from __future__ import annotations

import numpy as np


def objective_trace(solver, steps: int, iterations: int = 1) -> np.ndarray:
    """``solver.objective()`` before and after each of ``steps`` calls of ``run(iterations)`` on its sample set:
    ``steps + 1`` values (Algorithm 2, line 8, repeated on one sample set)."""
    values = [solver.objective()]
    for _ in range(steps):
        solver.run(iterations)
        values.append(solver.objective())
    return np.asarray(values)
