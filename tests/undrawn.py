"""A stand-in for :func:`hwdisplay.plots._save` where a test's figures are incidental: the figure is built as
before, and written as a 1-pixel PNG instead of being drawn (a small run's figures are most of its CPU time)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

from hwdisplay.io.images import write_png


def not_drawn(fig: Figure, path: str | Path | None) -> Figure:
    """Write a 1-pixel PNG at ``path`` (if any) and return ``fig`` undrawn, as ``plots._save`` returns it."""
    if path is not None:
        write_png(path, np.zeros((1, 1, 3)), bits=8)
    return fig
