"""The rays of a light-field result that a camera at a known pose sees, and what the display model says of them.

A light-field result made for a prototype (``synth --prototype``, its ``geometry`` in ``result.json``,
:mod:`hwdisplay.geometry`) has its target pixels on the display plane ``z_0`` and its views as ray bundles of
slope ``-ν t`` (``ν`` the view offset, ``t`` the slope per view step; the ray of view ν through target pixel
``x`` crosses layer n at ``x + d_n ν`` with ``d_n = (z_0 - z_n) t / p``). A camera at centre ``C`` sees through
target pixel ``x`` (its centre ``P`` on the display plane, in mm) the ray ``C → P``, of slope
``s = (P_xy - C_xy) / (z_0 - C_z)``, that is of fractional view offset ``ν = -s / t`` per axis; it crosses the
front panel at ``P_xy + s (z_f - z_0)``, where the front-frame capture is sampled
(:func:`hwdisplay.camera_view.sample_front`), and layer n at ``P_xy + s (z_n - z_0)``
(:func:`covered`: whether a misplaced panel shows that layer pixel at all).

The target the camera position sees is the target light field interpolated in angle at each target pixel,
``l_cam(x) = Σ_k w_k l(x, ν_k)``, over the (up to four) lattice views ``ν_k`` around ``ν``, bilinear weights
``w_k`` (a ray outside the views' cone is not counted); the display model's prediction and its Jacobian are the
same combination of the display's rays (:meth:`CameraRays.predict`, :meth:`CameraRays.jacobian`, over
:meth:`~hwdisplay.displays.base.DisplayModel.linearize`), which is what ``refine`` updates the layers through.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from hwdisplay import operators
from hwdisplay.camera_view import CameraPose
from hwdisplay.errors import InputError
from hwdisplay.rays import RayLattice


@dataclass
class CameraRays:
    """The target pixels a camera sees and the lattice rays around each.

    Attributes
    ----------
    pixels
        ``(n,)`` flat target pixels (row-major over the target's ``shape``) inside the views' cone.
    index, weights
        ``(n, k)`` lattice rays and their interpolation weights (rows sum to 1).
    layer_px
        ``(panels, n, 2)`` where each camera ray crosses each layer, in layer pixels (column, row; corners at
        integers), front first.
    shape
        ``(height, width)`` of the target.
    """

    pixels: np.ndarray
    index: np.ndarray
    weights: np.ndarray
    layer_px: np.ndarray
    shape: tuple[int, int]

    @property
    def front_px(self) -> np.ndarray:
        """``(n, 2)``: where each camera ray crosses the front layer."""
        return self.layer_px[0]

    def subset(self, keep: np.ndarray) -> CameraRays:
        """The rays where ``keep`` ``(n,)`` is true."""
        return CameraRays(self.pixels[keep], self.index[keep], self.weights[keep], self.layer_px[:, keep], self.shape)

    def combine(self, radiance: Callable[[np.ndarray], np.ndarray]) -> np.ndarray:
        """``Σ_k w_k radiance(index_k)``, ``(n, channels)`` (``radiance``: flat ray indices → ``(m, channels)``)."""
        values = np.asarray(radiance(self.index.ravel()), dtype=np.float64)
        return np.einsum("nkc,nk->nc", values.reshape(*self.index.shape, -1), self.weights)

    def predict(self, display) -> np.ndarray:
        """What the display model shows along the camera's rays (angle-interpolated), ``(n, channels)``."""
        return self.combine(display.forward)

    def jacobian(self, display) -> operators.LinearOperator:
        """The Jacobian of :meth:`predict` at the display's current ξ: ``W J`` with ``J`` the display's
        :meth:`~hwdisplay.displays.base.DisplayModel.linearize` on the rays ``index`` and ``W`` the weights."""
        inner = display.linearize(self.index.ravel())
        n, k = self.index.shape
        channels = inner.out_shape[-1]

        def forward(x: np.ndarray) -> np.ndarray:
            return np.einsum("nkc,nk->nc", inner.forward(x).reshape(n, k, channels), self.weights)

        def adjoint(y: np.ndarray) -> np.ndarray:
            return inner.adjoint((y[:, None, :] * self.weights[..., None]).reshape(n * k, channels))

        return operators.LinearOperator(inner.in_shape, (n, channels), forward, adjoint, name="camera rays")

    def image(self, values: np.ndarray) -> np.ndarray:
        """Per-ray ``values`` ``(n, channels)`` as a target-sized image (0 where the camera sees nothing)."""
        out = np.zeros((self.shape[0] * self.shape[1], values.shape[-1]))
        out[self.pixels] = values
        return out.reshape(*self.shape, -1)


def _axis(offset: np.ndarray, views: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The two lattice views around fractional view offsets ``offset`` on an axis of ``views`` views, their
    weights and whether the offset lies inside the cone; one view: that view, weight 1, always inside."""
    if views == 1:
        zeros = np.zeros(offset.shape, dtype=np.int64)
        return np.stack([zeros, zeros], -1), np.stack([np.ones(offset.shape), np.zeros(offset.shape)], -1), \
            np.ones(offset.shape, bool)
    v = offset + (views - 1) / 2.0
    inside = (v >= 0) & (v <= views - 1)
    low = np.clip(np.floor(v), 0, views - 2).astype(np.int64)
    f = np.clip(v - low, 0.0, 1.0)
    return np.stack([low, low + 1], -1), np.stack([1 - f, f], -1), inside


def camera_rays(lattice: RayLattice, geometry: dict[str, Any], config: dict[str, Any], pose: CameraPose) -> CameraRays:
    """The rays the camera at ``pose`` sees of a light-field result (the module docstring).

    Parameters
    ----------
    lattice
        The result's lattice (one frame).
    geometry
        The result record's ``geometry`` (``synth --prototype``).
    config
        Its ``display_config`` (``margin``, ``layer_scale`` 1).
    pose
        The camera's pose in the prototype's frame.
    """
    if float(config.get("layer_scale", 1.0)) != 1.0:
        raise InputError("a result made for a prototype has one layer pixel per target pixel (layer_scale 1)")
    t, z0 = float(geometry["view_slope"]), float(geometry["viewing"]["display_plane_mm"])
    front = geometry["panels"][0]
    pitch = float(front["pixel_pitch_mm"])
    width, height = front["resolution"]
    my, mx = (int(m) for m in config["margin"])
    y, x = np.mgrid[0 : lattice.height, 0 : lattice.width]
    y, x = y.ravel(), x.ravel()
    centre = pose.centre
    px = (x + mx + 0.5 - width / 2) * pitch
    py = (y + my + 0.5 - height / 2) * pitch
    sx, sy = (px - centre[0]) / (z0 - centre[2]), (py - centre[1]) / (z0 - centre[2])
    slope = t if t > 0 else 1.0
    vx, wx, in_x = _axis(-sx / slope, lattice.views_x)
    vy, wy, in_y = _axis(-sy / slope, lattice.views_y)
    index = lattice.index(0, vy[:, :, None], vx[:, None, :], y[:, None, None], x[:, None, None]).reshape(len(x), 4)
    weights = (wy[:, :, None] * wx[:, None, :]).reshape(len(x), 4)
    layers = [np.stack([(px + sx * (float(q["position_mm"]) - z0)) / pitch + width / 2,
                        (py + sy * (float(q["position_mm"]) - z0)) / pitch + height / 2], -1)
              for q in geometry["panels"]]
    rays = CameraRays(y * lattice.width + x, index, weights, np.stack(layers), (lattice.height, lattice.width))
    return rays.subset(in_x & in_y)


def covered(rays: CameraRays, prototype) -> np.ndarray:
    """``(n,)``: whether every panel shows the layer pixel each camera ray crosses: a panel whose calibration's
    homography ``H`` (panel pixel → layer pixel) is not the identity shows layer pixel ``q`` at panel pixel
    ``H⁻¹ q``, and a misplaced panel does not reach the layer's edge (it shows black there, what no profile can
    mend); a ray that crosses such a pixel (within one pixel of the panel's edge) is not counted."""
    keep = np.ones(rays.pixels.shape, bool)
    for n, spec in enumerate(prototype.panels):
        if spec.calibration.identity_warp:
            continue
        q = np.c_[rays.layer_px[n], np.ones(len(keep))] @ np.linalg.inv(spec.calibration.homography).T
        p = q[:, :2] / q[:, 2:]
        keep &= (p[:, 0] >= 1) & (p[:, 0] <= spec.width - 1) & (p[:, 1] >= 1) & (p[:, 1] <= spec.height - 1)
    return keep
