"""``virtual:RIG.toml``: the virtual rig's camera (``hwdisplay/rig.py``) looking at the virtual panel.

It brings its own panels (:meth:`VirtualCamera.output`: a :class:`~hwdisplay.drivers.panels.VirtualOutput`
on simulated time), and each capture renders what those panels scanned out through the rig's physical
panels (:mod:`hwdisplay.drivers.cameras.render`), with noise drawn from the rig's seed and the capture's
number, so a run is reproducible.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
from hwdisplay.drivers.cameras.base import Camera
from hwdisplay.drivers.cameras.render import CameraRenderer, record, rig_intrinsics
from hwdisplay.drivers.cameras.rig_backlight import RigBacklight
from hwdisplay.drivers.panels import PanelOutput, Presented, VirtualOutput
from hwdisplay.drivers.prototype import Prototype
from hwdisplay.drivers.timing import VblankClock

from hwdisplay.errors import DeviceError
from hwdisplay.rig import Rig, load_rig


class VirtualCamera(Camera):
    """The camera of a virtual rig.

    Parameters
    ----------
    rig
        The rig, or the path of its TOML file.

    Attributes
    ----------
    exposure
        The signal of a fully open stack (the rig's ``exposure``; change it to bracket).
    """

    def __init__(self, rig: Rig | str | Path) -> None:
        self.rig = rig if isinstance(rig, Rig) else load_rig(rig)
        self.spec = f"virtual:{self.rig.source or 'rig'}"
        self.intrinsics = rig_intrinsics(self.rig.camera)
        self.exposure = self.rig.camera.exposure
        self.renderer: CameraRenderer | None = None
        self._scanned: dict[str, np.ndarray] | None = None
        self._captures = 0
        #: The HDR prototype's true backlight (``None``: the rear panel lit uniformly) and the LED levels the
        #: virtual LED driver latched (``None``: none yet, the LCD lit uniformly).
        self.backlight: RigBacklight | None = None
        self.leds: np.ndarray | None = None

    def open(self) -> None:
        """Nothing to reach: the rig was read when the camera was made."""

    def move(self, position_mm, look_at_mm=None) -> None:
        """Put the camera's centre at ``position_mm`` (mm, the rig's frame), looking at ``look_at_mm`` (default:
        where it looks now); the panels it sees stay (``hwdisplay refine``'s camera positions)."""
        look_at = self.rig.camera.look_at_mm if look_at_mm is None else look_at_mm
        position, look_at = tuple(float(v) for v in position_mm), tuple(float(v) for v in look_at)
        if len(position) != 3 or position[2] >= 0 or np.allclose(position, look_at):
            raise DeviceError(f"camera {self.spec}: position {list(position)} mm must be in front of the panels "
                              f"(z < 0) and differ from where it looks, {list(look_at)}")
        self.rig = dataclasses.replace(self.rig, camera=dataclasses.replace(self.rig.camera, position_mm=position,
                                                                            look_at_mm=look_at))
        if self.renderer is not None:
            self.renderer.rig = self.rig
            self.renderer._uniforms()

    def output(self, prototype: Prototype, slots: int) -> PanelOutput:
        """The virtual panels this camera looks at (simulated vblanks: no waiting)."""
        self.backlight = RigBacklight(self.rig, prototype) if prototype.backlight is not None else None
        out = VirtualOutput(prototype, slots, clock=VblankClock(prototype.refresh_hz, realtime=False))
        try:
            self.renderer = CameraRenderer(out.gl.ctx, self.rig, prototype)
        except BaseException:
            out.close()
            raise
        return out

    def shown(self, name: str, images: dict[str, np.ndarray], presented: Presented) -> None:
        """Remember what the panels scanned out."""
        self._scanned = presented.scanned

    def lit(self, levels: np.ndarray) -> None:
        """The virtual LED driver latched ``levels`` ``(K,)``: from now on they light the LCD."""
        self.leds = np.asarray(levels, dtype=np.float64).copy()

    def radiance(self) -> np.ndarray:
        """The noiseless light on the sensor for what the panels show now, ``(height, width, 3)``."""
        if self.renderer is None or self._scanned is None:
            raise DeviceError(f"camera {self.spec}: sees no panels (show a pattern on its output first)")
        behind = None
        if self.backlight is not None and self.leds is not None:
            behind = self.backlight.image(self.leds)
        return self.renderer.radiance(self.renderer.transmittances(self._scanned, behind))

    def grab(self, name: str) -> np.ndarray:
        """Render and record the capture (the noise of capture k drawn from ``[seed, k]``)."""
        rng = np.random.default_rng([self.rig.camera.seed, self._captures])
        self._captures += 1
        return record(self.radiance(), self.rig.camera, rng, self.exposure)

    def close(self) -> None:
        """Free the renderer (its panels are closed by whoever opened them)."""
        if self.renderer is not None:
            self.renderer.release()
            self.renderer = None
