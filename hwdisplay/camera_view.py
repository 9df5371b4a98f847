"""What a camera sees of a prototype, in the front layer's frame: the shared part of ``verify`` and ``refine``.

Every camera-in-the-loop measurement (``hwdisplay verify``, ``hwdisplay refine``, light field or HDR) goes the
same way:

1. **pose** (:func:`find_pose`): a ChArUco board on the front panel (then its negative, the other panels open,
   :mod:`hwdisplay.calibrate.geometry`) gives the camera's pose in the prototype's frame, millimetres from the
   front panel's centre, as the calibration's geometry step does; a camera calibrated beforehand (or the virtual
   one) brings its intrinsics, any other has them fitted to the board;
2. **capture** (:func:`capture_layers`): the layers' M subframes are shown one after the other through the panel
   path ``play`` uses (each panel's calibration: homography, inverse-response LUT, dithering;
   :class:`~hwdisplay.drivers.cameras.bench.Bench`), each captured, its camera response removed
   (:func:`linear_capture`), and the captures averaged, as the eye averages the subframes (Eq. 8);
3. **warp** (:func:`front_warp`): the capture, undistorted, resampled onto the front panel's pixel grid: front
   pixel ``p`` (corners at integers) lies at ``X = (p - size / 2) · pitch`` on the plane ``z = 0``, which the
   camera sees at ``project(X)`` (``cv2.projectPoints``: the pose and the lens distortion), sampled bilinearly
   (``cv2.remap``); pixels the camera does not see are marked invalid;
4. **radiometric scale** (:func:`fit_scale`): the camera's exposure, gain and the light behind the stack are not
   known, so the capture ``c`` is compared with the target ``l`` after the one gain ``a`` that fits it best,
   ``a = Σ c l / Σ c²`` over the valid pixels and channels (least squares of ``‖a c - l‖²``, as camera-in-the-loop
   holography fits its scale, Peng et al. 2020); no offset is fitted, so a black level the camera's response
   did not remove, or a panel's leakage, counts as error;
5. **camera PSNR** (:func:`camera_psnr`): ``10 log10(peak² / mean((a c - l)²))`` over the valid pixels, peak 1
   (the target in the display's units), with the error image ``|a c - l|``.

A virtual camera (``virtual:RIG.toml``) has its response removed with its rig's ``response_gamma`` and
``black_level`` (what a RAW camera's known black level and linear sensor give); any other camera's captures are
taken as linear (a RAW camera; calibrate a camera's response beforehand otherwise).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from hwdisplay.calibrate.boards import detect, panel_board
from hwdisplay.calibrate.geometry import board_patterns, camera_pose, panel_mm
from hwdisplay.drivers.calibration import calibration_from_table, load_profile
from hwdisplay.drivers.cameras.base import Camera, Intrinsics, check_exposure
from hwdisplay.drivers.cameras.bench import Bench
from hwdisplay.drivers.prototype import PanelSpec, Prototype
from hwdisplay.errors import InputError
from hwdisplay.metrics import psnr_from_mse


@dataclass(frozen=True)
class CameraPose:
    """Where a camera is: ``x_cam = R X + t`` for a point ``X`` in mm of the prototype's frame.

    Attributes
    ----------
    intrinsics
        ``K`` and distortion.
    rotation, translation
        ``R`` (3×3) and ``t`` (3,).
    reprojection_px
        RMS reprojection error of the front board's corners the pose was found from.
    """

    intrinsics: Intrinsics
    rotation: np.ndarray
    translation: np.ndarray
    reprojection_px: float = 0.0

    @property
    def centre(self) -> np.ndarray:
        """The camera centre ``C = -Rᵀ t``, mm."""
        return -self.rotation.T @ self.translation

    def project(self, points: np.ndarray) -> np.ndarray:
        """Camera pixel positions (centres at integers) of points ``(..., 3)`` in mm, shape ``(..., 2)``."""
        flat = np.ascontiguousarray(np.reshape(points, (-1, 3)), dtype=np.float64)
        seen, _ = cv2.projectPoints(flat, cv2.Rodrigues(self.rotation)[0], self.translation, self.intrinsics.matrix,
                                    self.intrinsics.distortion)
        return seen.reshape(*np.shape(points)[:-1], 2)


def apply_profile(prototype: Prototype, path: Path) -> Prototype:
    """``prototype`` with each panel's calibration read from the profile ``path`` (``--profile``; panels the
    profile does not name keep theirs), as if the prototype named it."""
    profile = load_profile(Path(path))
    unknown = set(profile) - {p.name for p in prototype.panels} - {"backlight"}
    if unknown:
        raise InputError(f"{path}: profile names panel(s) {', '.join(sorted(unknown))} the prototype lacks")
    panels = []
    for p in prototype.panels:
        if p.name in profile:
            calibration = calibration_from_table(profile[p.name], p.bit_depth, Path(path).parent, f"{path}: [{p.name}]")
            calibration.check_warp((p.height, p.width), f"{path}: [{p.name}].homography")
            p = dataclasses.replace(p, calibration=calibration)
        panels.append(p)
    return dataclasses.replace(prototype, panels=panels)


def find_pose(bench: Bench, prototype: Prototype, square_px: int | None = None) -> CameraPose:
    """The camera's pose from a ChArUco board on the front panel (and its negative), the other panels open
    (step 1 of the module docstring).

    Raises
    ------
    InputError
        If the board is not found (naming the panel and the markers seen).
    """
    front = prototype.panels[0]
    board = panel_board(front.resolution, square_px, 0)
    name = f"pose-{front.name}"
    shown = bench.capture(name, board_patterns(prototype, front.name, board))
    negative = bench.capture(f"{name}-negative", board_patterns(prototype, front.name, board, inverse=True))
    found = detect(board, shown, front.name, name, negative)
    intrinsics, rotation, translation, rms = camera_pose(front, board, found, bench.camera.intrinsics,
                                                         shown.shape[1::-1])
    return CameraPose(intrinsics, rotation, translation, rms)


def linear_capture(camera: Camera, image: np.ndarray) -> np.ndarray:
    """The capture with the camera's response removed (the module docstring): linear signal, ``float64``."""
    rig = getattr(camera, "rig", None)
    image = np.asarray(image, dtype=np.float64)
    if rig is None:
        return image
    return np.maximum(image ** rig.camera.response_gamma - rig.camera.black_level, 0.0)


