"""A stand-in for :func:`hwdisplay.plots._save` where a test's figures are incidental: the figure is built as
before, and written as a 1-pixel PNG instead of being drawn (a small run's figures are most of its CPU time).

The suite runs with it (``tests/conftest.py``: 216 figures drawn in a full run took 70 of its ~450 CPU-s); a test
marked ``drawn`` draws its figures. Each figure, on each path that writes one, is drawn by at least one marked
test: ``tests/test_plots.py`` (every plot), a light-field synth (density, convergence), a 2D slice (epipolar
density), an exact fit (infinite PSNR), an animation (perceived timeline), a multilayer and a pixel-sharing synth,
``play --observe`` (view PSNR), ``demo`` (its convergence figure).
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from hwdisplay.io.images import write_png

if TYPE_CHECKING:
    from matplotlib.figure import Figure


def not_drawn(fig: Figure, path: str | Path | None) -> Figure:
    """Write a 1-pixel PNG at ``path`` (if any) and return ``fig`` undrawn, as ``plots._save`` returns it."""
    if path is not None:
        write_png(path, np.zeros((1, 1, 3)), bits=8)
    return fig
