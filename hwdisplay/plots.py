"""Figures that answer what a person asks of a run.

- :func:`convergence_plot`: how fast did it get how good, and how sure is the estimate? PSNR against rays
  rendered and against time (the paper's Fig. 4), the validation estimate with its standard-error band,
  and reference lines (the target PSNR, the full and uniform runs' PSNR where known).
- :func:`density_plot`: did the samples follow the depth edges? Samples per pixel on a log colour scale,
  over the target view dimmed to grey.
- :func:`view_psnr_plot`: which views are worse? One square cell per view, its PSNR printed in it.
- :func:`perceived_timeline_plot`: what does the eye see over time? Perceived PSNR at every subframe time
  in milliseconds, beside each frame's still PSNR and the target PSNR.

Every function builds a :class:`matplotlib.figure.Figure` (not through pyplot, so nothing is kept alive
after it is dropped), writes it to ``path`` when one is given, and returns it.
"""

from __future__ import annotations

import functools
import threading
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from matplotlib.figure import Figure

#: Colour bar label of :func:`density_plot`.
DENSITY_LABEL = "samples per pixel (log)"
#: The most views whose PSNR :func:`view_psnr_plot` prints in their cells (beyond, the text would not fit).
MAX_CELL_TEXTS = 32 * 32
_DPI = 110
#: Agg renderers kept between figures, by (width px, height px, dpi); :func:`_save` draws on them one at a time.
_RENDERERS: dict[tuple[int, int, float], object] = {}
_MAX_RENDERERS = 8
_DRAWING = threading.Lock()


def _figure(figsize: tuple[float, float]) -> Figure:
    """An empty figure with the constrained layout. matplotlib is imported here, with the first figure, not
    with this module: a process that reads or writes results without drawing does not pay for its import."""
    from matplotlib.figure import Figure

    return Figure(figsize=figsize, layout="constrained")


@functools.cache
def _canvas_class() -> type:
    """The Agg canvas that :func:`_save` draws on (made on first use, as matplotlib is imported then)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg, RendererAgg

    class SharedRendererCanvas(FigureCanvasAgg):
        """An Agg canvas whose renderer is the one earlier figures of its pixel size and dpi drew on (each draw
        clears it first), so matplotlib's text metrics, cached per renderer, are measured once a process."""

        def get_renderer(self) -> RendererAgg:
            width, height = self.get_width_height(physical=True)
            key = (width, height, self.figure.dpi)
            if key not in _RENDERERS:
                if len(_RENDERERS) >= _MAX_RENDERERS:
                    _RENDERERS.clear()
                _RENDERERS[key] = RendererAgg(width, height, self.figure.dpi)
            self.renderer = _RENDERERS[key]
            return self.renderer

    return SharedRendererCanvas


def _save(fig: Figure, path: str | Path | None) -> Figure:
    """Draw ``fig`` once, at :data:`_DPI`, into the PNG file ``path`` (if any) and return it.

    The same pixels as ``fig.savefig(path, dpi=_DPI)`` for about a quarter less CPU: ``savefig`` draws a figure
    with a layout engine twice (the first draw, to a null renderer, runs the constrained layout) and measures
    every text again on a new renderer; here the figure is drawn once (the layout run inside that draw) on a
    renderer kept between figures. Figures are drawn one at a time; the figure is left on a plain canvas, as
    ``savefig`` leaves it.
    """
    if path is not None:
        from matplotlib.backend_bases import FigureCanvasBase

        dpi = fig.dpi
        with _DRAWING:
            fig.set_dpi(_DPI)
            try:
                _canvas_class()(fig).print_png(path)
            finally:
                fig.set_dpi(dpi)
                FigureCanvasBase(fig)
    return fig


def _values(history: Sequence[Mapping], key: str) -> np.ndarray:
    """``history[i][key]`` as floats, NaN where absent or ``None`` (JSON's NaN)."""
    return np.array([np.nan if h.get(key) is None else h[key] for h in history], dtype=float)


