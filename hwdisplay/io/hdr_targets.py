"""HDR targets (Sec. 5.4): read, exposed into display units, resized, and seen as a scene by the synthesis loop.

- Targets: an EXR file, several EXR files (the frames of an animation, in order), a folder of numbered
  EXR frames, or a built-in
  (``builtin:hdr``, ``builtin:comet``); a PNG too, with a warning when it has 8 bits (no high dynamic range
  to reproduce). Values must be finite and non-negative (a clear error names the file otherwise; negatives
  within :data:`~hwdisplay.io.images.NEGATIVE_TOLERANCE` of the median, the noise of lossy compression
  and colour transforms, are clamped to zero with one warning). They are brought into display units
  (1 = full white) by ``exposure``: by default the
  99th percentile luminance of the first frame maps to full white; what lies above clips, and the share of
  clipped pixels is reported.
- :class:`TargetScene`: the frames as one scene of a single view each, whose frames the synthesis loop
  solves (:class:`~hwdisplay.frame_sequence.FrameScene`).
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from hwdisplay.displays.hdr import luminance
from hwdisplay.errors import FieldWarning, InputError
from hwdisplay.io.images import check_finite_nonnegative, read_exr, read_png, read_png_levels
from hwdisplay.io.numbered import numbered
from hwdisplay.rays import RayLattice
from hwdisplay.scenes.base import Scene

#: Luminance quantile of the first frame that the automatic exposure maps to full white.
EXPOSURE_QUANTILE = 0.99


@dataclass
class HDRTarget:
    """Frames ``(F, H, W, C)`` in display units, the exposure that took them there, and their name."""

    frames: np.ndarray
    exposure: float
    name: str
    clipped: float = 0.0


def open_hdr_target(specs: list[str], exposure: float | None = None) -> HDRTarget:
    """Read and expose an HDR target (see the module docstring): EXR paths in frame order, or one built-in."""
    from urllib.parse import parse_qsl

    from hwdisplay.scenes.hdr import open_hdr_builtin

    if not specs:
        raise InputError("no HDR target given")
    if len(specs) == 1 and specs[0].startswith("builtin:"):
        path, _, query = specs[0].partition("?")
        raw = open_hdr_builtin(path[len("builtin:"):], dict(parse_qsl(query)), specs[0])
        name = specs[0]
    else:
        if len(specs) == 1 and Path(specs[0]).is_dir():
            specs = numbered_exrs(Path(specs[0]))
        images = []
        for spec in specs:
            file = Path(spec)
            if file.suffix.lower() not in (".exr", ".png"):
                raise InputError(f"{spec}: an HDR target must be an OpenEXR file (linear values) or a PNG")
            if not file.is_file():
                raise InputError(f"{spec}: no such file")
            if file.suffix.lower() == ".png":
                image = _read_png_target(file)
            else:
                image = read_exr(file)
                check_finite_nonnegative(image, file)
            if images and image.shape != images[0].shape:
                raise InputError(f"{spec}: {_describe(image)} differs from the first frame's {_describe(images[0])}")
            images.append(image)
        raw = np.stack(images)
        name = specs[0] if len(specs) == 1 else f"{specs[0]} … ({len(specs)} frames)"
    if exposure is None:
        key = float(np.quantile(luminance(raw[0]), EXPOSURE_QUANTILE))
        exposure = 1.0 / key if key > 0 else 1.0
    elif not (np.isfinite(exposure) and exposure > 0):
        raise InputError(f"exposure must be a positive number, got {exposure}", field="exposure")
    frames = raw.astype(np.float64) * exposure
    clipped = float(np.mean(frames.max(axis=-1) > 1.0))
    return HDRTarget(np.minimum(frames, 1.0), float(exposure), name, clipped)


def _read_png_target(path: Path) -> np.ndarray:
    """A PNG as an HDR target (sRGB-decoded to linear), with a warning for an 8-bit one: 255 levels hold no
    high dynamic range for the backlight to reproduce."""
    if read_png_levels(path).dtype == np.uint8:
        warnings.warn(f"{path}: an 8-bit PNG holds no high dynamic range to reproduce (255 levels, sRGB); an LDR "
                      "display shows it as well (give an EXR of linear radiance)", stacklevel=3)
    return read_png(path)


def resize_target(target: HDRTarget, size: tuple[int, int]) -> HDRTarget:
    """``target`` resampled to ``size = (width, height)`` (area averaging when shrinking, linear when
    growing), e.g. to the LCD of a prototype."""
    import cv2

    width, height = size
    shrink = width * height < target.frames.shape[1] * target.frames.shape[2]
    method = cv2.INTER_AREA if shrink else cv2.INTER_LINEAR
    frames = np.stack([cv2.resize(f, (width, height), interpolation=method).reshape(height, width, -1)
                       for f in target.frames.astype(np.float32)]).astype(np.float64)
    return HDRTarget(np.clip(frames, 0.0, 1.0), target.exposure, target.name, target.clipped)


def _describe(image: np.ndarray) -> str:
    """``64x36 RGB`` or ``64x36 luminance (Y)``: what an HDR frame is, for error messages."""
    return f"{image.shape[1]}x{image.shape[0]} {'RGB' if image.shape[2] == 3 else 'luminance (Y)'}"


def numbered_exrs(folder: Path) -> list[str]:
    """The EXR files of a folder of numbered frames (``frame_000.exr``, ``frame_001.exr``, … — any names
    ending in their number), in order; a gap in the numbering or a repeated number is an error."""
    files = (f for f in folder.iterdir() if f.suffix.lower() == ".exr")
    return [str(f) for f in numbered(files, lambda f: f.stem, str(folder),
                                     "numbered EXR frames (frame_000.exr, frame_001.exr, …)")]


class TargetScene(Scene):
    """An HDR target's frames as a scene of one view per frame (display units; the synthesis loop renders
    it in float32, as every scene)."""

    def __init__(self, target: HDRTarget) -> None:
        frames, height, width, channels = target.frames.shape
        super().__init__(RayLattice(1, 1, height, width, frames=frames, channels=channels), target.name)
        self.frames = target.frames

    def _radiance(self, index: np.ndarray) -> np.ndarray:
        frame, _, _, y, x = self.lattice.coords(index)
        return self.frames[frame, y, x]

    def peak(self) -> float:
        """The brightest value of any frame (the HDR display takes the target as it is, in display units)."""
        return float(self.frames.max())


def check_exposure_warning(target: HDRTarget) -> None:
    """Warn when much of the target lies above full white (it clips)."""
    if target.clipped > 0.05:
        warnings.warn(FieldWarning(f"{target.name}: {100 * target.clipped:.1f}% of the pixels are above full white "
                                   f"and clip (lower exposure, {target.exposure:g} now)", field="exposure"),
                      stacklevel=2)
