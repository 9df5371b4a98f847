"""A capture seen in a panel's own pixel frame: each panel pixel's centre traced to where the camera sees it.

The geometry step's pose and the panel's fitted ``M`` (:func:`~hwdisplay.calibrate.geometry.project`) give,
for every pixel centre of the panel, its camera pixel; the capture is resampled there (bilinear,
``cv2.remap``; camera pixel centres at integers). The camera's distortion is undone on the way, as
``project`` distorts. For a panel behind the front one this is its physical pixel frame (where its own pixel
p is seen), for the front panel the layer's frame (its ``M`` the identity within the detection noise).
"""

from __future__ import annotations

import cv2
import numpy as np

from hwdisplay.calibrate.geometry import GeometryResult, project
from hwdisplay.drivers.prototype import PanelSpec


def panel_maps(spec: PanelSpec, geometry: GeometryResult) -> tuple[np.ndarray, np.ndarray]:
    """The camera pixel ``(x, y)`` of each pixel centre of panel ``spec``: two ``(height, width)`` float32 maps."""
    yy, xx = np.mgrid[0 : spec.height, 0 : spec.width].astype(np.float64) + 0.5  # centres, corners at integers
    seen = project(spec, geometry, np.stack([xx.ravel(), yy.ravel()], axis=1))
    return (seen[:, 0].reshape(spec.height, spec.width).astype(np.float32),
            seen[:, 1].reshape(spec.height, spec.width).astype(np.float32))


def to_panel(capture: np.ndarray, maps: tuple[np.ndarray, np.ndarray]) -> np.ndarray:
    """``capture`` ``(h, w, C)`` resampled at the panel's pixel centres (:func:`panel_maps`), ``(height,
    width, C)`` float32; a pixel seen outside the image is NaN."""
    out = cv2.remap(np.ascontiguousarray(capture, dtype=np.float32), maps[0], maps[1], cv2.INTER_LINEAR,
                    borderMode=cv2.BORDER_CONSTANT, borderValue=(np.nan,) * 4)
    return out.reshape(maps[0].shape + capture.shape[2:])