def convergence_plot(path: str | Path | None, runs: Sequence[tuple[str, Sequence[Mapping]]], rays_total: int,
                     title: str = "", references: Mapping[str, float | None] | None = None) -> Figure:
    """PSNR against the fraction of rays rendered and against wall time (the paper's Fig. 4).

    Parameters
    ----------
    path
        PNG file to write, or ``None``.
    runs
        ``(label, history)`` pairs; a history is a list of ``result.json`` history entries. The PSNR against
        the full target (``psnr_db``) is a solid line; the validation estimate (``psnr_estimate_db``) a dotted
        one, in a band of ± its standard error (``psnr_estimate_se_db``).
    rays_total
        Rays in the target lattice (for the percentage axis).
    title
        Figure title.
    references
        Horizontal reference lines, label → PSNR (dB), e.g. ``{"target": 30.0, "full": 31.2}``; ``None`` or
        non-finite values are left out.

    Returns
    -------
    Figure
        Two axes (rays, time); the legend is on the first.
    """
    fig = _figure(figsize=(10, 4))
    ax_rays, ax_time = fig.subplots(1, 2)
    for n, (label, history) in enumerate(runs):
        colour = f"C{n}"
        rays = np.array([100.0 * h["rays_rendered"] / rays_total for h in history])
        seconds = np.array([h["elapsed_s"] for h in history])
        exact, estimate, se = (_values(history, key) for key in ("psnr_db", "psnr_estimate_db", "psnr_estimate_se_db"))
        for ax, x in ((ax_rays, rays), (ax_time, seconds)):
            if not np.all(np.isnan(exact)):
                ax.plot(x[~np.isnan(exact)], exact[~np.isnan(exact)], "-", marker=".", color=colour,
                        label=f"{label} (full target)")
            if not np.all(np.isnan(estimate)):
                ax.plot(x, estimate, ":", marker=".", color=colour, label=f"{label} (validation estimate)")
            if not np.all(np.isnan(se)):
                ax.fill_between(x, estimate - se, estimate + se, color=colour, alpha=0.2, linewidth=0,
                                label=f"{label} (estimate ± 1 standard error)")
    for n, (label, value) in enumerate((references or {}).items()):
        if value is None or not np.isfinite(value):
            continue
        for ax in (ax_rays, ax_time):
            ax.axhline(value, color="0.35", linestyle=("--", "-.", (0, (1, 3)))[n % 3], linewidth=1,
                       label=f"{label}: {value:.2f} dB")
    ax_rays.set_xlabel("rays rendered (% of the light field)")
    ax_time.set_xlabel("wall time (s)")
    for ax in (ax_rays, ax_time):
        ax.set_ylabel("PSNR (dB)")
        ax.grid(alpha=0.3)
    if ax_rays.lines:
        ax_rays.legend(fontsize=7, loc="lower right")
    else:  # neither evaluated nor estimated (no validation rays)
        ax_rays.text(0.5, 0.5, "no PSNR recorded: run with evaluate or validation_rays", ha="center",
                     transform=ax_rays.transAxes)
    if title:
        fig.suptitle(title)
    return _save(fig, path)


def density_plot(path: str | Path | None, counts: np.ndarray, background: np.ndarray, xlabel: str, ylabel: str,
                 title: str, every_ray: bool = False) -> Figure:
    """Samples per cell on a log colour scale, over a dimmed grey image of the target.

    Parameters
    ----------
    path
        PNG file to write, or ``None``.
    counts
        ``(rows, columns)`` sample counts; cells with none are left clear (the target shows through).
    background
        ``(rows, columns)`` grey image of the target in [0, 1] (display-encoded), drawn dimmed beneath, so
        that its depth edges can be told from where the samples fell.
    xlabel, ylabel, title
        Axis labels and title.
    every_ray
        The solver used every ray (method ``full``): said in the title, since the map is then one colour.

    Returns
    -------
    Figure
        One image axes with the background and the counts, and a colour bar labelled :data:`DENSITY_LABEL`.
    """
    from matplotlib.colors import LogNorm

    counts = np.asarray(counts)
    fig = _figure(figsize=(7, 7 * counts.shape[0] / max(counts.shape[1], 1) + 1.2))
    ax = fig.subplots()
    ax.imshow(background, cmap="gray", vmin=0.0, vmax=1.0, interpolation="nearest", aspect="auto")
    ax.set_facecolor("black")
    low = float(counts[counts > 0].min()) if np.any(counts > 0) else 1.0
    high = float(counts.max(initial=0))
    if high <= low:  # one count everywhere (full) or none: a decade of colour scale to show it on
        high = 10.0 * low
    image = ax.imshow(np.ma.masked_equal(counts, 0), cmap="magma", norm=LogNorm(vmin=low, vmax=high),
                      interpolation="nearest", aspect="auto", alpha=0.6)
    fig.colorbar(image, ax=ax, label=DENSITY_LABEL)
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    if every_ray:
        title = f"{title}: every ray was used ({int(counts.max())} per pixel)"
    ax.set_title(title + "\nover the target (grey)", fontsize=10)
    return _save(fig, path)


