"""The suite writes figures undrawn (tests/undrawn.py, tests/conftest.py) except in tests marked ``drawn``."""

import cv2
import pytest

from hwdisplay.plots import convergence_plot

HISTORY = [{"rays_rendered": r, "elapsed_s": 0.1 * r, "psnr_db": 20.0 + r / 100} for r in (100, 200)]


def test_an_unmarked_test_writes_a_one_pixel_png(tmp_path):
    convergence_plot(tmp_path / "c.png", [("adaptive", HISTORY)], 1000)
    assert cv2.imread(str(tmp_path / "c.png")).shape[:2] == (1, 1)


@pytest.mark.drawn
def test_a_marked_test_draws(tmp_path):
    convergence_plot(tmp_path / "c.png", [("adaptive", HISTORY)], 1000)
    assert cv2.imread(str(tmp_path / "c.png")).shape[0] > 100
