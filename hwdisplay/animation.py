"""Light-field animations on any display with a temporal model: frame by frame, independent or filtered.

A display *has a temporal model* (:class:`TemporalModel`) when it shows M time-multiplexed subframes per
frame (``rank``), gives the radiance of each (``subframes``) and can be solved for what the eye sees at T
times instead of the subframes' mean (``set_temporal``: weights ``W``, the carry ``C`` of earlier frames and
row weights ``r`` of Eq. 10). The dual-layer display has one. A display that also keeps layers ``front`` and
``back`` and a proximal prior on them (:class:`LayerPrior`) is warm-started from the previous frame.

``independent`` solves every frame as a still (Eq. 8): the eye is assumed to average exactly the M
subframes of one frame. ``filtered`` is the backward-only smoothing of Sec. 5.3 (Eq. 10, the filter of
:mod:`hwdisplay.temporal`): frame n is solved after frame n−1; the contribution of earlier frames'
subframes to what the eye sees at each of frame n's subframe times is subtracted from the target there,
and the differences are solved with the adaptive framework. The frames run on the one synthesis loop
under :mod:`hwdisplay.frame_sequence`'s strategies; :class:`LightFieldCoupling` is how light-field frames
are tied. Every frame after the first is warm-started from the previous frame's layers, held near them
where few new rays fall (a proximal prior). Where nothing moved (the frame's probe rays equal the previous
frame's), the temporal model is skipped.

Both are scored the same way (:func:`perceived_metrics`): the perceived image ``P(s)`` at every subframe
time under the filter, against the target of the frame being shown.
"""

from __future__ import annotations

import warnings
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import Protocol, runtime_checkable

import numpy as np

from hwdisplay.content import frames_identical
from hwdisplay.displays.base import DisplayModel
from hwdisplay.errors import InputError
from hwdisplay.frame_sequence import FrameRecord, FrameScene, check_strategy, solve_frames
from hwdisplay.metrics import psnr_from_mse
from hwdisplay.sampling import UniformSampler
from hwdisplay.scenes.base import Scene
from hwdisplay.synthesis import SynthesisOptions
from hwdisplay.temporal import TemporalFilter

__all__ = ["Animation", "FrameRecord", "FrameScene", "LayerPrior", "LightFieldCoupling", "TemporalModel",
           "animate", "perceived_metrics"]

TEMPORAL = ("filtered", "independent")
#: Rays (per frame) compared to decide whether anything moved, and rays the perceived metrics use at most.
PROBE_RAYS = 1024
METRIC_RAYS = 1 << 17


@runtime_checkable
class TemporalModel(Protocol):
    """A display with a temporal model (Sec. 5.3): what :func:`animate` needs of it."""

    #: M, the subframes shown per frame.
    rank: int

    def subframes(self, index: np.ndarray) -> np.ndarray:
        """Radiance of rays in each subframe, ``(n, M, channels)``."""
        ...

    def set_temporal(self, weights: np.ndarray, carry: Callable[[np.ndarray], np.ndarray],
                     row_weights: np.ndarray | None = None) -> None:
        """Solve for ``P_i = C_i + Σ_m W_im I(m)`` at T times, each counted with ``r_i`` (Eq. 10)."""
        ...


@runtime_checkable
class LayerPrior(Protocol):
    """A display that starts from earlier layers and is held near them (a warm start with a proximal prior)."""

    front: np.ndarray
    back: np.ndarray

    def set_prior(self, front: np.ndarray, back: np.ndarray, strength: float) -> None:
        """Start from ``(front, back)`` and keep pixels near them, worth ``strength`` rays per layer pixel."""
        ...


@dataclass
class Animation:
    """An animation solved frame by frame."""

    frames: list[FrameRecord]
    temporal: str
    filter: TemporalFilter
    scale: float
    metrics: dict[str, object] = field(default_factory=dict)


