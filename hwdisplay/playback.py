"""Playing display parameters on panels: live, or on the virtual panel with recording and the observer.

``play_virtual`` runs the very loop a live prototype runs (:func:`hwdisplay.drivers.loop.play`) on the headless
virtual panel, optionally records every presented subframe of every panel as an 8-bit PNG, keeps the
scanned-out subframes of the last complete perceived frame, and ``observe`` shows them to the virtual
observer: the perceived PSNR of every view of the quantised, calibrated output.
"""

from __future__ import annotations

import json
import queue
import threading
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from hwdisplay import registry
from hwdisplay.drivers.loop import Flip, play
from hwdisplay.drivers.observer import PerceivedQuality, perceived_quality
from hwdisplay.drivers.panels import LiveOutput, VirtualOutput
from hwdisplay.drivers.prototype import Prototype
from hwdisplay.drivers.sequence import SubframeSequence
from hwdisplay.drivers.timing import TimingRecord, VblankClock, check_clock
from hwdisplay.errors import InputError
from hwdisplay.io.images import write_png_levels
from hwdisplay.io.record import read_record
from hwdisplay.io.schema import check_light_field_record
from hwdisplay.plots import view_psnr_plot
from hwdisplay.rays import RayLattice
from hwdisplay.scenes import open_target
from hwdisplay.scenes.base import Scene


def check_record_dir(path: Path) -> None:
    """Raise ``InputError`` unless ``path`` can take a recording (absent, or an empty directory)."""
    if path.exists() and (not path.is_dir() or any(path.iterdir())):
        raise InputError(f"record {path}: exists and is not an empty directory", field="record")
    if not path.resolve().parent.is_dir():
        raise InputError(f"record {path}: parent directory does not exist", field="record")


class Recorder:
    """Writes every presented subframe of every panel to ``directory`` as ``PANEL_FLIP.png`` (8 bits, as
    scanned out) and, on :meth:`close`, ``index.json`` (flip, position, frame, subframe, timestamp).

    A writer thread keeps PNG encoding off the output loop; its queue is bounded, so a disk slower than
    the panels shows up as dropped frames in the timing record rather than as lost images.
    """

    def __init__(self, directory: Path, depth: int = 32) -> None:
        check_record_dir(directory)
        directory.mkdir(exist_ok=True)
        self.directory = directory
        self.index: list[dict[str, float | int]] = []
        self._queue: queue.Queue = queue.Queue(maxsize=depth)
        self._error: BaseException | None = None
        self._thread = threading.Thread(target=self._write, name="hwdisplay-recorder", daemon=True)
        self._thread.start()

    def _write(self) -> None:
        while (item := self._queue.get()) is not None:
            path, image = item
            try:
                write_png_levels(path, image)
            except BaseException as error:  # reported by the next __call__ or close
                self._error = error

    def __call__(self, flip: Flip) -> None:
        if self._error is not None:
            raise self._error
        if flip.scanned is None:
            return
        self.index.append({"flip": flip.index, "position": flip.position, "frame": flip.frame,
                           "subframe": flip.subframe, "timestamp_s": flip.timestamp})
        for name, image in flip.scanned.items():
            self._queue.put((self.directory / f"{name}_{flip.index:06d}.png", image))

    def close(self) -> None:
        """Finish writing and write ``index.json`` (also after a failed run: what was shown is kept)."""
        self._queue.put(None)
        self._thread.join()
        (self.directory / "index.json").write_text(json.dumps(self.index, indent=1) + "\n")
        if self._error is not None:
            raise InputError(f"record {self.directory}: {self._error}", field="record")


@dataclass
class PlaybackReport:
    """What a virtual playback showed.

    Attributes
    ----------
    timing
        The timing record.
    backend
        The GL backend of the virtual panel.
    shown
        ``(frame, subframe)`` of every flip, in order.
    last_frame
        The scanned-out subframes of the last complete perceived frame: per panel, M images (8 bit), or
        ``None`` if no frame was shown completely.
    """

    timing: TimingRecord
    backend: str
    shown: list[tuple[int, int]] = field(default_factory=list)
    last_frame: dict[str, list[np.ndarray]] | None = None


def play_virtual(sequence: SubframeSequence, prototype: Prototype, frames: int, clock: str = "realtime",
                 record: Path | None = None, on_flip: Callable[[Flip], None] | None = None) -> PlaybackReport:
    """Play ``frames`` perceived frames of ``sequence`` on the virtual panel of ``prototype``.

    Parameters
    ----------
    sequence, prototype
        What to show and on which panels (resolutions must match the layers).
    frames
        Perceived frames (``frames × M`` flips).
    clock
        ``realtime`` (the vblank clock follows the wall clock: slow work shows as dropped frames) or
        ``simulated`` (reproducible, as fast as the machine goes).
    record
        A directory to record every presented subframe into (see :class:`Recorder`).
    on_flip
        Also called after every flip.
    """
    check_clock(clock)
    prototype.check_layers(sequence.shapes)
    recorder = Recorder(record) if record is not None else None
    rank = sequence.rank
    pending: dict[str, list[np.ndarray]] = {}
    report = PlaybackReport(TimingRecord(prototype.refresh_hz), backend="")

    def collect(flip: Flip) -> None:
        report.shown.append((flip.frame, flip.subframe))
        if flip.subframe == 0:
            pending.clear()
        for name, image in flip.scanned.items():
            pending.setdefault(name, []).append(image)
        if flip.subframe == rank - 1 and all(len(v) == rank for v in pending.values()):
            report.last_frame = {name: list(v) for name, v in pending.items()}
        if recorder is not None:
            recorder(flip)
        if on_flip is not None:
            on_flip(flip)

    try:
        with VirtualOutput(prototype, 2 * rank, VblankClock(prototype.refresh_hz, clock == "realtime")) as out:
            report.backend = out.backend
            report.timing = play(out, sequence, frames, collect)
    finally:
        if recorder is not None:
            recorder.close()
    return report


