"""A USB (UVC) camera through ``cv2.VideoCapture``: auto-exposure off, warm-up frames dropped, frames averaged."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import cv2
import numpy as np
from hwdisplay.drivers.cameras.base import Camera, Intrinsics, as_float_rgb

from hwdisplay.errors import DeviceError

#: ``CAP_PROP_AUTO_EXPOSURE`` for manual exposure on V4L2 (3 is aperture priority, the usual default).
V4L2_MANUAL_EXPOSURE = 1


class UvcCamera(Camera):
    """Camera ``index`` of ``cv2.VideoCapture``.

    Parameters
    ----------
    index
        The device index (``/dev/videoN``).
    frames
        Frames averaged per capture (less noise).
    warmup
        Frames dropped before each capture: the buffered ones that still show the previous pattern, and the
        exposure settling.
    exposure
        ``CAP_PROP_EXPOSURE`` to set (driver units, e.g. 100 µs steps on V4L2), or ``None`` to keep it.
    intrinsics
        ``K`` and distortion if the camera was calibrated beforehand.
    capture
        Makes the capture object from the index (``cv2.VideoCapture``; tests pass a fake).
    """

    def __init__(self, index: int, frames: int = 8, warmup: int = 5, exposure: float | None = None,
                 intrinsics: Intrinsics | None = None, capture: Callable[[int], Any] = cv2.VideoCapture) -> None:
        self.index, self.frames, self.warmup, self._exposure = index, max(1, frames), max(0, warmup), exposure
        self.spec, self.intrinsics, self._factory = f"uvc:{index}", intrinsics, capture
        self._capture: Any = None

    @property
    def exposure(self) -> float | None:
        """``CAP_PROP_EXPOSURE`` (driver units): the one set, else the device's own once open, else ``None``."""
        if self._exposure is None and self._capture is not None:
            value = float(self._capture.get(cv2.CAP_PROP_EXPOSURE))
            return value if value > 0 else None
        return self._exposure

    @exposure.setter
    def exposure(self, value: float | None) -> None:
        """Set the exposure (on the device at once, if it is open)."""
        self._exposure = value
        if value is not None and self._capture is not None:
            self._capture.set(cv2.CAP_PROP_EXPOSURE, float(value))

    def open(self) -> None:
        """Open the device and switch auto-exposure (and auto white balance) off."""
        capture = self._factory(self.index)
        if capture is None or not capture.isOpened():
            raise DeviceError(f"camera {self.spec}: cannot be opened (is it connected and free? "
                              "`v4l2-ctl --list-devices` lists the cameras)")
        self._capture = capture
        capture.set(cv2.CAP_PROP_AUTO_EXPOSURE, V4L2_MANUAL_EXPOSURE)
        capture.set(cv2.CAP_PROP_AUTO_WB, 0)
        if self._exposure is not None:
            capture.set(cv2.CAP_PROP_EXPOSURE, float(self._exposure))

    def close(self) -> None:
        """Release the device."""
        if self._capture is not None:
            self._capture.release()
            self._capture = None

    def _frame(self, name: str) -> np.ndarray:
        ok, frame = self._capture.read()
        if not ok or frame is None:
            raise DeviceError(f"camera {self.spec}: no frame while capturing {name!r} (unplugged?)")
        return frame

    def grab(self, name: str) -> np.ndarray:
        """Drop ``warmup`` frames, then average ``frames`` frames."""
        if self._capture is None:
            raise DeviceError(f"camera {self.spec}: not open")
        for _ in range(self.warmup):
            self._frame(name)
        total = None
        for _ in range(self.frames):
            frame = as_float_rgb(self._frame(name), f"camera {self.spec}")
            if total is not None and frame.shape != total.shape:
                raise DeviceError(f"camera {self.spec}: frame size changed while capturing {name!r}")
            total = frame.astype(np.float64) if total is None else total + frame
        return (total / self.frames).astype(np.float32)
