"""The geometry step of ``hwdisplay calibrate``: where each panel's pixels really are, as a homography.

A ChArUco board (:mod:`hwdisplay.calibrate.boards`) is shown on each panel in turn, then its negative, the
other panels fully open; the corners are found in the difference of the two captures, where the camera's
response does not move an edge.

The front panel defines the frame: its board's corners, in millimetres from the pixel pitch, give the
camera's pose (``cv2.solvePnP``). Each panel's detected corners are then traced back along their camera
rays to the panel's plane at its known ``position_mm``, which separates the parallax of the separation
(what the camera's offset makes of it) from misplacement: the ray meets the plane at ``q`` in the ideal
panel's pixel frame, where the panel's own pixel ``b`` appears, ``q = M b``. The least-squares affine
``M`` from the board corners (:func:`fit_panel`) is the profile's ``homography`` (panel pixel → layer pixel,
``drivers/calibration.py``): with it, panel pixel ``p`` shows the layer's content at ``M p``, where it
physically is, so every layer pixel appears where the prototype file puts it. The front panel's own fit is
reported as a check (the identity within the detection noise); its written homography is the identity.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np

from hwdisplay.calibrate.boards import Detection, PanelBoard, detect, panel_board
from hwdisplay.drivers.cameras.base import Intrinsics
from hwdisplay.drivers.cameras.bench import Bench
from hwdisplay.drivers.prototype import PanelSpec, Prototype
from hwdisplay.errors import InputError

#: 16-bit level of a fully open panel.
OPEN = 65535


@dataclass
class PanelGeometry:
    """What the geometry step found for one panel.

    Attributes
    ----------
    homography
        The profile's ``homography`` (panel pixel → layer pixel); the identity for the front panel.
    fitted
        The fitted ``M`` (for the front panel, the check that it is the identity).
    corners
        ChArUco corners used; ``markers_seen`` of ``markers`` on its board.
    residual_px
        RMS distance, in panel pixels, between the traced corners and ``M`` applied to the board's.
    """

    homography: np.ndarray
    fitted: np.ndarray
    corners: int
    markers_seen: int
    markers: int
    residual_px: float

    def corner_error_px(self, truth: np.ndarray, resolution: tuple[int, int]) -> float:
        """The largest distance, in pixels, between where ``fitted`` and ``truth`` map the panel's corners."""
        return corner_distance(self.fitted, truth, resolution)


@dataclass
class GeometryResult:
    """The camera pose and each panel's geometry.

    Attributes
    ----------
    rotation, translation
        The camera pose (world → camera, ``cv2.solvePnP``'s; world: mm from the front panel's centre).
    intrinsics
        The camera's ``K`` and distortion the pose was found with.
    reprojection_px
        RMS reprojection error of the front board's corners, camera pixels.
    panels
        Per panel name.
    captures
        The capture of each board, by pattern name.
    """

    rotation: np.ndarray
    translation: np.ndarray
    reprojection_px: float
    intrinsics: Intrinsics
    panels: dict[str, PanelGeometry] = field(default_factory=dict)
    captures: dict[str, np.ndarray] = field(default_factory=dict, repr=False)

    @property
    def camera_position_mm(self) -> np.ndarray:
        """The camera centre ``C = -Rᵀ t``, mm."""
        return -self.rotation.T @ self.translation

    def report(self) -> dict[str, object]:
        """JSON-ready: the pose, the reprojection error and each panel's fit."""
        return {"camera_position_mm": self.camera_position_mm.round(3).tolist(),
                "reprojection_px": round(self.reprojection_px, 4),
                "panels": {name: {"homography": g.homography.tolist(), "corners": g.corners,
                                  "markers_seen": g.markers_seen, "markers": g.markers,
                                  "residual_px": round(g.residual_px, 4)} for name, g in self.panels.items()}}


def corner_distance(a: np.ndarray, b: np.ndarray, resolution: tuple[int, int]) -> float:
    """The largest distance between where homographies ``a`` and ``b`` map the corners of a panel."""
    w, h = resolution
    corners = np.array([[0, 0], [w, 0], [0, h], [w, h]], dtype=np.float64)
    return float(np.max(np.linalg.norm(apply(a, corners) - apply(b, corners), axis=1)))


