"""What the virtual rig's camera records: the light through the physical panels (``shaders/camera.frag``), then
the sensor (exposure, noise, black level, response, quantisation).

The panels' transmittances come from what the virtual panel scanned out, decoded with each panel's *true*
response (the rig's ``gamma``, ``leakage``; :func:`panel_transmittance`), and the rig's ``scatter_sigma_px``
blurs each panel behind the front one in its own pixel frame (a diffuser between the layers). The camera
renders ``supersample``² rays per pixel, each at a random point of its cell of the pixel (stratified, fixed by
the rig's seed), averaged: a pixel integrates its footprint, and an edge is not snapped to the cells' grid.
"""

from __future__ import annotations

import cv2
import moderngl
import numpy as np
from hwdisplay.drivers.cameras.base import Intrinsics
from hwdisplay.drivers.prototype import Prototype

from hwdisplay import shaders
from hwdisplay.errors import InputError
from hwdisplay.rig import Rig, RigCamera

MAX_PANELS = 8


def rig_intrinsics(camera: RigCamera) -> Intrinsics:
    """The rig camera's ``K`` and distortion."""
    return Intrinsics(camera.matrix, np.asarray(camera.distortion, dtype=np.float64))


def panel_transmittance(scanned: np.ndarray, levels: int, gamma: float, leakage: float) -> np.ndarray:
    """What a panel of ``levels`` (2^b - 1) passes for its 8-bit scan-out: ``T = ℓ + (1 - ℓ) drive^γ``."""
    q = np.rint(np.asarray(scanned, dtype=np.float32) * (levels / 255.0))
    return (leakage + (1.0 - leakage) * (q / levels) ** gamma).astype(np.float32)


def record(radiance: np.ndarray, camera: RigCamera, rng: np.random.Generator, exposure: float) -> np.ndarray:
    """The sensor: the lens blur (``blur_px``), then the signal ``s = exposure · radiance`` with shot noise
    (σ = ``shot_noise`` √s) and read noise, plus the black level, through the response ``v = s^(1/γ)``,
    quantised to ``bit_depth``; ``float32`` in [0, 1]."""
    if camera.blur_px > 0:
        radiance = cv2.GaussianBlur(radiance, (0, 0), camera.blur_px, borderType=cv2.BORDER_REPLICATE)
    s = exposure * radiance.astype(np.float64)
    sigma = np.sqrt(camera.read_noise ** 2 + camera.shot_noise ** 2 * np.maximum(s, 0.0))
    s = np.clip(s + sigma * rng.standard_normal(s.shape) + camera.black_level, 0.0, 1.0)
    top = (1 << camera.bit_depth) - 1
    return (np.rint(s ** (1.0 / camera.response_gamma) * top) / top).astype(np.float32)


def corner_rays(camera: RigCamera) -> np.ndarray:
    """The undistorted normalised coordinates ``(x', y')`` of the camera's pixel corners, ``(height + 1, width +
    1, 2)`` float32 (the shader interpolates them for its rays)."""
    width, height = camera.resolution
    cy, cx = np.mgrid[0 : height + 1, 0 : width + 1].astype(np.float64) - 0.5
    return rig_intrinsics(camera).normalise(np.stack([cx, cy], axis=-1)).astype(np.float32)


