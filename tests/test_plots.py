"""The figures answer their questions: checked through matplotlib's objects (legend entries, colour bar
labels, cell texts, aspect, the data of lines and bands), not by pixels; each file is written as a PNG."""

from __future__ import annotations

import numpy as np
import pytest
from matplotlib.collections import PolyCollection
from matplotlib.colors import LogNorm

from hwdisplay.plots import DENSITY_LABEL, convergence_plot, density_plot, perceived_timeline_plot, view_psnr_plot

pytestmark = pytest.mark.drawn  # every figure drawn (the suite writes them undrawn: tests/undrawn.py)

PNG = b"\x89PNG\r\n\x1a\n"


def legend(ax) -> list[str]:
    return [text.get_text() for text in ax.get_legend().get_texts()]


def colorbar_label(fig) -> str:
    """The label of the figure's colour bar (its own axes, the last one)."""
    return fig.axes[-1].get_ylabel()


def test_convergence_has_the_standard_error_band_and_the_reference_lines(tmp_path):
    runs = [(100, None, 20.0, 1.0), (200, None, 24.0, 0.5), (400, 28.0, 27.0, 0.25)]  # rays, exact, estimate, SE
    history = [{"rays_rendered": r, "elapsed_s": 0.1 * n, "psnr_db": p, "psnr_estimate_db": e,
                "psnr_estimate_se_db": s} for n, (r, p, e, s) in enumerate(runs)]
    fig = convergence_plot(tmp_path / "c.png", [("adaptive", history)], 1000, "t",
                           {"target": 30.0, "full": 31.5, "uniform": None})
    assert (tmp_path / "c.png").read_bytes().startswith(PNG)
    ax_rays, ax_time = fig.axes
    assert legend(ax_rays) == ["adaptive (full target)", "adaptive (validation estimate)",
                               "adaptive (estimate ± 1 standard error)", "target: 30.00 dB", "full: 31.50 dB"]
    band = next(c for c in ax_rays.collections if isinstance(c, PolyCollection))
    vertices = band.get_paths()[0].vertices
    assert vertices[:, 1].min() == pytest.approx(19.0) and vertices[:, 1].max() == pytest.approx(27.25)
    assert vertices[:, 0].min() == pytest.approx(10.0) and vertices[:, 0].max() == pytest.approx(40.0)  # % rendered
    references = [line.get_ydata()[0] for line in ax_time.lines if line.get_label().endswith(" dB")]
    assert references == [30.0, 31.5]


def test_convergence_without_any_psnr_says_so(tmp_path):
    history = [{"rays_rendered": 10, "elapsed_s": 0.1, "psnr_db": None, "psnr_estimate_db": None}]
    fig = convergence_plot(tmp_path / "c.png", [("full", history)], 100)  # drawn: no unmarked test draws it
    assert (tmp_path / "c.png").read_bytes().startswith(PNG)
    assert [t.get_text() for t in fig.axes[0].texts] == ["no PSNR recorded: run with evaluate or validation_rays"]


def test_density_counts_on_a_log_scale_over_the_grey_target(tmp_path):
    counts = np.array([[0, 1, 10], [100, 5, 0]])
    target = np.linspace(0, 1, 6).reshape(2, 3)
    fig = density_plot(tmp_path / "d.png", counts, target, "x (pixel)", "y (pixel)", "samples")
    assert (tmp_path / "d.png").read_bytes().startswith(PNG)
    ax = fig.axes[0]
    background, samples = ax.images
    assert background.get_cmap().name == "gray" and np.array_equal(background.get_array(), target)
    assert isinstance(samples.norm, LogNorm) and (samples.norm.vmin, samples.norm.vmax) == (1, 100)
    assert samples.get_alpha() < 1 and samples.get_array().mask.tolist() == (counts == 0).tolist()
    assert colorbar_label(fig) == DENSITY_LABEL == "samples per pixel (log)"
    assert "every ray" not in ax.get_title()


def test_density_of_full_says_every_ray_was_used(tmp_path):
    fig = density_plot(tmp_path / "d.png", np.full((2, 3), 9), np.zeros((2, 3)), "x", "y", "samples", every_ray=True)
    assert "every ray was used (9 per pixel)" in fig.axes[0].get_title()
    assert fig.axes[0].images[1].norm.vmin == 9 and colorbar_label(fig) == DENSITY_LABEL


def test_view_psnr_has_square_cells_with_their_values(tmp_path):
    psnr = np.array([[30.04, 31.26, np.nan, 29.0], [28.5, 27.25, 26.0, 25.96], [20.0, 21.0, 22.0, 23.0]])
    fig = view_psnr_plot(tmp_path / "v.png", psnr, "perceived PSNR per view")
    assert (tmp_path / "v.png").read_bytes().startswith(PNG)
    ax = fig.axes[0]
    assert ax.get_aspect() == 1.0
    cells = {tuple(np.round(t.get_position()).astype(int)): t.get_text() for t in ax.texts}
    assert len(ax.texts) == 12 and cells[(0, 0)] == "30.0" and cells[(1, 0)] == "31.3" and cells[(2, 0)] == "-"
    assert cells[(3, 1)] == "26.0" and cells[(0, 2)] == "20.0"
    assert colorbar_label(fig) == "PSNR (dB)"


def test_perceived_timeline_in_milliseconds_with_still_and_target(tmp_path):
    subframes = [20.0, 21.0, 22.0, 18.0, 23.0, 24.0]
    fig = perceived_timeline_plot(tmp_path / "p.png", subframes, 3, "t", 180.0, [23.5, 24.5], 25.0)
    assert (tmp_path / "p.png").read_bytes().startswith(PNG)
    ax = fig.axes[0]
    assert legend(ax) == ["perceived, at each subframe time", "still: the frame's subframe average",
                          "target: 25.00 dB"]
    perceived = ax.lines[0]
    assert np.allclose(perceived.get_xdata(), np.arange(6) * 1000 / 180) and list(perceived.get_ydata()) == subframes
    assert ax.get_xlabel().startswith("time (ms;")
    still = next(c for c in ax.collections if c.get_label().startswith("still"))
    segments = still.get_segments()
    assert [s[0][1] for s in segments] == [23.5, 24.5]
    assert np.allclose([s[:, 0] for s in segments], [[-2.7778, 13.8889], [13.8889, 30.5556]], atol=1e-3)
