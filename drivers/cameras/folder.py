"""A tethered still camera through a folder: patterns written out, captures read back under the same names.

For pattern ``NAME`` the camera writes what each panel shows to ``DIR/patterns/NAME/PANEL.png`` (16-bit
levels) and waits for ``DIR/captures/NAME.png`` (or ``.tif``, ``.tiff``, ``.jpg``, ``.jpeg``), which a person
or a tethering tool puts there; with ``capture_command`` it runs the command itself, ``{path}`` replaced by
``DIR/captures/NAME.png`` (e.g. ``gphoto2 --capture-image-and-download --filename {path}``). A capture
left from an earlier run is removed when its pattern is shown.
"""

from __future__ import annotations

import shlex
import subprocess
import time
from pathlib import Path

import cv2
import numpy as np
from hwdisplay.drivers.cameras.base import Camera, Intrinsics, as_float_rgb

from hwdisplay.errors import DeviceError
from hwdisplay.io.png import write_png_levels

CAPTURE_SUFFIXES = (".png", ".tif", ".tiff", ".jpg", ".jpeg")


class FolderCamera(Camera):
    """Captures that arrive as files in ``folder/captures/``.

    Parameters
    ----------
    folder
        ``DIR``; ``patterns/`` and ``captures/`` are made in it.
    capture_command
        A command line run for each capture, ``{path}`` replaced by the file it must write; ``None``: wait for
        the file.
    timeout_s
        How long to wait for a capture (and for the command).
    poll_s
        How often to look for it.
    intrinsics
        ``K`` and distortion if the camera was calibrated beforehand.
    """

    def __init__(self, folder: str | Path, capture_command: str | None = None, timeout_s: float = 120.0,
                 poll_s: float = 0.05, intrinsics: Intrinsics | None = None) -> None:
        self.folder = Path(folder)
        self.spec, self.command, self.timeout_s, self.poll_s = f"folder:{folder}", capture_command, timeout_s, poll_s
        self.intrinsics = intrinsics
        if capture_command is not None and "{path}" not in capture_command:
            raise DeviceError(f"camera {self.spec}: capture_command {capture_command!r} has no {{path}} to write "
                              "the capture to", field="capture_command")

    @property
    def patterns(self) -> Path:
        """``DIR/patterns``."""
        return self.folder / "patterns"

    @property
    def captures(self) -> Path:
        """``DIR/captures``."""
        return self.folder / "captures"

    def open(self) -> None:
        """Make ``patterns/`` and ``captures/``; ``DeviceError`` if the folder cannot be written."""
        try:
            self.patterns.mkdir(parents=True, exist_ok=True)
            self.captures.mkdir(parents=True, exist_ok=True)
        except OSError as error:
            raise DeviceError(f"camera {self.spec}: cannot be opened ({error.strerror}: {error.filename})") from None

    def shown(self, name: str, images: dict[str, np.ndarray], presented: object) -> None:
        """Write the pattern's panel images and remove any capture of ``name`` left from before."""
        for path in self._candidates(name):
            path.unlink(missing_ok=True)
        folder = self.patterns / name
        folder.mkdir(parents=True, exist_ok=True)
        for panel, image in images.items():
            write_png_levels(folder / f"{panel}.png", np.asarray(image, dtype=np.uint16), linear=True)

    def _candidates(self, name: str) -> list[Path]:
        return [self.captures / f"{name}{suffix}" for suffix in CAPTURE_SUFFIXES]

    def _run(self, path: Path) -> None:
        command = self.command.replace("{path}", shlex.quote(str(path)))
        try:
            done = subprocess.run(command, shell=True, capture_output=True, text=True, timeout=self.timeout_s)
        except subprocess.TimeoutExpired:
            raise DeviceError(f"camera {self.spec}: capture command {command!r} still running after "
                              f"{self.timeout_s:g} s (no {path})") from None
        if done.returncode != 0:
            last = (done.stderr.strip().splitlines() or [""])[-1]
            raise DeviceError(f"camera {self.spec}: capture command {command!r} failed with status "
                              f"{done.returncode}: {last}")

    def grab(self, name: str) -> np.ndarray:
        """Run the command (if any), then wait for ``captures/NAME.*`` and read it."""
        path = self.captures / f"{name}.png"
        if self.command is not None:
            self._run(path)
        deadline = time.monotonic() + self.timeout_s
        while True:
            found = [p for p in self._candidates(name) if p.is_file() and p.stat().st_size > 0]
            if found:
                frame = cv2.imread(str(found[0]), cv2.IMREAD_UNCHANGED | cv2.IMREAD_ANYDEPTH)
                if frame is not None:
                    return as_float_rgb(frame, f"camera {self.spec}: {found[0]}")
            if time.monotonic() >= deadline:
                break
            time.sleep(self.poll_s)
        if found:
            raise DeviceError(f"camera {self.spec}: capture {found[0]} is not a readable image")
        raise DeviceError(f"camera {self.spec}: timed out after {self.timeout_s:g} s waiting for the capture {path} "
                          f"(of the pattern in {self.patterns / name})")
