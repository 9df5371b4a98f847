"""Frame sequences: an animation solved frame by frame on the one synthesis loop, under a strategy.

Every frame is a still scene (:class:`FrameScene`) solved by :func:`~hwdisplay.synthesis.synthesize` on a
display of its own. The strategies differ in how the frames are tied together:

- ``independent``: every frame is a still (Eq. 8 for a light field; Eq. 12 for HDR); only the display's warm
  start, where it has one, links a frame to the one before.
- ``filtered``: causal, backward-only (Sec. 5.3): frame n is solved after frame n−1 and tied to the frames
  before through the display's temporal model (a light field's: what the eye's filter of Eq. 10 carries over
  from earlier subframes, :mod:`hwdisplay.animation`; HDR's: the previous backlight, :mod:`hwdisplay.hdr`).
- ``smoothed``: non-causal: every frame solved alone first, then all jointly (HDR: the spatio-temporal PSF
  h(x, t) of Eq. 12 over the whole sequence, which is known up front).

What a kind of display brings to a strategy is a :class:`Coupling`: how frame n follows the frames before it
and how all frames are solved jointly.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from typing import Protocol

import numpy as np

from hwdisplay.displays.base import DisplayModel
from hwdisplay.errors import InputError
from hwdisplay.scenes.base import Scene
from hwdisplay.synthesis import SynthesisOptions, SynthesisResult, synthesize

STRATEGIES = ("independent", "filtered", "smoothed")


class FrameScene(Scene):
    """Frame ``frame`` of an animated scene (or a still scene as one frame of a sequence), as a still scene
    with its own render cache and counters, and the animation's common target scale."""

    def __init__(self, scene: Scene, frame: int = 0, name: str | None = None) -> None:
        super().__init__(replace(scene.lattice, frames=1), name or f"{scene.name}#frame={frame}")
        self.base, self.frame = scene, frame
        self.offset = frame * self.lattice.size
        self.peak_override: float | None = None

    def _radiance(self, index: np.ndarray) -> np.ndarray:
        return self.base.reference(index + self.offset)

    def peak(self) -> float | None:
        """The animation's peak (all frames share one target scale)."""
        return self.peak_override if self.peak_override is not None else self.base.peak()

    def depth_range(self) -> tuple[float, float] | None:
        """The animated scene's depth range."""
        return self.base.depth_range()


@dataclass
class FrameRecord:
    """One solved frame: its synthesis run, its display and scene, whether it was solved with the display's
    temporal model (tied to the frames before), and the seconds its solve took."""

    frame: int
    result: SynthesisResult
    display: DisplayModel
    scene: FrameScene
    temporal_model: bool
    solve_s: float = 0.0

    @property
    def rays_rendered_fraction(self) -> float:
        """Rays of this frame rendered (probe, validation and samples), as a fraction of its rays."""
        return self.scene.rays_rendered / self.scene.lattice.size


class Coupling(Protocol):
    """What a kind of display brings to the strategies: the ones it offers and how frames are tied."""

    #: The strategies of :data:`STRATEGIES` this kind of display offers.
    strategies: tuple[str, ...]

    def follow(self, display: DisplayModel, frame: FrameScene, records: list[FrameRecord], tie: bool) -> bool:
        """Before frame ``frame`` (not the first) is solved on ``display``: warm-start it from the frames
        solved so far (``records``) where this kind of display does, and, if ``tie`` (``filtered``), tie it
        to them with its temporal model; whether it was tied."""
        ...

    def joint(self, records: list[FrameRecord]) -> None:
        """``smoothed``: solve every frame's parameters jointly, from each frame's own solution."""
        ...


def check_strategy(strategy: str, offered: tuple[str, ...]) -> None:
    """Refuse a strategy that is not one of those ``offered``."""
    if strategy not in offered:
        raise InputError(f"temporal must be one of {', '.join(offered)}, got {strategy!r}", field="temporal")


def solve_frames(frames: Sequence[FrameScene], make_display: Callable[[FrameScene], DisplayModel], strategy: str,
                 coupling: Coupling, options: Callable[[int], SynthesisOptions],
                 progress: bool = False) -> list[FrameRecord]:
    """Solve ``frames`` in order under ``strategy`` (see the module docstring).

    Parameters
    ----------
    frames
        One still scene per frame (same lattice).
    make_display
        A fresh display for a frame.
    strategy
        One of ``coupling.strategies``.
    coupling
        How this kind of display ties frames together.
    options
        The synthesis loop's options for frame n.
    progress
        Draw a progress bar per frame on standard error.
    """
    check_strategy(strategy, coupling.strategies)
    records: list[FrameRecord] = []
    for n, frame in enumerate(frames):
        display = make_display(frame)
        tied = n > 0 and coupling.follow(display, frame, records, strategy == "filtered")
        tick = time.perf_counter()
        result = synthesize(frame, display, options(n), progress=progress)
        records.append(FrameRecord(n, result, display, frame, tied, time.perf_counter() - tick))
    if strategy == "smoothed" and len(records) > 1:
        coupling.joint(records)
    return records