def animate(frames: list[Scene], options: SynthesisOptions, temporal: str, filt: TemporalFilter,
            make_display: Callable[[Scene], DisplayModel], still_weight: float = 3.0,
            warm_prior: float = 2.0, progress: bool = False) -> Animation:
    """Solve every frame of an animation (see the module docstring).

    Parameters
    ----------
    frames
        One still scene per frame (same lattice).
    options
        The synthesis loop's options for every frame.
    temporal
        ``filtered`` or ``independent``.
    filt
        The eye's temporal filter (also used by the metrics).
    make_display
        A fresh display for a frame's scene; it must have a temporal model (:class:`TemporalModel`).
    still_weight
        ``filtered``: the weight of the frame's own subframe average against its target, beside the M
        subframe times. Fitting only the subframe times makes the backward-only recursion marginally
        stable (a box filter's compensation flips sign from frame to frame and errors pile up); the still
        term damps it. Measured on ``builtin:moving`` (8 frames, box, before the warm prior): 1 → worst
        transition +0.5 dB over independent but stills -0.4 dB, 3 → +1.1 dB and stills equal.
    warm_prior
        ``κ`` of the proximal prior (:class:`LayerPrior`, e.g.
        :meth:`~hwdisplay.displays.dual_layer.DualLayerDisplay.set_prior`) for frames after the
        first: how many rays a layer pixel must be seen through before the warm start gives way. Without
        it the first update of a warm-started frame fits the few new rays per pixel and drops the estimate
        from the previous frame's 25 dB to 21 dB. Measured on ``builtin:moving`` (8 frames, box,
        independent): κ = 0 → rays per frame 20, 16, 11, 14, 11, 13, 17, 26 %; κ = 2 → 20, 10, 7, 11, 8,
        11, 11, 10 % and +0.6 dB over all subframe times; κ = 8 or more holds too hard (more rays again).
    """
    check_strategy(temporal, LightFieldCoupling.strategies)
    if not frames:
        raise InputError("the animation has no frames")
    for name, value in (("still_weight", still_weight), ("warm_prior", warm_prior)):
        if not (np.isfinite(value) and value >= 0):
            raise InputError(f"{name} must be finite and >= 0, got {value}", field=name)
    # the chains by default: they follow a warm start's residual to what moved; measured on builtin:moving
    # (5 frames, box, target 25 dB, 2000 rays per iteration) the stratified sampler rendered 18 % of the first
    # frame's rays, then 16, 8, 13 and 16 %; the chains 20 %, then 10, 7, 11 and 9 %
    options = replace(options, sampler=options.sampler or "metropolis")
    coupling = LightFieldCoupling(frames[0], filt, still_weight, warm_prior, options.seed)
    still = frames_identical(frames, options.seed)
    if still:
        warnings.warn(f"the {len(frames)} frames of the sequence are identical: frame 0 is solved once and shown "
                      "in every frame (a still is hwdisplay synth's)", stacklevel=2)
    records = solve_frames(frames[:1] if still else frames, lambda frame: _temporal_display(make_display(frame)),
                           temporal, coupling, lambda n: options, progress)
    # the same target in every frame: the same solution
    records += [FrameRecord(n, records[0].result, records[0].display, frames[n], False) for n in
                range(len(records), len(frames))]
    animation = Animation(records, temporal, filt, records[0].result.scale)
    animation.metrics = perceived_metrics(animation, seed=options.seed)
    return animation


def _temporal_display(display: DisplayModel) -> DisplayModel:
    """``display``, refused unless it has a temporal model."""
    if not isinstance(display, TemporalModel):
        raise InputError(f"the {display.name} display has no temporal model (subframes per frame, their radiance "
                         "and a solve for what the eye sees at each subframe time): animations need one, e.g. "
                         "dual-layer")
    return display


class LightFieldCoupling:
    """How light-field frames are tied (:class:`~hwdisplay.frame_sequence.Coupling`): every frame after the
    first warm-started from the previous frame's layers (:class:`LayerPrior`), and under ``filtered``, where
    anything moved, solved for what the eye sees at each of its subframe times (Eq. 10).

    Parameters
    ----------
    first
        The first frame (the probe rays that tell whether anything moved are drawn on its lattice).
    filt, still_weight, warm_prior, seed
        As :func:`animate` takes them.
    """

    strategies = TEMPORAL

    def __init__(self, first: Scene, filt: TemporalFilter, still_weight: float, warm_prior: float,
                 seed: int) -> None:
        self.filt, self.still_weight, self.warm_prior = filt, still_weight, warm_prior
        self.probe = UniformSampler(first.lattice, 1, first.cache.contains, seed=seed + 2).draw(
            min(PROBE_RAYS, first.lattice.size))

    def follow(self, display: DisplayModel, frame: FrameScene, records: list[FrameRecord], tie: bool) -> bool:
        """The animation's target scale, the warm start, and (``tie``, where the probe rays changed) the
        temporal model of Eq. 10 with what earlier frames carry (:func:`_carry`)."""
        first, previous = records[0], records[-1]
        frame.peak_override = first.display.reach / first.result.scale
        if isinstance(display, LayerPrior) and isinstance(previous.display, LayerPrior):
            display.set_prior(previous.display.front, previous.display.back, self.warm_prior)
        moved = not np.array_equal(frame.render(self.probe), previous.scene.render(self.probe))
        if not (tie and moved):
            return False
        rank = display.rank
        weights = np.vstack([self.filt.own_matrix(rank), np.full((1, rank), 1.0 / rank)])
        display.set_temporal(weights, _carry(records, self.filt, rank), np.r_[np.ones(rank), self.still_weight])
        return True

    def joint(self, records: list[FrameRecord]) -> None:
        """Light fields offer no ``smoothed`` strategy."""
        raise InputError("light-field animations are solved independent or filtered, not smoothed")


