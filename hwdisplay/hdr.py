"""HDR runs (Sec. 5.4): every frame of an HDR target solved for LED levels and an LCD image, stills and
animations alike, on the one synthesis loop (:mod:`hwdisplay.synthesis`) and its frame sequences
(:mod:`hwdisplay.frame_sequence`).

- Methods: ``greedy`` (Seetzen et al. 2004, the baseline: the synthesis loop's ``greedy``, the display's
  closed-form start, unsolved), ``adaptive`` (Algorithm 2: Eq. 12 on the pixels the Metropolis–Hastings
  chains choose) and ``full`` (Eq. 12 on every pixel).
- Animations: ``independent`` solves every frame as a still; ``smoothed`` (the default) then solves all
  frames' LED levels jointly with the temporal term of :func:`~hwdisplay.solvers.lbfgsb.sequence_objective`
  (the spatio-temporal PSF h(x, t), non-causal: the whole animation is known up front, as its HDR frames
  are); ``filtered`` is the causal variant for when frames come one at a time: frame n is solved after
  frame n−1, warm-started from its LED levels and tied to its backlight
  (:meth:`~hwdisplay.displays.hdr.HDRDisplay.set_previous`). :class:`HDRCoupling` is how HDR frames are tied.
- The record (:class:`HDRRun`): per frame the log-luminance PSNR, relative error and backlight power and the
  greedy baseline's, and the walking-LED metric (:mod:`hwdisplay.walking_led`).

The targets are read by :mod:`hwdisplay.io.hdr_targets`, the backlight made by :mod:`hwdisplay.hdr_backlight`.

The result directory (``result.json``, ``lcd/``, ``leds.csv``, ``views/``) is written and read by
:mod:`hwdisplay.io.hdr_results`.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from hwdisplay.displays.backlight import Backlight
from hwdisplay.displays.hdr import HDRDisplay
from hwdisplay.errors import InputError
from hwdisplay.frame_sequence import FrameRecord, FrameScene, check_strategy, solve_frames
from hwdisplay.hdr_backlight import make_backlight  # noqa: F401 (the HDR run's names, where callers find them)
from hwdisplay.io.hdr_targets import (  # noqa: F401
    HDRTarget,
    TargetScene,
    check_exposure_warning,
    numbered_exrs,
    open_hdr_target,
    resize_target,
)
from hwdisplay.solvers.lbfgsb import solve_sequence
from hwdisplay.synthesis import SynthesisOptions, json_ready
from hwdisplay.walking_led import static_pixels, walking_led

HDR_METHODS = ("greedy", "adaptive", "full")
TEMPORAL = ("smoothed", "filtered", "independent")
#: Default weight of the temporal term per mode (benchmarks/hdr.py measures the trade-off).
TEMPORAL_WEIGHT = {"smoothed": 0.014, "filtered": 0.01, "independent": 0.0}


@dataclass
class HDRRun:
    """What an HDR run produced: per frame the LED levels, LCD, backlight and measures, and the record."""

    target: HDRTarget
    method: str
    temporal: str
    leds: list[np.ndarray] = field(default_factory=list)
    lcd: list[np.ndarray] = field(default_factory=list)
    backlight: list[np.ndarray] = field(default_factory=list)
    emitted: list[np.ndarray] = field(default_factory=list)
    frames: list[dict[str, Any]] = field(default_factory=list)
    config: dict[str, Any] = field(default_factory=dict)
    wall_s: float = 0.0

    def summary(self) -> dict[str, Any]:
        """The ``result.json`` record: means over frames of the per-frame measures, and the frames."""
        mean = {key: float(np.mean([f[key] for f in self.frames])) for key in
                ("psnr_db", "relative_error", "backlight_power", "psnr_greedy_db", "relative_error_greedy",
                 "backlight_power_greedy", "pixels_used_fraction")}
        frames = self.target.frames
        return json_ready({
            "display": "hdr", "method": self.method, "temporal": self.temporal, "scene": self.target.name,
            "frames": len(self.frames), "lcd_size": [frames.shape[2], frames.shape[1]],
            "led_grid": self.config.get("led_grid"), "exposure": self.target.exposure,
            "clipped_fraction": self.target.clipped, **mean,
            "psnr_min_db": float(np.min([f["psnr_db"] for f in self.frames])),
            "walking_led": walking_led(np.asarray(self.backlight), frames),
            "wall_s": self.wall_s, "display_config": self.config, "per_frame": self.frames,
        })


class HDRCoupling:
    """How HDR frames are tied (:class:`~hwdisplay.frame_sequence.Coupling`): under ``filtered`` each frame
    starts from the previous frame's LED levels and is held to its backlight where the target is static
    (:meth:`~hwdisplay.displays.hdr.HDRDisplay.set_previous`); under ``smoothed`` all frames' LED levels are
    solved jointly (:func:`~hwdisplay.solvers.lbfgsb.solve_sequence`). ``greedy`` frames stay unsolved."""

    strategies = TEMPORAL

    def __init__(self, target: HDRTarget, method: str, weight: float, sequence_iterations: int) -> None:
        self.target, self.method, self.weight, self.iterations = target, method, weight, sequence_iterations

    def tied(self, strategy: str, frame: int) -> bool:
        """Whether ``frame`` is solved tied to the one before."""
        return strategy == "filtered" and frame > 0 and self.method != "greedy"

    def follow(self, display: HDRDisplay, frame: FrameScene, records: list[FrameRecord], tie: bool) -> bool:
        """``filtered``: the previous frame's LED levels as the start, its backlight as the temporal term's."""
        if not tie or self.method == "greedy":
            return False
        frames, previous = self.target.frames, records[-1].display
        display.leds = previous.leds
        display.set_previous(previous.backlight_image, static_pixels(frames[frame.frame - 1], frames[frame.frame]))
        return True

    def joint(self, records: list[FrameRecord]) -> None:
        """``smoothed``: Eq. 12 over the whole sequence, each frame on its own sample set."""
        if self.method == "greedy" or not self.weight > 0:
            return
        frames = self.target.frames
        static = [static_pixels(frames[t - 1], frames[t]) for t in range(1, len(records))]
        solvers = [r.display.default_solver().set_samples(r.result.sample_index, None) for r in records]
        solve_sequence(solvers, static, self.weight, self.iterations)


def run_hdr(target: HDRTarget, backlight: Backlight, method: str = "adaptive", temporal: str = "smoothed",
            options: SynthesisOptions | None = None, progress: bool = False, temporal_weight: float | None = None,
            sequence_iterations: int = 1500, **display: Any) -> HDRRun:
    """Solve every frame of ``target`` on ``backlight`` with ``method`` (see the module docstring).

    ``options`` are the synthesis loop's (for ``adaptive``/``full``; the pixel budget is ``ray_budget``;
    ``greedy`` reads every pixel and solves nothing, whatever they say); ``temporal_weight`` is the weight of
    the temporal term (default ``TEMPORAL_WEIGHT[temporal]``); ``sequence_iterations`` the L-BFGS-B iterations
    of the joint solve (``smoothed``); ``display`` are :class:`~hwdisplay.displays.hdr.HDRDisplay`'s keyword
    arguments (leakage, lcd_bits, power, smooth).
    """
    if method not in HDR_METHODS:
        raise InputError(f"method must be one of {', '.join(HDR_METHODS)}, got {method!r}", field="method")
    check_strategy(temporal, TEMPORAL)
    weight = TEMPORAL_WEIGHT[temporal] if temporal_weight is None else float(temporal_weight)
    if not (np.isfinite(weight) and weight >= 0):
        raise InputError(f"temporal_weight must be a finite number >= 0, got {weight}", field="temporal_weight")
    if isinstance(sequence_iterations, bool) or not isinstance(sequence_iterations, (int, np.integer)) \
            or sequence_iterations < 1:
        raise InputError(f"sequence_iterations must be a positive integer, got {sequence_iterations!r}",
                         field="sequence_iterations")
    options = options or SynthesisOptions()
    if method == "greedy":  # the display's closed-form start on every pixel
        options = replace(options, method="greedy", ray_budget=None, sample_budget=None)
    start = time.perf_counter()
    coupling = HDRCoupling(target, method, weight, sequence_iterations)
    scene = TargetScene(target)

    def make_display(frame: FrameScene) -> HDRDisplay:
        tied = coupling.tied(temporal, frame.frame)
        return HDRDisplay(target.frames[frame.frame], backlight, exposure=target.exposure,
                          temporal=weight if tied else 0.0, **display)

    records = solve_frames([FrameScene(scene, n) for n in range(len(target.frames))], make_display, temporal,
                           coupling, lambda n: replace(options, seed=options.seed + n, evaluate="none"), progress)
    run = HDRRun(target, method, temporal)
    for record in records:
        _record_frame(run, record, backlight.pixels)
    run.config = {**records[-1].display.config(), "temporal_weight": weight if temporal != "independent" else 0.0}
    run.wall_s = time.perf_counter() - start
    return run


def _record_frame(run: HDRRun, record: FrameRecord, pixels: int) -> None:
    """Add a solved frame's LED levels, images and measures (against the greedy baseline's) to ``run``."""
    model = record.display
    run.frames.append({"frame": record.frame, **model.measures(), **model.evaluation(None),
                       "pixels_used_fraction": record.result.sample_index.size / pixels,
                       "solve_s": record.solve_s})
    run.leds.append(model.leds.copy())
    run.lcd.append(model.lcd_image())
    run.backlight.append(model.backlight_image.copy())
    run.emitted.append(model.emitted_image())