def view_psnr_plot(path: str | Path | None, psnr: np.ndarray, title: str) -> Figure:
    """PSNR per view: one square cell per view (view x across, view y down), its value printed in it (up to
    :data:`MAX_CELL_TEXTS` views), and a colour bar.

    Returns
    -------
    Figure
        One image axes with equal aspect, the cell texts in ``ax.texts``, and the colour bar "PSNR (dB)".
    """
    psnr = np.asarray(psnr, dtype=float)
    rows, cols = psnr.shape
    side = min(9.0, max(4.0, 0.6 * max(rows, cols)))
    fig = _figure(figsize=(side + 1.5, side * rows / cols + 1.0))
    ax = fig.subplots()
    image = ax.imshow(psnr, cmap="viridis", interpolation="nearest", aspect="equal")
    fig.colorbar(image, ax=ax, label="PSNR (dB)", shrink=0.8)
    if psnr.size <= MAX_CELL_TEXTS:
        middle = np.nanmean([np.nanmin(psnr), np.nanmax(psnr)])
        size = max(4.0, min(9.0, 90.0 / max(rows, cols)))
        for (y, x), value in np.ndenumerate(psnr):  # one text per view: a figure, not a hot path
            ax.text(x, y, "-" if np.isnan(value) else f"{value:.1f}", ha="center", va="center", fontsize=size,
                    color="black" if value > middle else "white")
    else:
        title += f"\n({psnr.size} views: values not printed, more than {MAX_CELL_TEXTS})"
    ax.set_xticks(range(cols))
    ax.set_yticks(range(rows))
    ax.tick_params(labelsize=max(4.0, min(9.0, 120.0 / max(rows, cols))))
    ax.set_xlabel("view x")
    ax.set_ylabel("view y")
    ax.set_title(title, fontsize=10)
    return _save(fig, path)


def perceived_timeline_plot(path: str | Path | None, subframe_psnr: Sequence[float], rank: int, title: str,
                            subframe_hz: float, still_psnr: Sequence[float] | None = None,
                            target_psnr: float | None = None) -> Figure:
    """Perceived PSNR at every subframe time of an animation (milliseconds), with the frame boundaries, each
    frame's still PSNR (its own subframe average against its target) and the target PSNR marked.

    Parameters
    ----------
    path
        PNG file to write, or ``None``.
    subframe_psnr
        Perceived PSNR (dB) at each subframe time.
    rank
        Subframes per frame M.
    title
        Axes title.
    subframe_hz
        Subframe rate: subframe ``s`` is shown at ``1000 s / subframe_hz`` ms.
    still_psnr
        Per frame, the still PSNR (dB), drawn over the frame's span; ``None``: left out.
    target_psnr
        ``--target-psnr`` of the solves, a horizontal line; ``None``: left out.

    Returns
    -------
    Figure
        One axes, with a legend.
    """
    fig = _figure(figsize=(8, 3.6))
    ax = fig.subplots()
    period = 1000.0 / subframe_hz
    times = np.arange(len(subframe_psnr)) * period
    ax.plot(times, subframe_psnr, marker=".", color="tab:blue", label="perceived, at each subframe time")
    for boundary in range(rank, len(subframe_psnr), rank):
        ax.axvline((boundary - 0.5) * period, color="0.8", linewidth=0.8, zorder=0)
    if still_psnr is not None:
        starts = (np.arange(len(still_psnr)) * rank - 0.5) * period
        values = np.array([np.nan if v is None else v for v in still_psnr], dtype=float)
        values[~np.isfinite(values)] = np.nan  # an exact fit (inf) has no place on the axis
        ax.hlines(values, starts, starts + rank * period, color="tab:orange", linewidth=2,
                  label="still: the frame's subframe average")
    if target_psnr is not None and np.isfinite(target_psnr):
        ax.axhline(target_psnr, color="0.35", linestyle="--", linewidth=1, label=f"target: {target_psnr:.2f} dB")
    ax.set_xlabel(f"time (ms; {rank} subframes per frame at {subframe_hz:g} Hz; grey: frame boundaries)")
    ax.set_ylabel("PSNR (dB)")
    ax.set_title(title)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, loc="lower right")
    return _save(fig, path)