def apply(h: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Homography ``h`` applied to points ``(n, 2)``."""
    mapped = np.c_[points, np.ones(len(points))] @ np.asarray(h, dtype=np.float64).T
    return mapped[:, :2] / mapped[:, 2:]


def project(spec: PanelSpec, geometry: GeometryResult, points_px: np.ndarray) -> np.ndarray:
    """Where the camera sees panel pixel positions ``points_px`` ``(n, 2)`` of a calibrated panel: through its
    fitted ``M`` onto its plane, then projected; camera pixels ``(n, 2)``."""
    world = panel_mm(spec, apply(geometry.panels[spec.name].fitted, points_px))
    seen, _ = cv2.projectPoints(world, cv2.Rodrigues(geometry.rotation)[0], geometry.translation,
                                geometry.intrinsics.matrix, geometry.intrinsics.distortion)
    return seen.reshape(-1, 2)


def board_patterns(prototype: Prototype, panel: str, board: PanelBoard, inverse: bool = False) -> dict[str, np.ndarray]:
    """The 16-bit images of the panels while ``panel`` shows ``board`` (or its negative): every other panel
    fully open."""
    return {p.name: board.image(inverse) if p.name == panel else np.full((p.height, p.width, 3), OPEN, np.uint16)
            for p in prototype.panels}


def panel_mm(spec: PanelSpec, points_px: np.ndarray) -> np.ndarray:
    """Panel pixel positions (corners at integers) as points ``(n, 3)`` in mm on the panel's ideal plane."""
    centre = np.array([spec.width / 2, spec.height / 2])
    xy = (points_px - centre) * spec.pixel_pitch_mm
    return np.c_[xy, np.full(len(xy), spec.position_mm)]


def _intrinsics(intrinsics: Intrinsics | None, obj: np.ndarray, img: np.ndarray, size: tuple[int, int]) -> Intrinsics:
    """The camera's intrinsics, or, for a camera not calibrated beforehand, a fit to the front board alone
    (``cv2.calibrateCamera`` on one view: centred principal point, square pixels, k1 and k2)."""
    if intrinsics is not None:
        return intrinsics
    flags = (cv2.CALIB_FIX_PRINCIPAL_POINT | cv2.CALIB_FIX_ASPECT_RATIO | cv2.CALIB_ZERO_TANGENT_DIST
             | cv2.CALIB_FIX_K3)
    guess = np.array([[size[0], 0, size[0] / 2], [0, size[0], size[1] / 2], [0, 0, 1]], dtype=np.float64)
    _, k, dist, _, _ = cv2.calibrateCamera([obj.astype(np.float32)], [img.astype(np.float32)], size, guess,
                                           np.zeros(5), flags=flags | cv2.CALIB_USE_INTRINSIC_GUESS)
    return Intrinsics(k, dist.ravel())


def camera_pose(spec: PanelSpec, board: PanelBoard, found: Detection, intrinsics: Intrinsics | None,
                size: tuple[int, int]) -> tuple[Intrinsics, np.ndarray, np.ndarray, float]:
    """The camera pose from the front panel's board: ``(intrinsics, R, t, RMS reprojection px)``."""
    obj = panel_mm(spec, board.corners_px(found.ids))
    intrinsics = _intrinsics(intrinsics, obj, found.image_px, size)
    ok, rvec, tvec = cv2.solvePnP(obj, found.image_px, intrinsics.matrix, intrinsics.distortion,
                                  flags=cv2.SOLVEPNP_ITERATIVE)
    if not ok:
        raise InputError(f"panel {spec.name!r}: no camera pose fits its board's {len(obj)} corners")
    rvec, tvec = cv2.solvePnPRefineLM(obj, found.image_px, intrinsics.matrix, intrinsics.distortion, rvec, tvec)
    projected, _ = cv2.projectPoints(obj, rvec, tvec, intrinsics.matrix, intrinsics.distortion)
    rms = float(np.sqrt(np.mean(np.sum((projected.reshape(-1, 2) - found.image_px) ** 2, axis=1))))
    return intrinsics, cv2.Rodrigues(rvec)[0], tvec.ravel(), rms


def trace_to_panel(spec: PanelSpec, image_px: np.ndarray, intrinsics: Intrinsics, rotation: np.ndarray,
                   translation: np.ndarray) -> np.ndarray:
    """Where the camera rays of ``image_px`` meet the panel's plane, in the ideal panel's pixel frame ``(n, 2)``."""
    xy = intrinsics.normalise(image_px)
    directions = np.c_[xy, np.ones(len(xy))] @ rotation  # rows: Rᵀ (x', y', 1)
    centre = -rotation.T @ translation
    t = (spec.position_mm - centre[2]) / directions[:, 2]
    hit = centre[None, :2] + t[:, None] * directions[:, :2]
    return hit / spec.pixel_pitch_mm + np.array([spec.width / 2, spec.height / 2])


def fit_panel(spec: PanelSpec, board: PanelBoard, found: Detection, intrinsics: Intrinsics, rotation: np.ndarray,
              translation: np.ndarray, front: bool) -> PanelGeometry:
    """The panel's ``M`` (board corner → traced position, least squares) and its residual. ``M`` is affine: the
    panels are parallel planes (the prototype's model), so a panel's misplacement within its plane is a
    rotation, an offset and at most a pitch or skew error; a full homography's perspective terms would only
    fit the detection noise (they doubled the error at the panel's corners on the virtual rig)."""
    source = board.corners_px(found.ids)
    traced = trace_to_panel(spec, found.image_px, intrinsics, rotation, translation)
    affine = np.linalg.lstsq(np.c_[source, np.ones(len(source))], traced, rcond=None)[0].T
    fitted = np.vstack([affine, [0.0, 0.0, 1.0]])
    residual = float(np.sqrt(np.mean(np.sum((apply(fitted, source) - traced) ** 2, axis=1))))
    return PanelGeometry(np.eye(3) if front else fitted, fitted, len(source), found.markers_seen, board.markers,
                         residual)


def calibrate_geometry(bench: Bench, prototype: Prototype, square_px: int | None = None) -> GeometryResult:
    """The geometry step on an open ``bench`` (see the module docstring); the boards of each panel carry
    their own marker ids.

    Raises
    ------
    InputError
        If a panel lacks ``position_mm`` or ``pixel_pitch_mm``, or its board is not found (naming the panel
        and how many markers were seen).
    """
    missing = [p.name for p in prototype.panels if p.position_mm is None or p.pixel_pitch_mm is None]
    if missing:
        raise InputError(f"{prototype.source or 'prototype'}: the geometry step needs position_mm and "
                         f"pixel_pitch_mm of every panel (missing for {', '.join(missing)})")
    boards, found, captures, first = {}, {}, {}, 0
    for spec in prototype.panels:
        board = boards[spec.name] = panel_board(spec.resolution, square_px, first)
        first += board.markers
        name = f"geometry-{spec.name}"
        captures[name] = bench.capture(name, board_patterns(prototype, spec.name, board))
        captures[f"{name}-negative"] = bench.capture(f"{name}-negative",
                                                     board_patterns(prototype, spec.name, board, inverse=True))
        found[spec.name] = detect(board, captures[name], spec.name, name, captures[f"{name}-negative"])
    front = prototype.panels[0]
    size = captures[f"geometry-{front.name}"].shape[1::-1]
    intrinsics, rotation, translation, rms = camera_pose(front, boards[front.name], found[front.name],
                                                         bench.camera.intrinsics, size)
    result = GeometryResult(rotation, translation, rms, intrinsics, captures=captures)
    for i, spec in enumerate(prototype.panels):
        result.panels[spec.name] = fit_panel(spec, boards[spec.name], found[spec.name], intrinsics, rotation,
                                             translation, front=i == 0)
    return result
