"""The camera interface of hardware-in-the-loop calibration: open, capture a shown pattern, close.

A camera's capture is an RGB image of ``float32`` in [0, 1] (full scale of its sensor's values); a camera
whose response is not linear has it removed by the calibration's response step, not here. Every capture is
checked for its exposure (:func:`check_exposure`): a saturated or a dark one is an :class:`ExposureError`,
one line that says which way to change the exposure.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass
from typing import TYPE_CHECKING

import cv2
import numpy as np

from hwdisplay.errors import DeviceError

if TYPE_CHECKING:
    from hwdisplay.drivers.panels import PanelOutput, Presented
    from hwdisplay.drivers.prototype import Prototype

#: A pixel at or above this fraction of full scale is saturated.
SATURATED_LEVEL = 0.995
#: More than this fraction of saturated pixels makes a capture saturated.
SATURATED_FRACTION = 0.002
#: A capture whose brightest pixels (the 99.5th percentile) stay below this fraction of full scale is dark.
DARK_LEVEL = 0.05
_UNDISTORT_CRITERIA = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-12)


class ExposureError(DeviceError):
    """A capture that is saturated or too dark to measure; the message says which way to change the exposure."""


@dataclass(frozen=True)
class Intrinsics:
    """A camera's intrinsic matrix ``K`` (3×3) and OpenCV distortion coefficients (k1, k2, p1, p2[, k3])."""

    matrix: np.ndarray
    distortion: np.ndarray

    def normalise(self, points: np.ndarray) -> np.ndarray:
        """Undistorted normalised image coordinates ``(x', y')`` of pixel positions ``points`` (..., 2), pixel
        centres at integers (the inverse of ``cv2.projectPoints``, iterated to 1e-12)."""
        flat = np.ascontiguousarray(np.reshape(points, (-1, 1, 2)), dtype=np.float64)
        out = cv2.undistortPoints(flat, self.matrix, self.distortion, criteria=_UNDISTORT_CRITERIA)
        return out.reshape(np.shape(points))


def check_exposure(image: np.ndarray, camera: str, name: str) -> None:
    """Raise :class:`ExposureError` if the capture ``name`` of ``camera`` is saturated or too dark.

    Saturated: more than :data:`SATURATED_FRACTION` of the pixels have a channel at or above
    :data:`SATURATED_LEVEL` of full scale. Dark: the 99.5th percentile of the brightest channel is below
    :data:`DARK_LEVEL`.
    """
    brightest = np.max(image, axis=-1) if image.ndim == 3 else image
    saturated = float(np.mean(brightest >= SATURATED_LEVEL))
    if saturated > SATURATED_FRACTION:
        raise ExposureError(f"camera {camera}: capture {name!r} is saturated ({100 * saturated:.1f} % of the pixels "
                            "at full scale): decrease the exposure (shorter time, smaller aperture or lower gain)")
    top = float(np.percentile(brightest, 99.5))
    if top < DARK_LEVEL:
        raise ExposureError(f"camera {camera}: capture {name!r} is too dark (its brightest pixels at "
                            f"{100 * top:.1f} % of full scale): increase the exposure (longer time, larger aperture "
                            "or higher gain)")


def as_float_rgb(frame: np.ndarray, where: str) -> np.ndarray:
    """A camera frame (OpenCV's BGR or BGRA, or grey; 8-, 16-bit or float) as RGB ``float32`` in [0, 1]."""
    frame = np.asarray(frame)
    if frame.ndim == 2:
        frame = frame[..., None]
    if frame.ndim != 3 or frame.shape[2] not in (1, 3, 4):
        raise DeviceError(f"{where}: not an image (shape {frame.shape})")
    if frame.shape[2] == 1:
        frame = np.repeat(frame, 3, axis=2)
    rgb = frame[..., 2::-1]
    if np.issubdtype(rgb.dtype, np.integer):
        return rgb.astype(np.float32) / np.float32(np.iinfo(rgb.dtype).max)
    return np.clip(rgb, 0.0, 1.0).astype(np.float32)


class Camera(ABC):
    """A camera that captures what the panels show.

    Use as a context manager, or :meth:`open` / :meth:`close`. :meth:`open` raises ``DeviceError`` if the
    camera cannot be reached, so nothing is shown on the panels for a camera that is not there.

    Attributes
    ----------
    spec
        How the camera was named (``uvc:0``, ``folder:DIR``, ``virtual:RIG.toml``).
    intrinsics
        ``K`` and distortion where known (a virtual camera, a camera calibrated beforehand), else ``None``.
    """

    spec: str = "camera"
    intrinsics: Intrinsics | None = None

    @abstractmethod
    def open(self) -> None:
        """Reach the camera; ``DeviceError`` if it cannot be opened."""

    def close(self) -> None:
        """Release the camera; safe to call twice."""
        return None

    def output(self, prototype: Prototype, slots: int) -> PanelOutput | None:
        """The panels this camera looks at, if the camera brings its own (the virtual rig), else ``None``."""
        return None

    def shown(self, name: str, images: dict[str, np.ndarray], presented: Presented) -> None:
        """Called once the pattern ``name`` is on the panels (``images``: 16-bit levels per panel name)."""
        return None

    def lit(self, levels: np.ndarray) -> None:
        """Called once the LED backlight latched ``levels`` ``(K,)`` (HDR prototypes; the virtual rig lights its
        LCD with them, a real camera just sees them)."""
        return None

    @abstractmethod
    def grab(self, name: str) -> np.ndarray:
        """The raw capture of pattern ``name``: RGB ``float32`` in [0, 1], not checked."""

    def capture(self, name: str, check: bool = True) -> np.ndarray:
        """Capture pattern ``name`` (RGB ``float32`` in [0, 1]); with ``check``, an :class:`ExposureError` if it
        is saturated or dark."""
        image = self.grab(name)
        if check:
            check_exposure(image, self.spec, name)
        return image

    def __enter__(self) -> Camera:
        self.open()
        return self

    def __exit__(self, *exc) -> None:
        self.close()
