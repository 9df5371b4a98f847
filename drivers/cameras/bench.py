"""A prototype's panels and a camera together: show a pattern on every panel, capture it.

The camera is opened first, so a camera that cannot be reached is a ``DeviceError`` before any pattern is
shown; the panels are the camera's own (the virtual rig), else the live panels (or the virtual panel).
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
from hwdisplay.drivers.cameras.base import Camera
from hwdisplay.drivers.panels import LiveOutput, PanelOutput, VirtualOutput
from hwdisplay.drivers.prototype import Prototype

from hwdisplay.io.png import write_png_levels


class Bench:
    """Patterns on the panels of ``prototype``, captured by ``camera``; a context manager.

    Parameters
    ----------
    prototype
        The panels (as given: the calibration step passes one with identity calibration).
    camera
        The camera (not yet opened).
    virtual
        Show the patterns on the virtual panel when the camera brings no panels of its own.
    settle_s
        Wait after each flip before capturing (an LCD's response time); not on the virtual panel.
    keep
        A folder to write every capture to, as ``NAME.png`` (16-bit linear), or ``None``.
    """

    def __init__(self, prototype: Prototype, camera: Camera, virtual: bool = False, settle_s: float = 0.2,
                 keep: Path | None = None) -> None:
        self.prototype, self.camera, self.virtual, self.settle_s, self.keep = prototype, camera, virtual, settle_s, keep
        self.output: PanelOutput | None = None
        self.captures = 0
        #: The LED driver of an HDR prototype (:func:`~hwdisplay.hdr_play.open_backlight`), set by the caller;
        #: ``None``: a virtual backlight (the levels only told to the camera).
        self.driver = None

    def open(self) -> Bench:
        """Open the camera, then the panels."""
        self.camera.open()
        try:
            self.output = self.camera.output(self.prototype, 1)
            if self.output is None:
                self.output = (VirtualOutput if self.virtual else LiveOutput)(self.prototype, 1)
            else:
                self.settle_s = 0.0
        except BaseException:
            self.camera.close()
            raise
        return self

    def capture(self, name: str, images: dict[str, np.ndarray], check: bool = True,
                leds: np.ndarray | None = None) -> np.ndarray:
        """Show ``images`` (16-bit levels per panel name) and, for an HDR prototype, latch the LED levels
        ``leds`` ``(K,)`` (on :attr:`driver`, and told to the camera), then capture pattern ``name`` (RGB
        float32)."""
        if leds is not None:
            if self.driver is not None:
                self.driver.submit(np.asarray(leds, dtype=np.float64))
            self.camera.lit(leds)
        self.output.upload(0, (name, self.captures), images)
        self.output.show(0)
        presented = self.output.flip()
        if self.settle_s > 0:
            time.sleep(self.settle_s)
        self.camera.shown(name, images, presented)
        self.captures += 1
        image = self.camera.capture(name, check=check)
        if self.keep is not None:
            self.keep.mkdir(parents=True, exist_ok=True)
            levels = np.rint(np.clip(image, 0.0, 1.0) * 65535).astype(np.uint16)
            write_png_levels(self.keep / f"{name}.png", levels, linear=True)
        return image

    def close(self) -> None:
        """Close the camera and the panels."""
        try:
            self.camera.close()
        finally:
            if self.output is not None:
                self.output.close()
                self.output = None

    def __enter__(self) -> Bench:
        return self.open()

    def __exit__(self, *exc) -> None:
        self.close()