class CameraRenderer:
    """The radiance the rig's camera sees of the prototype's panels, on a GL context (``shaders/camera.frag``).

    Parameters
    ----------
    ctx
        The context (the virtual panel's).
    rig
        The camera and the truth (misplacement M per panel).
    prototype
        The panels: ``position_mm`` and ``pixel_pitch_mm`` are required.
    """

    def __init__(self, ctx: moderngl.Context, rig: Rig, prototype: Prototype) -> None:
        panels = prototype.panels
        missing = [p.name for p in panels if p.position_mm is None or p.pixel_pitch_mm is None]
        if missing or len(panels) > MAX_PANELS:
            raise InputError(f"{prototype.source or 'prototype'}: the virtual camera needs position_mm and "
                             f"pixel_pitch_mm of every panel (missing for {', '.join(missing)}) and at most "
                             f"{MAX_PANELS} panels")
        self.ctx, self.rig, self.prototype = ctx, rig, prototype
        cam = rig.camera
        self._owned: list = []
        rays = np.ascontiguousarray(corner_rays(cam))
        self.rays = self._own(ctx.texture((cam.resolution[0] + 1, cam.resolution[1] + 1), 2, rays.tobytes(),
                                          dtype="f4"))
        self.size = (max(p.width for p in panels), max(p.height for p in panels))
        self.panels = self._own(ctx.texture_array((*self.size, len(panels)), 3, dtype="f4"))
        for texture in (self.rays, self.panels):
            texture.filter = (moderngl.NEAREST, moderngl.NEAREST)
        self.program = self._own(ctx.program(vertex_shader=shaders.source("panel.vert"),
                                             fragment_shader=shaders.source("camera.frag")))
        self.vao = self._own(ctx.vertex_array(self.program, []))
        colour = self._own(ctx.texture(cam.resolution, 4, dtype="f4"))
        self.fbo = self._own(ctx.framebuffer(color_attachments=[colour]))
        self._uniforms()

    def _own(self, obj):
        self._owned.append(obj)
        return obj

    def _uniforms(self) -> None:
        p, panels, pad = self.program, self.prototype.panels, MAX_PANELS - len(self.prototype.panels)
        p["corners"], p["panels"], p["panel_count"] = 0, 1, len(panels)
        p["supersample"], p["seed"] = self.rig.camera.supersample, self.rig.camera.seed % (1 << 32)
        p["plane_z"] = tuple(float(q.position_mm) for q in panels) + (0.0,) * pad
        p["pitch"] = tuple(float(q.pixel_pitch_mm) for q in panels) + (1.0,) * pad
        p["size"] = [(float(q.width), float(q.height)) for q in panels] + [(1.0, 1.0)] * pad
        unplace = [np.linalg.inv(self.rig.truth(q.name).misplacement(q.resolution)) for q in panels]
        unplace += [np.eye(3)] * pad
        p["unplace"].write(np.ascontiguousarray(np.stack([m.T for m in unplace]), dtype=np.float32).tobytes())
        p["to_world"].write(np.ascontiguousarray(self.rig.camera.rotation, dtype=np.float32).tobytes())  # (Rᵀ)ᵀ
        p["centre"] = tuple(float(c) for c in self.rig.camera.position_mm)
        p["behind"] = (1.0, 1.0, 1.0)

    def radiance(self, transmittance: dict[str, np.ndarray]) -> np.ndarray:
        """The light reaching each camera pixel, ``(height, width, 3)`` float32 (1: a fully open stack), for
        each panel's transmittance (by name, ``(panel height, panel width, 3)``, rows from the top)."""
        for n, spec in enumerate(self.prototype.panels):
            layer = np.ascontiguousarray(transmittance[spec.name], dtype=np.float32)
            self.panels.write(layer.tobytes(), viewport=(0, 0, n, spec.width, spec.height, 1))
        self.fbo.use()
        self.rays.use(0)
        self.panels.use(1)
        self.vao.render(moderngl.TRIANGLES, vertices=3)
        w, h = self.fbo.size
        data = np.frombuffer(self.fbo.read(components=4, dtype="f4"), dtype=np.float32)  # RGBA reads fastest
        return data.reshape(h, w, 4)[..., :3]

    def transmittances(self, scanned: dict[str, np.ndarray], backlight: np.ndarray | None = None
                       ) -> dict[str, np.ndarray]:
        """Each panel's true transmittance for its scan-out, the panels behind the front one blurred by the
        rig's ``scatter_sigma_px``; an HDR prototype's LCD times the light ``backlight`` ``(height, width)``
        behind it (:mod:`~hwdisplay.drivers.cameras.rig_backlight`; ``None``: lit uniformly)."""
        out = {}
        for n, spec in enumerate(self.prototype.panels):
            t = panel_transmittance(scanned[spec.name], (1 << spec.bit_depth) - 1, self.rig.truth(spec.name).gamma,
                                    self.rig.leakage)
            if n > 0 and self.rig.scatter_sigma_px > 0:
                t = cv2.GaussianBlur(t, (0, 0), self.rig.scatter_sigma_px, borderType=cv2.BORDER_REPLICATE)
            if backlight is not None and spec.name == self.prototype.backlight.lcd:
                t = t * backlight[..., None]
            out[spec.name] = t
        return out

    def release(self) -> None:
        """Free the GL objects."""
        for obj in reversed(self._owned):
            obj.release()
        self._owned = []