def _carry(records: list[FrameRecord], filt: TemporalFilter, rank: int) -> Callable[[np.ndarray], np.ndarray]:
    """``C``: what earlier frames' subframes add to ``P`` at each subframe time of this frame (Eq. 10 with
    the previous frames' contribution subtracted, Sec. 5.3), ``(n, M + 1, c)``: the M subframe times (before
    the first frame, frame 0 cycling) and the still row, the frame's own average, to which nothing is
    carried. A filter that reaches no earlier frame (``box:1``, an ``exp`` shorter than a subframe) carries
    nothing: ``C = 0``."""
    back = filt.frames_reached(rank)
    n = len(records)
    # frame n - b for b = 1 … back; before the first frame, frame 0: sum the weights of repeated frames
    source = np.maximum(n - np.arange(1, back + 1), 0)
    shown = np.unique(source)
    weights = np.zeros((rank, shown.size, rank))  # (time i, earlier frame shown, subframe m')
    np.add.at(weights, (slice(None), np.searchsorted(shown, source)), filt.carry_matrix(rank, back))
    displays = [records[k].display for k in shown]
    channels = records[-1].display.lattice.channels

    def carry(index: np.ndarray) -> np.ndarray:
        if not displays:
            out = np.zeros((np.size(index), rank, channels), dtype=np.float64)
        else:
            images = np.stack([d.subframes(index) for d in displays], axis=1)  # (rays, b, m', c)
            out = np.einsum("nbmc,ibm->nic", images.astype(np.float64), weights)
        return np.concatenate([out, np.zeros_like(out[:, :1])], axis=1)  # the still row

    return carry


def perceived_metrics(animation: Animation, seed: int = 0) -> dict[str, object]:
    """Perceived PSNR at every subframe time under the filter, per frame and at every frame transition.

    ``P(s)`` (:meth:`TemporalFilter.perceived`) is compared with the target of the frame shown at ``s``
    on the same rays of every frame (all of them, or :data:`METRIC_RAYS` uniform ones). ``per_frame_psnr_db``
    pools the M subframe times of a frame; ``transition_psnr_db`` is the first subframe time of frames
    1…, where the eye mixes the two frames most; ``still_frame_psnr_db`` is each frame's own subframe
    average against its target (the stop-motion view that ``independent`` optimises).
    """
    records = animation.frames
    lattice = records[0].scene.lattice
    rank = records[0].display.rank
    nothing = lambda index: np.zeros(np.shape(index), dtype=bool)  # noqa: E731
    rays = UniformSampler(lattice, 1, nothing, seed=seed + 3).draw(min(METRIC_RAYS, lattice.size))
    images = np.concatenate([r.display.subframes(rays).transpose(1, 0, 2) for r in records])  # (S, rays, C)
    perceived = animation.filter.perceived(images.astype(np.float64), rank)
    targets = np.stack([r.scene.reference(rays) * animation.scale for r in records]).astype(np.float64)
    error = np.mean((perceived - np.repeat(targets, rank, axis=0)) ** 2, axis=(1, 2))  # per subframe time
    per_frame = [psnr_from_mse(float(e)) for e in error.reshape(len(records), rank).mean(axis=1)]
    stills = images.reshape(len(records), rank, *images.shape[1:]).mean(axis=1)  # each frame's own average
    still = [psnr_from_mse(float(np.mean((stills[n] - targets[n]) ** 2))) for n in range(len(records))]
    subframe = [psnr_from_mse(float(e)) for e in error]
    transitions = [subframe[n * rank] for n in range(1, len(records))]
    return {
        "subframe_psnr_db": subframe,
        "per_frame_psnr_db": per_frame,
        "still_frame_psnr_db": still,
        "transition_psnr_db": transitions,
        "worst_transition_psnr_db": min(transitions) if transitions else None,
        "worst_subframe_psnr_db": min(subframe),
        "mean_frame_psnr_db": psnr_from_mse(float(error.mean())),
        "rays_rendered_fraction": [r.rays_rendered_fraction for r in records],
        "temporal_model": [r.temporal_model for r in records],
        "metric_rays": int(rays.size),
    }
