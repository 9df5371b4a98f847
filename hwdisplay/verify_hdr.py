"""``hwdisplay verify`` and ``hwdisplay refine`` for an HDR result (``hdr synth --prototype``) on an HDR prototype.

The result is reopened as the display that made it (:func:`open_hdr_result`): its target reread from the
record's ``scene`` at its ``exposure`` and resampled to the LCD (as ``hdr synth --prototype`` does), the
*modelled* backlight from the prototype's ``[backlight]`` table (its ``psf`` or ``psf_sigma``, ``positions``,
``gains``, as a calibration profile gives them), the result's LED levels and LCD. What the camera sees is
measured by :mod:`hwdisplay.refine_hdr` (the capture in the LCD's frame, the fitted radiometric scale, the
camera PSNR against the target, linear, peak 1: full white).

``verify`` writes ``verify.json`` (``camera_psnr_db``, the camera position and pose error) and ``error.png``
(``|a c - l|`` ×4, sRGB). ``refine`` writes a normal HDR result directory (:func:`~hwdisplay.io.hdr_results.
write_hdr_result`; ``hdr play`` shows it) with the refined LED levels and LCD, its record carrying ``refine``: the
rounds, the camera positions and the camera PSNR per round and position, before and after.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from hwdisplay.displays.hdr import HDRDisplay
from hwdisplay.drivers.cameras.bench import Bench
from hwdisplay.drivers.prototype import Prototype
from hwdisplay.errors import InputError
from hwdisplay.refine_hdr import look_hdr, move, poses_at, refine_hdr


def is_hdr_result(result_dir: Path) -> bool:
    """Whether ``result_dir`` holds an HDR result (its record's kind)."""
    from hwdisplay.io.record import read_record

    return read_record(result_dir).get("kind") == "hdr"


def open_hdr_result(result_dir: Path, prototype: Prototype) -> tuple[HDRDisplay, dict[str, Any]]:
    """The display of the still HDR result ``result_dir`` on ``prototype`` (the module docstring) and its record.

    Raises
    ------
    InputError
        If the prototype has no backlight, the result is an animation, or it was made for another LCD or LED grid.
    """
    from hwdisplay.geometry import check_hdr_result_geometry
    from hwdisplay.hdr import make_backlight, open_hdr_target, resize_target
    from hwdisplay.io.hdr_results import read_hdr_result

    result = read_hdr_result(result_dir)
    spec, lcd = prototype.backlight, prototype.lcd if prototype.backlight is not None else None
    if spec is None:
        raise InputError(f"{prototype.source or 'prototype'}: an HDR result needs a prototype with a [backlight]")
    if result.frames != 1:
        raise InputError(f"{result_dir}: verify and refine take a still HDR result, this one has {result.frames} "
                         "frames")
    if result.lcd_size != lcd.resolution or (result.led_grid and tuple(result.led_grid) != spec.leds):
        raise InputError(f"{result_dir}: made for a {result.lcd_size} LCD and {result.led_grid} LEDs, the prototype "
                         f"has {list(lcd.resolution)} and {list(spec.leds)}")
    check_hdr_result_geometry(prototype, result_dir)
    meta = result.meta
    target = open_hdr_target([meta["scene"]], meta.get("exposure"))
    if target.frames.shape[2:0:-1] != lcd.resolution:
        target = resize_target(target, lcd.resolution)
    backlight = make_backlight(lcd.height, lcd.width, spec.leds, spec.psf_sigma, spec.psf_kernel(), spec.positions,
                               spec.gains)
    display = HDRDisplay(target.frames[0], backlight, leakage=spec.leakage, lcd_bits=lcd.bit_depth)
    display.leds = result.leds[0]
    display.lcd = result.lcd[0].astype(np.float64)[..., : display.lattice.channels] / 65535.0
    return display, meta


def _error_png(path: Path, bench: Bench, display: HDRDisplay, pose, name: str) -> None:
    """``|a c - l|`` ×4 in the LCD's frame, sRGB-encoded."""
    from hwdisplay.io.png import write_png

    _, residual, _ = look_hdr(bench, display, pose, name)
    error = np.abs(residual).reshape(display.target.shape)
    write_png(path, np.clip(4 * error, 0.0, 1.0).astype(np.float32), bits=8)


def verify_hdr_result(result_dir: Path, prototype: Prototype, camera, out: Path, virtual: bool = False,
                      square_px: int | None = None) -> dict[str, Any]:
    """``hwdisplay verify`` of an HDR result: ``verify.json`` and ``error.png`` under ``out``; the record."""
    import json

    display, _ = open_hdr_result(result_dir, prototype)
    with Bench(prototype, camera, virtual=virtual) as bench:
        pose = poses_at(bench, [None], square_px)[0]
        psnr, _, valid = look_hdr(bench, display, pose, "verify")
        out.mkdir(parents=True, exist_ok=True)
        _error_png(out / "error.png", bench, display, pose, "verify-error")
    record = {"result": str(result_dir), "prototype": str(prototype.source), "camera": camera.spec,
              "display": "hdr", "camera_psnr_db": round(psnr, 4), "camera_position_mm": pose.centre.round(3).tolist(),
              "pose_reprojection_px": round(pose.reprojection_px, 4),
              "target_fraction_seen": float(np.mean(valid))}
    (out / "verify.json").write_text(json.dumps(record, indent=1) + "\n", encoding="utf-8")
    return record


def _refined_run(display: HDRDisplay, meta: dict[str, Any]):
    """The refined display as an :class:`~hwdisplay.hdr.HDRRun` of one frame (for ``write_hdr_result``)."""
    from hwdisplay.hdr import HDRRun
    from hwdisplay.io.hdr_targets import HDRTarget

    target = HDRTarget(display.target[None], float(meta.get("exposure", 1.0)), str(meta["scene"]), 0.0)
    frame = {**display.measures(), **display.evaluation(display.target), "pixels_used_fraction": 1.0}
    return HDRRun(target, str(meta.get("method", "adaptive")), str(meta.get("temporal", "smoothed")),
                  leds=[display.leds.copy()], lcd=[display.lcd_image()], backlight=[display.backlight_image],
                  emitted=[display.emitted_image()], frames=[frame], config=display.config())


def refine_hdr_result(result_dir: Path, prototype: Prototype, camera, out: Path,
                      positions: Sequence[Sequence[float]] | None = None, rounds: int = 4, step: float = 1.0,
                      virtual: bool = False, square_px: int | None = None,
                      command_line: Sequence[str] | None = None) -> dict[str, Any]:
    """``hwdisplay refine`` of an HDR result (the module docstring); the refined result's record."""
    from hwdisplay.io.hdr_results import write_hdr_result
    from hwdisplay.io.record import read_record, write_record

    if rounds < 1:
        raise InputError(f"rounds must be at least 1, got {rounds}", field="rounds")
    display, meta = open_hdr_result(result_dir, prototype)
    where: list[Sequence[float] | None] = list(positions) if positions else [None]
    with Bench(prototype, camera, virtual=virtual) as bench:
        poses = poses_at(bench, where, square_px)
        history = refine_hdr(bench, display, where, poses, rounds, step)
        move(bench, where[0])
    run = _refined_run(display, meta)
    write_hdr_result(run, out, command_line=command_line, geometry=meta.get("geometry"))
    record = read_record(out)
    record["refine"] = {"from": str(result_dir), "rounds": rounds, "camera": camera.spec,
                        "positions_mm": [p.centre.round(3).tolist() for p in poses],
                        "camera_psnr_db": [[round(v, 4) for v in row] for row in history.psnr_db],
                        "loss": [round(v, 6) for v in history.loss], "steps": history.steps}
    fields = {k: v for k, v in record.items() if k not in ("format_version", "kind", "hwdisplay_version",
                                                             "command_line")}
    return write_record(out, "hdr", fields, command_line)
