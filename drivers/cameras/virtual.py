"""``virtual:RIG.toml``: the virtual rig's camera (``hwdisplay/rig.py``) looking at the virtual panel.

It brings its own panels (:meth:`VirtualCamera.output`: a :class:`~hwdisplay.drivers.panels.VirtualOutput`
on simulated time), and each capture renders what those panels scanned out through the rig's physical
panels (:mod:`hwdisplay.drivers.cameras.render`), with noise drawn from the rig's seed and the capture's
number, so a run is reproducible.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from hwdisplay.drivers.cameras.base import Camera
from hwdisplay.drivers.cameras.render import CameraRenderer, record, rig_intrinsics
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

    def open(self) -> None:
        """Nothing to reach: the rig was read when the camera was made."""

    def output(self, prototype: Prototype, slots: int) -> PanelOutput:
        """The virtual panels this camera looks at (simulated vblanks: no waiting)."""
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

    def radiance(self) -> np.ndarray:
        """The noiseless light on the sensor for what the panels show now, ``(height, width, 3)``."""
        if self.renderer is None or self._scanned is None:
            raise DeviceError(f"camera {self.spec}: sees no panels (show a pattern on its output first)")
        return self.renderer.radiance(self.renderer.transmittances(self._scanned))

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