def capture_layers(bench: Bench, layers: dict[str, np.ndarray], name: str) -> np.ndarray:
    """Show the M subframes of ``layers`` (per panel name, 16-bit ``(M, h, w, 3)``) one after the other, capture
    each and return the mean of the linear captures (step 2 of the module docstring); the mean's exposure is
    checked (:func:`~hwdisplay.drivers.cameras.base.check_exposure`), not each subframe's."""
    ranks = {len(a) for a in layers.values()}
    if len(ranks) != 1:
        raise InputError(f"the layers disagree on their subframes: {ranks}")
    total, raw = None, None
    for m in range(ranks.pop()):
        image = bench.capture(f"{name}-{m:02d}", {k: np.asarray(a[m], dtype=np.uint16) for k, a in layers.items()},
                              check=False)
        linear = linear_capture(bench.camera, image)
        total = linear if total is None else total + linear
        raw = image if raw is None else raw + image
    check_exposure(raw / (m + 1), bench.camera.spec, name)
    return total / (m + 1)


def front_warp(capture: np.ndarray, pose: CameraPose, spec: PanelSpec) -> tuple[np.ndarray, np.ndarray]:
    """The capture resampled onto the front panel's pixel grid (step 3 of the module docstring).

    Returns
    -------
    image, valid
        ``(height, width, 3)`` ``float64`` in the panel's frame, and ``(height, width)`` bool: the panel pixels
        the camera sees (their centre and its neighbours inside the capture).
    """
    rows, cols = np.mgrid[0 : spec.height, 0 : spec.width].astype(np.float64) + 0.5
    world = panel_mm(spec, np.stack([cols.ravel(), rows.ravel()], axis=1))
    seen = pose.project(world).reshape(spec.height, spec.width, 2).astype(np.float32)
    image = cv2.remap(np.ascontiguousarray(capture, dtype=np.float32), seen[..., 0], seen[..., 1], cv2.INTER_LINEAR,
                      borderMode=cv2.BORDER_CONSTANT, borderValue=0.0)
    h, w = capture.shape[:2]
    valid = (seen[..., 0] >= 1) & (seen[..., 0] <= w - 2) & (seen[..., 1] >= 1) & (seen[..., 1] <= h - 2)
    return image.astype(np.float64), valid


def sample_front(image: np.ndarray, at: np.ndarray) -> np.ndarray:
    """The front-frame ``image`` sampled bilinearly at front panel positions ``at`` ``(n, 2)`` (column, row;
    corners at integers), ``(n, 3)``."""
    xy = np.asarray(at, dtype=np.float64) - 0.5
    h, w = image.shape[:2]
    x0 = np.clip(np.floor(xy[:, 0]), 0, w - 2).astype(np.int64)
    y0 = np.clip(np.floor(xy[:, 1]), 0, h - 2).astype(np.int64)
    fx = np.clip(xy[:, 0] - x0, 0.0, 1.0)[:, None]
    fy = np.clip(xy[:, 1] - y0, 0.0, 1.0)[:, None]
    top = image[y0, x0] * (1 - fx) + image[y0, x0 + 1] * fx
    bottom = image[y0 + 1, x0] * (1 - fx) + image[y0 + 1, x0 + 1] * fx
    return np.asarray(top * (1 - fy) + bottom * fy, dtype=np.float64)


def fit_scale(seen: np.ndarray, target: np.ndarray, valid: np.ndarray | None = None) -> float:
    """The gain ``a = Σ c l / Σ c²`` that takes the capture ``seen`` nearest the ``target`` over the ``valid``
    entries (step 4 of the module docstring); 1 for a black capture."""
    c, t = np.asarray(seen, dtype=np.float64), np.asarray(target, dtype=np.float64)
    if valid is not None:
        c, t = c[valid], t[valid]
    energy = float(np.sum(c * c))
    return float(np.sum(c * t)) / energy if energy > 0 else 1.0


def camera_psnr(seen: np.ndarray, target: np.ndarray, valid: np.ndarray | None = None,
                peak: float = 1.0) -> tuple[float, float, np.ndarray]:
    """``(camera PSNR in dB, the fitted scale a, the error |a c - l|)`` of the capture ``seen`` against
    ``target`` over the ``valid`` entries (steps 4–5 of the module docstring); the error is 0 where invalid."""
    scale = fit_scale(seen, target, valid)
    error = np.abs(scale * np.asarray(seen, dtype=np.float64) - target)
    if valid is not None:
        error = np.where(np.reshape(valid, valid.shape + (1,) * (error.ndim - valid.ndim)), error, 0.0)
        count = int(np.count_nonzero(valid)) * (error.size // max(valid.size, 1))
    else:
        count = error.size
    if count == 0:
        raise InputError("the camera sees none of the display (check its position and profile)", field="profile")
    return psnr_from_mse(float(np.sum(error ** 2)) / count, peak), scale, error
