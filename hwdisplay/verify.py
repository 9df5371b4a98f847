"""``hwdisplay verify``: show a light-field result on a prototype, capture it, and measure what the camera saw.

The steps (:mod:`hwdisplay.camera_view`): the camera's pose from a board on the front panel; the result's
subframes shown through the panel path ``play`` uses (the prototype's calibration, or ``--profile``'s), captured
and averaged; the capture undistorted and warped into the front layer's frame; there, each target pixel's camera
ray is sampled (:mod:`hwdisplay.camera_rays`) and compared with the target view that the camera position sees
(the target light field interpolated in angle), after the fitted radiometric scale: ``camera_psnr_db``. A target
pixel counts where the camera sees it inside the views' cone and every panel shows what its ray crosses (a
misplaced panel, warped by its homography, leaves a strip at the layer's edge black:
:func:`hwdisplay.camera_rays.covered`).

Written to ``--out`` (default ``RESULT/verify``): ``verify.json`` (the PSNR, the scale, the camera's position,
the pose's reprojection error, the share of the target the camera sees, each panel's calibration),
``captured.png`` (the capture in the front layer's frame), ``seen.png`` / ``target.png`` / ``error.png`` (the
scaled capture along the camera rays, the target view, ``|a c - l|`` ×4; target-sized, sRGB-encoded).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from hwdisplay.camera_rays import CameraRays, camera_rays, covered
from hwdisplay.camera_view import CameraPose, camera_psnr, capture_layers, front_warp, sample_front
from hwdisplay.drivers.cameras.bench import Bench
from hwdisplay.drivers.prototype import Prototype
from hwdisplay.errors import InputError
from hwdisplay.io.png import write_png
from hwdisplay.io.record import read_record
from hwdisplay.rays import RayLattice


@dataclass
class LightFieldTarget:
    """A light-field result made for a prototype, with its target reopened.

    Attributes
    ----------
    path, record
        The result directory and its ``result.json``.
    lattice
        The target's lattice.
    reference
        Flat ray indices → the target radiance in the display's units (the scene scaled by ``target_scale``).
    """

    path: Path
    record: dict[str, Any]
    lattice: RayLattice
    reference: Any

    @property
    def geometry(self) -> dict[str, Any]:
        """The record's ``geometry`` (``synth --prototype``)."""
        return self.record["geometry"]


def open_result(result_dir: Path, prototype: Prototype) -> LightFieldTarget:
    """The still light-field result ``result_dir``, made for ``prototype``'s geometry, its scene reopened.

    Raises
    ------
    InputError
        If it is not a still light-field result, was made without ``--prototype`` or for another geometry, or
        its scene no longer has its lattice.
    """
    from hwdisplay.geometry import check_result_geometry
    from hwdisplay.scenes import open_target

    record = read_record(result_dir)
    if record.get("kind", "light-field") != "light-field" or not isinstance(record.get("scene"), str):
        raise InputError(f"{result_dir}: verify and refine take a still light-field result of synth")
    if not isinstance(record.get("geometry"), dict):
        raise InputError(f"{result_dir}: made without prototype; verify and refine need the geometry of "
                         "synth prototype (the camera's rays are traced through it)", field=("prototype", "prototype"))
    check_result_geometry(prototype, result_dir)
    scene = open_target(record["scene"], record.get("display", "dual-layer"))
    lat = record["lattice"]
    if any(lat.get(k) != getattr(scene.lattice, k) for k in ("views_y", "views_x", "height", "width")):
        raise InputError(f"{result_dir}: scene {record['scene']!r} no longer has the result's lattice {lat}")
    scale = float(record.get("target_scale", 1.0))
    return LightFieldTarget(result_dir, record, scene.lattice, lambda index: scene.reference(index) * scale)


@dataclass
class Seen:
    """One camera measurement of a light-field result at one position.

    Attributes
    ----------
    rays
        The camera rays the measurement counts (inside the cone and seen by the camera).
    seen, target
        The linear capture along them and the target view, ``(n, channels)``.
    psnr_db, scale
        The camera PSNR and the fitted radiometric scale (:func:`hwdisplay.camera_view.camera_psnr`).
    front
        The capture in the front layer's frame.
    """

    rays: CameraRays
    seen: np.ndarray
    target: np.ndarray
    psnr_db: float
    scale: float
    front: np.ndarray

    @property
    def residual(self) -> np.ndarray:
        """``a c - l`` along the rays, ``(n, channels)``."""
        return self.scale * self.seen - self.target


