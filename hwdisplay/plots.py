"""Figures a person would rather look at than read: convergence curves and sample-density maps."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402


def convergence_plot(path: str | Path, runs: Sequence[tuple[str, list[dict]]], rays_total: int,
                     title: str = "") -> None:
    """PSNR against the fraction of rays rendered and against wall time (the paper's Fig. 4).

    Parameters
    ----------
    path
        PNG file to write.
    runs
        ``(label, history)`` pairs; a history is a list of ``result.json`` history entries.
    rays_total
        Rays in the target lattice (for the percentage axis).
    title
        Figure title.
    """
    fig, (ax_rays, ax_time) = plt.subplots(1, 2, figsize=(10, 4), constrained_layout=True)
    for label, history in runs:
        rays = [100.0 * h["rays_rendered"] / rays_total for h in history]
        seconds = [h["elapsed_s"] for h in history]
        for key, style in (("psnr_db", "-"), ("psnr_estimate_db", ":")):
            values = [np.nan if h.get(key) is None else h[key] for h in history]
            if np.all(np.isnan(values)):
                continue
            name = f"{label} ({'full target' if key == 'psnr_db' else 'validation estimate'})"
            ax_rays.plot(rays, values, style, marker=".", label=name)
            ax_time.plot(seconds, values, style, marker=".", label=name)
    ax_rays.set_xlabel("rays rendered (% of the light field)")
    ax_time.set_xlabel("wall time (s)")
    for ax in (ax_rays, ax_time):
        ax.set_ylabel("PSNR (dB)")
        ax.grid(alpha=0.3)
    if ax_rays.lines:
        ax_rays.legend(fontsize=7, loc="lower right")
    else:  # neither evaluated nor estimated (no validation rays)
        ax_rays.text(0.5, 0.5, "no PSNR recorded: run with --evaluate or validation rays", ha="center",
                     transform=ax_rays.transAxes)
    if title:
        fig.suptitle(title)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def grid_plot(path: str | Path, values: np.ndarray, xlabel: str, ylabel: str, title: str,
              label: str = "samples", cmap: str = "magma") -> None:
    """A map of one value per cell (sample density, PSNR per view), with a colour bar."""
    fig, ax = plt.subplots(figsize=(7, 7 * values.shape[0] / max(values.shape[1], 1) + 1.2),
                           constrained_layout=True)
    image = ax.imshow(values, cmap=cmap, interpolation="nearest", aspect="auto")
    fig.colorbar(image, ax=ax, label=label)
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def perceived_timeline_plot(path: str | Path, subframe_psnr: list[float], rank: int, title: str) -> None:
    """Perceived PSNR at every subframe time of an animation, with the frame boundaries marked."""
    fig, ax = plt.subplots(figsize=(8, 3.6), constrained_layout=True)
    times = np.arange(len(subframe_psnr))
    ax.plot(times, subframe_psnr, marker=".", color="tab:blue")
    for boundary in range(rank, len(subframe_psnr), rank):
        ax.axvline(boundary - 0.5, color="0.8", linewidth=0.8, zorder=0)
    ax.set_xlabel(f"subframe time ({rank} subframes per frame; grey: frame boundaries)")
    ax.set_ylabel("perceived PSNR (dB)")
    ax.set_title(title)
    ax.grid(alpha=0.3)
    fig.savefig(path, dpi=110)
    plt.close(fig)
