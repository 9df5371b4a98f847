"""``hwdisplay refine``: a light-field result refined on a prototype by what a camera sees (camera in the loop).

The result's display is rebuilt from its stored layers (:func:`hwdisplay.export.stored_display`); at each
camera position (a virtual camera is moved there, :meth:`~hwdisplay.drivers.cameras.virtual.VirtualCamera.move`;
any other stays where it is, one position) the pose is found from the front board once, then every round shows
the current layers through the panel path ``play`` uses, captures them and compares them with the target view
that position sees (:func:`hwdisplay.verify.look`); the update is :func:`hwdisplay.camera_loop.camera_in_the_loop`
over the display's Jacobian along the camera's rays (:meth:`hwdisplay.camera_rays.CameraRays.jacobian`).

ξ in the Jacobian's layout is the display's own
(:meth:`~hwdisplay.displays.base.DisplayModel.jacobian_state`): the dual-layer display's front and back subframes
``(2, pixels, M, channels)`` in ``[0, 1]``; the multilayer display's attenuations ``(N, pixels, channels)`` in
``[0, -log t_min]``; a display without one is refused.

The refined result is a normal result directory (``play``, ``verify``, ``export`` read it): the input's files
with the layers rewritten (``layers/NAME_MM.png`` and ``.exr``, ``layers/layers.exr``) and its ``result.json``
(through :mod:`hwdisplay.io.record`) with ``refine``: the source result, the camera, the positions, the camera
PSNR at each position per round, the loss and the steps. Its ``views/`` previews, plots and ``psnr_db`` stay the
open-loop synthesis's (the model does not know what the camera corrected).
"""

from __future__ import annotations

import shutil
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from hwdisplay import registry
from hwdisplay.camera_loop import LoopHistory, Measured, camera_in_the_loop
from hwdisplay.camera_view import CameraPose, find_pose
from hwdisplay.drivers.cameras.bench import Bench
from hwdisplay.drivers.prototype import Prototype
from hwdisplay.errors import InputError
from hwdisplay.verify import LightFieldTarget, look, open_result


def panel_levels(display) -> dict[str, np.ndarray]:
    """The display's layers as the panels show them: 16-bit ``(M, h, w, 3)`` per layer name."""
    return {name: np.rint(np.clip(frames, 0.0, 1.0) * 65535).astype(np.uint16)
            for name, frames in display.parameters().items()}


def _place(bench: Bench, position: Sequence[float] | None) -> None:
    if position is None:
        return
    move = getattr(bench.camera, "move", None)
    if move is None:
        raise InputError(f"camera {bench.camera.spec} cannot be moved: refine with one position (no position)",
                         field="position")
    move(position)


def run_loop(bench: Bench, result: LightFieldTarget, display, positions: list[Sequence[float] | None], rounds: int,
             step: float, square_px: int | None = None) -> tuple[LoopHistory, list[CameraPose]]:
    """Find the pose at each position, then refine ``display`` in place (the module docstring)."""
    poses = []
    for position in positions:
        _place(bench, position)
        poses.append(find_pose(bench, bench.prototype, square_px))
    get, put, bounds = display.jacobian_state()
    counter = iter(range(1 << 30))

    def measure() -> list[Measured]:
        out, shown, k = [], panel_levels(display), next(counter)
        for n, (position, pose) in enumerate(zip(positions, poses, strict=True)):
            _place(bench, position)
            seen = look(bench, result, shown, pose, f"refine-{k:02d}-p{n}")
            out.append(Measured(seen.residual, seen.rays.jacobian(display), seen.psnr_db))
        return out

    return camera_in_the_loop(get, put, bounds, measure, rounds, step), poses


def write_refined(out: Path, result: LightFieldTarget, display, fields: dict[str, Any],
                  command_line: Sequence[str] | None = None) -> Path:
    """The refined result directory ``out``: ``result``'s files, ``display``'s layers, the record with ``fields``
    under ``refine`` (the module docstring)."""
    from hwdisplay.io.outdir import MANIFEST, atomic_directory
    from hwdisplay.io.record import write_record
    from hwdisplay.io.results import write_layers

    with atomic_directory(out) as work:
        shutil.copytree(result.path, work, dirs_exist_ok=True,
                        ignore=lambda folder, names: [n for n in names if n == MANIFEST or n.startswith("timing")
                                                      or n in ("verify", "observer.json")])
        write_layers(work, display)
        own_files = registry.get(display.name).get("files")
        if own_files is not None:
            own_files(display, work)
        kept = {k: v for k, v in result.record.items() if k not in ("format_version", "kind", "hwdisplay_version",
                                                                     "command_line")}
        write_record(work, "light-field", {**kept, "refine": fields}, command_line)
    return out


def refine(result_dir: Path, prototype: Prototype, camera, out: Path, positions: list[Sequence[float]] | None = None,
           rounds: int = 4, step: float = 1.0, virtual: bool = False, square_px: int | None = None,
           command_line: Sequence[str] | None = None) -> dict[str, Any]:
    """``hwdisplay refine`` (the module docstring); return the record's ``refine`` field.

    Raises
    ------
    InputError
        If the result is not one verify takes, its display cannot be refined, or the camera cannot be moved to a
        second position.
    """
    from hwdisplay.export import stored_display

    if rounds < 1:
        raise InputError(f"rounds must be at least 1, got {rounds}", field="rounds")
    result = open_result(result_dir, prototype)
    display = stored_display(result_dir, result.record)
    if display.jacobian_state() is None:
        raise InputError(f"{result_dir}: a {display.name} result, whose display keeps no parameters refine can "
                         "update (refine takes a display with jacobian_state)")
    places: list[Sequence[float] | None] = list(positions) if positions else [None]
    with Bench(prototype, camera, virtual=virtual) as bench:
        history, poses = run_loop(bench, result, display, places, rounds, step, square_px)
    fields = {"source": str(result_dir), "camera": camera.spec, "prototype": str(prototype.source),
              "positions_mm": [pose.centre.round(3).tolist() for pose in poses], "rounds": rounds, "step": step,
              "camera_psnr_db": history.psnr_db, "loss": history.loss, "steps": history.steps,
              "camera_psnr_before_db": history.psnr_db[0], "camera_psnr_after_db": history.psnr_db[-1]}
    write_refined(out, result, display, fields, command_line)
    return fields
