"""What the PNG and EXR readers and writers share: the file checked, the image's shape, the libraries' messages.

libpng, OpenCV and OpenEXR print their messages to file descriptors 1 and 2; :func:`captured_output` collects
them so that a problem with a file becomes one :class:`~hwdisplay.errors.InputError` line of our own.
"""

from __future__ import annotations

import os
import sys
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import numpy as np

from hwdisplay.errors import InputError


def require_file(path: Path) -> None:
    """Raise :class:`~hwdisplay.errors.InputError` naming ``path`` unless it is a file."""
    if not path.is_file():
        raise InputError(f"{path}: file not found")


def grey_or_rgb(image: np.ndarray, path: Path) -> np.ndarray:
    """An image to write as (H, W) grey or (H, W, 3) RGB; (H, W, 1) is taken as grey."""
    a = np.asarray(image)
    if a.ndim == 3 and a.shape[2] == 1:
        a = a[:, :, 0]
    if not (a.ndim == 2 or (a.ndim == 3 and a.shape[2] == 3)):
        raise InputError(f"{path}: cannot write an image of shape {a.shape} (need H×W, H×W×1 or H×W×3)")
    return a


@contextmanager
def captured_output() -> Iterator[list[str]]:
    """Collect what is written to file descriptors 1 and 2 inside the block (libpng, OpenCV and OpenEXR write
    their messages there, past ``sys.stdout`` and ``sys.stderr``) into the yielded list of lines, for one-line
    errors of our own."""
    lines: list[str] = []
    sys.stdout.flush()
    sys.stderr.flush()
    saved = [os.dup(1), os.dup(2)]
    with tempfile.TemporaryFile() as sink:
        os.dup2(sink.fileno(), 1)
        os.dup2(sink.fileno(), 2)
        try:
            yield lines
        finally:
            for fd, copy in enumerate(saved, start=1):
                os.dup2(copy, fd)
                os.close(copy)
            sink.seek(0)
            lines.extend(line.strip() for line in sink.read().decode(errors="replace").splitlines() if line.strip())
