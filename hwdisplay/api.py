"""The Python API of a notebook: open a scene, make a display by name, synthesize, write and read a result,
play it on the virtual panel. Thin wrappers over what the command line's ``synth`` and ``play --virtual
--observe`` call; ``import hwdisplay`` gives these names (and the re-exports listed in ``hwdisplay.__all__``)
lazily.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from hwdisplay import registry
from hwdisplay.displays.base import DisplayModel
from hwdisplay.errors import InputError
from hwdisplay.scenes.base import Scene

#: The displays :func:`make_display` makes: the light-field displays of ``hwdisplay synth --display``, as the
#: registry held them at import (:func:`hwdisplay.registry.names` gives those registered since too).
DISPLAYS = registry.names()


def open_scene(spec: str, display: str = "dual-layer") -> Scene:
    """The scene of a specification, as ``--scene`` takes it (``builtin:planes?views_y=5``, a light-field
    folder or pattern, an EXR quilt, a Mitsuba scene; for ``display="pixel-sharing"`` also a PNG or EXR
    image).

    Raises
    ------
    InputError
        For a malformed specification or unreadable files.
    """
    from hwdisplay.scenes import open_target

    return open_target(spec, display)


def scene_from_array(views: np.ndarray, name: str = "array",
                     disparity: tuple[float, float] | None = None) -> Scene:
    """A still scene held in memory: linear radiance ``(views_y, views_x, height, width, channels)``, or one
    image ``(height, width, channels)`` (a single view, e.g. for pixel sharing).

    Parameters
    ----------
    views
        The light field (or image), non-negative, display units (the synthesis scales its peak to the
        display's reach).
    name
        What ``result.json`` records as the scene (an array cannot be reopened from it: give the scene to
        :func:`play_virtual`).
    disparity
        ``(nearest, farthest)`` disparity of the content in pixels per view step, if known (where the
        dual-layer and multilayer displays put their layers by default).
    """
    from hwdisplay.scenes.lightfield import LightFieldScene

    views = np.asarray(views)
    if views.ndim == 3:
        views = views[None, None]
    if views.ndim != 5 or not np.all(np.isfinite(views)) or (views.size and views.min() < 0):
        raise InputError(f"views must be finite, non-negative (views_y, views_x, height, width, channels) or "
                         f"(height, width, channels), got shape {views.shape}")
    return LightFieldScene(views, name, disparity=disparity)


def make_display(name: str, scene: Scene, **options: Any) -> DisplayModel:
    """The display ``name`` (a light-field display of :mod:`hwdisplay.registry`, e.g. one of :data:`DISPLAYS`) for
    ``scene``, with its constructor's keyword options (its registry entry's ``construct``).

    ``dual-layer``: :meth:`DualLayerDisplay.for_scene <hwdisplay.displays.dual_layer.DualLayerDisplay.for_scene>`
    (``rank``, ``depths``, ``layer_scale``, ``regularization``, ``dtype``, ``seed``, ``kernels``);
    ``multilayer``: :meth:`MultilayerDisplay.for_scene <hwdisplay.displays.multilayer.MultilayerDisplay.for_scene>`
    (``layers``, ``depths``, ``min_transmittance``, ``relaxation``, ``subsets``, …); ``pixel-sharing``:
    :class:`~hwdisplay.displays.pixel_sharing.PixelSharingDisplay` (``factor``, ``jumble``, ``low_resolution``,
    ``sparsity``, ``kernels``). The HDR display is made from an image and a backlight
    (:class:`~hwdisplay.displays.hdr.HDRDisplay`; ``hwdisplay hdr`` runs it).

    Raises
    ------
    InputError
        For an unknown display, or options out of range.
    """
    return registry.get(name, "light-field").get("construct")(scene, **options)


@dataclass
class StoredResult:
    """A result directory read back.

    Attributes
    ----------
    path
        The directory.
    record
        Its ``result.json``.
    layers
        Its subframes as the panels show them (:class:`hwdisplay.drivers.sequence.SubframeSequence`: 16-bit levels per
        layer, ``(frames, M, height, width, 3)``).
    """

    path: Path
    record: dict[str, Any]
    layers: Any

    @property
    def psnr_db(self) -> float | None:
        """The PSNR the run measured (``None`` where it was not evaluated)."""
        return self.record.get("psnr_db")


def read_result(path: str | Path) -> StoredResult:
    """Read the result directory ``path`` that :func:`write_result` (or ``hwdisplay synth``) wrote.

    Raises
    ------
    InputError
        If the directory, its ``result.json`` or a subframe file is missing, or they disagree.
    """
    from hwdisplay.drivers.sequence import read_result_layers
    from hwdisplay.io.record import read_record

    path = Path(path)
    return StoredResult(path, read_record(path), read_result_layers(path))


def play_virtual(path: str | Path, frames: int = 2, clock: str = "simulated", scene: Scene | None = None):
    """Play the result directory ``path`` on the virtual panel (one panel per layer, 60 Hz, 8 bit) and let the
    virtual observer judge the last frame, as ``hwdisplay play --virtual --observe``; writes ``observer.json``
    and ``view_psnr.png`` into ``path``.

    Parameters
    ----------
    path
        The result directory.
    frames
        Perceived frames to play.
    clock
        ``simulated`` (reproducible, as fast as the machine goes) or ``realtime``.
    scene
        The result's scene where it is at hand (needed for a scene made by :func:`scene_from_array`); else
        reopened from ``result.json``.

    Returns
    -------
    report : hwdisplay.playback.PlaybackReport
        What was shown and its timing.
    quality : hwdisplay.drivers.observer.PerceivedQuality
        The observer's judgement: ``psnr_db`` over all views, ``view_psnr_db`` per view.

    Raises
    ------
    DeviceError
        If the virtual panel (OSMesa) cannot start.
    """
    from hwdisplay.drivers.prototype import Prototype
    from hwdisplay.playback import virtual_report

    sequence = read_result(path).layers
    report, quality, _ = virtual_report(Path(path), sequence, Prototype.virtual(sequence.shapes), frames, clock,
                                        scene=scene)
    return report, quality


def solve_on_panels(display: DisplayModel, output, index: np.ndarray | None = None,
                    weights: np.ndarray | None = None):
    """Re-solve a dual-layer ``display`` (``kernels="gl"``) from a warm start on the GPU of the panel
    ``output`` and show it there, the layers staying on the GPU (:class:`hwdisplay.gl_show.PanelSolve`): a
    live prototype's loop calls ``solve.show(target)`` once per new target.

    Parameters
    ----------
    display
        The display; its layers start the first solve.
    output
        The open panels (:class:`~hwdisplay.drivers.panels.VirtualOutput` or
        :class:`~hwdisplay.drivers.panels.LiveOutput`), ``front`` and ``back`` at the layers' resolution.
    index, weights
        The rays every frame solves on (default: all) and their weights.

    Returns
    -------
    solve : hwdisplay.gl_show.PanelSolve
        ``show(target, iterations)`` re-solves and presents the M subframes; ``read()`` brings the layers back
        into ``display``; close it (``with``) before the output.
    """
    from hwdisplay.gl_show import PanelSolve

    return PanelSolve(display, output, index, weights)