def look(bench: Bench, result: LightFieldTarget, layers: dict[str, np.ndarray], pose: CameraPose,
         name: str = "verify") -> Seen:
    """Show ``layers`` (16-bit ``(M, h, w, 3)`` per panel name), capture, warp, and compare with the target the
    camera at ``pose`` sees."""
    capture = capture_layers(bench, layers, name)
    front, valid = front_warp(capture, pose, bench.prototype.panels[0])
    rays = camera_rays(result.lattice, result.geometry, result.record["display_config"], pose)
    spec = bench.prototype.panels[0]
    col = np.clip(np.floor(rays.front_px[:, 0]).astype(np.int64), 0, spec.width - 1)
    row = np.clip(np.floor(rays.front_px[:, 1]).astype(np.int64), 0, spec.height - 1)
    inside = (rays.front_px[:, 0] >= 0) & (rays.front_px[:, 0] < spec.width) & (rays.front_px[:, 1] >= 0) \
        & (rays.front_px[:, 1] < spec.height)
    rays = rays.subset(inside & valid[row, col])
    rays = rays.subset(covered(rays, bench.prototype))
    if rays.pixels.size == 0:
        raise InputError(f"camera {bench.camera.spec} at {pose.centre.round(1).tolist()} mm sees no target pixel "
                         "inside the views' cone (move it in front of the panels, within the field of view)")
    seen = sample_front(front, rays.front_px)
    target = rays.combine(result.reference)
    psnr_db, scale, _ = camera_psnr(seen, target)
    return Seen(rays, seen, target, psnr_db, scale, front)


def stored_layers(result_dir: Path) -> dict[str, np.ndarray]:
    """The result's subframes as the panels show them: 16-bit ``(M, h, w, 3)`` per layer name (frame 0)."""
    from hwdisplay.drivers.sequence import read_result_layers

    sequence = read_result_layers(result_dir)
    return {name: sequence.layers[name][0] for name in sequence.names}


def write_verification(out: Path, seen: Seen, pose: CameraPose, bench: Bench, extra: dict[str, Any]) -> dict:
    """Write ``verify.json`` and the images of the module docstring into ``out``; return the record."""
    out.mkdir(parents=True, exist_ok=True)
    rays = seen.rays
    write_png(out / "captured.png", seen.front / max(float(np.percentile(seen.front, 99.9)), 1e-12), bits=16,
              srgb=True)
    for label, values in (("seen", seen.scale * seen.seen), ("target", seen.target),
                          ("error", 4 * np.abs(seen.residual))):
        write_png(out / f"{label}.png", rays.image(values), bits=8, srgb=True)
    total = rays.shape[0] * rays.shape[1]
    record = {"camera_psnr_db": seen.psnr_db, "radiometric_scale": seen.scale,
              "camera": bench.camera.spec, "camera_position_mm": pose.centre.round(3).tolist(),
              "pose_reprojection_px": round(pose.reprojection_px, 4),
              "target_pixels_seen": int(rays.pixels.size), "target_fraction_seen": rays.pixels.size / total,
              "panels": [{"name": p.name, "calibration": p.calibration.describe()} for p in bench.prototype.panels],
              **extra}
    (out / "verify.json").write_text(json.dumps(record, indent=1) + "\n", encoding="utf-8")
    return record


def verify(result_dir: Path, prototype: Prototype, camera, out: Path, virtual: bool = False,
           square_px: int | None = None) -> dict[str, Any]:
    """``hwdisplay verify`` (the module docstring): the camera is opened before anything is shown; return the
    ``verify.json`` record."""
    from hwdisplay.camera_view import find_pose

    result = open_result(result_dir, prototype)
    layers = stored_layers(result_dir)
    prototype.check_layers({name: a.shape[1:3] for name, a in layers.items()})
    with Bench(prototype, camera, virtual=virtual) as bench:
        pose = find_pose(bench, prototype, square_px)
        seen = look(bench, result, layers, pose)
        return write_verification(out, seen, pose, bench, {"result": str(result_dir),
                                                           "prototype": str(prototype.source)})