def play_live(sequence: SubframeSequence, prototype: Prototype, frames: int | None = None,
              on_flip: Callable[[Flip], None] | None = None,
              notify: Callable[[str], None] | None = None) -> TimingRecord:
    """Play ``sequence`` on the real panels of ``prototype`` until quit (or ``frames`` perceived frames).

    Everything that can be checked is checked before a window opens; leaving (Esc, the end, an error)
    closes every window and restores the desktop. ``notify`` gets the loop's lines for the operator (the
    key hint, pauses, steps: :func:`hwdisplay.drivers.loop.play`).
    """
    prototype.check_layers(sequence.shapes)
    with LiveOutput(prototype, 2 * sequence.rank) as out:
        return play(out, sequence, frames, on_flip, notify)


def observe(scanned: dict[str, list[np.ndarray]], prototype: Prototype, lattice: RayLattice,
            display_config: dict, target: Callable[[np.ndarray], np.ndarray],
            display: str = "dual-layer") -> PerceivedQuality:
    """The perceived PSNR of every view for the panels showing ``scanned`` (per panel, M read-back images).

    Each panel's images are decoded to transmittance with its calibration (the panel it models), then the
    virtual observer of ``display`` (its registry entry's ``observer`` and ``shader``) looks at them: through
    the stack in the order of ``scanned`` (front first, the order of the depths in ``display_config``), or,
    for a pixel-sharing projector, adding up its time steps.
    """
    layers = {}
    for name, images in scanned.items():
        spec = prototype.panel(name)
        layers[name] = np.stack([spec.calibration.transmittance(im, im.shape[:2]) for im in images])
    entry = registry.get(display)
    if entry.observer is None:
        raise InputError(f"the {entry.label} display has no virtual observer")
    with entry.get("observer")(lattice, display_config, layers, entry.shader) as observer:
        return perceived_quality(observer, target)


def _check_observable(summary: dict, path: Path) -> None:
    """Raise ``InputError`` unless a result record is a light-field result (:mod:`hwdisplay.io.schema`) with
    what the observer needs (checked before playing)."""
    check_light_field_record(summary, path)
    if not isinstance(summary.get("scene"), str):
        raise InputError(f"{path}: no 'scene' to reopen for the observer")
    if "target_scale" not in summary:
        raise InputError(f"{path}: no 'target_scale' for the observer")


def virtual_report(result_dir: Path, sequence: SubframeSequence, prototype: Prototype, frames: int,
                   clock: str = "realtime", record: Path | None = None, scene: Scene | None = None
                   ) -> tuple[PlaybackReport, PerceivedQuality, float | None]:
    """Play a result directory on the virtual panel and let the virtual observer judge the last frame.

    Writes ``observer.json`` (per-view PSNR, the timing summary) and ``view_psnr.png`` into
    ``result_dir``.

    Parameters
    ----------
    result_dir, sequence
        The result and its subframes (:func:`hwdisplay.drivers.sequence.read_result_layers`).
    prototype, frames, clock, record
        As :func:`play_virtual`.
    scene
        The result's scene, if at hand; else reopened from ``result.json``.

    Returns
    -------
    report, quality, numpy_psnr
        The playback, the observer's judgement, and the result's own ``psnr_db`` (the numpy forward
        model on the float layers), for comparison.
    """
    summary = read_record(result_dir)
    _check_observable(summary, result_dir / "result.json")
    if scene is None:
        scene = open_target(summary["scene"], summary.get("display", "dual-layer"))
    lattice = summary.get("lattice", {})
    if any(lattice.get(k) != getattr(scene.lattice, k) for k in ("views_y", "views_x", "height", "width")):
        raise InputError(f"{result_dir}: scene {summary['scene']!r} no longer has the result's lattice {lattice}")
    report = play_virtual(sequence, prototype, frames, clock, record)
    scale = float(summary["target_scale"])
    quality = observe(report.last_frame, prototype, scene.lattice, summary["display_config"],
                      lambda index: scene.reference(index) * scale, summary["display"])
    record_json = {**quality.summary(), "numpy_psnr_db": summary.get("psnr_db"), "backend": report.backend,
                   "panels": [{"name": p.name, "calibration": p.calibration.describe()} for p in prototype.panels],
                   "timing": report.timing.summary()}
    (result_dir / "observer.json").write_text(json.dumps(record_json, indent=1) + "\n")
    view_psnr_plot(result_dir / "view_psnr.png", quality.view_psnr_db,
                   f"perceived PSNR per view, virtual observer ({quality.psnr_db:.2f} dB overall)")
    return report, quality, summary.get("psnr_db")
