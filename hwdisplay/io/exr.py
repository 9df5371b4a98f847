"""OpenEXR files through the OpenEXR 3.x bindings: linear float images read (one part, a layer of a renderer's
multi-layer file, a data window placed in the display window) and written, one part or several.

Every array handed out or taken in is RGB, ``(height, width, channels)``, with linear values. The pixels a
header announces are checked against the memory budget before any are read; files are read and written through
streams, so any file name works.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from pathlib import Path

import numpy as np
import OpenEXR

from hwdisplay.errors import InputError
from hwdisplay.io.image_files import captured_output, grey_or_rgb, require_file
from hwdisplay.memory import check_allocation

#: Header entries :func:`write_exr` sets itself; extra attributes may not replace them.
_EXR_RESERVED = frozenset(
    {
        "channels",
        "compression",
        "dataWindow",
        "displayWindow",
        "lineOrder",
        "pixelAspectRatio",
        "screenWindowCenter",
        "screenWindowWidth",
        "type",
    }
)


def _exr_failure(path: Path, messages: list[str]) -> InputError:
    """The error for an EXR file the library could not read, with its first error message (which it printed)."""
    reason = next((m for m in messages if "EXR_ERR" in m), messages[0] if messages else "")
    reason = reason.removeprefix("<python_buffer>: ")
    return InputError(f"{path}: not a readable OpenEXR file" + (f" ({reason})" if reason else ""))


def read_exr_with_attributes(path: str | Path, layer: str | None = None) -> tuple[np.ndarray, dict[str, str]]:
    """Read a single-part OpenEXR image and its string- and integer-valued header attributes.

    Parameters
    ----------
    path
        The EXR file.
    layer
        The layer to read from a multi-layer file (a renderer's passes, ``Combined.R``…, ``Depth.Z``): its
        full name (``View Layer.Combined``) or its last part (``Combined``) if that is unique; ``None``:
        the top-level R, G, B, else the one layer that has them.

    Returns
    -------
    image : ndarray of float32, shape (H, W, 3) or (H, W, 1)
        The ``R``, ``G``, ``B`` channels (or ``LAYER.R``… of the one layer that has them; alpha and other
        channels ignored), or the ``Y`` channel of a luminance image, over the display window (a smaller
        data window is placed in it, zero around). Values are not checked (see
        :func:`~hwdisplay.io.images.check_finite_nonnegative`).
    attributes : dict of str to str
        The header attributes whose value is a string or an integer, as strings.

    Raises
    ------
    InputError
        If the file is missing, corrupt or truncated, has several parts, has neither R, G, B nor Y channels,
        R, G, B in several layers and no ``layer`` given, no such layer (the message lists the layers it has),
        or luminance/chroma channels.
    """
    path = Path(path)
    require_file(path)
    _check_exr_size(path)
    messages: list[str] = []
    try:
        with captured_output() as messages, path.open("rb") as stream, \
                OpenEXR.File(stream, separate_channels=True) as f:
            if len(f.parts) > 1:
                names = ", ".join(part.name() or str(i) for i, part in enumerate(f.parts))
                raise InputError(f"{path}: a multi-part OpenEXR file ({len(f.parts)} parts: {names}); give a "
                                 "single-part file")
            # the File's header and channel dicts are emptied when it closes: take what is needed now
            channels = {name: channel.pixels for name, channel in f.channels().items()}
            header = f.header()
            attributes = {key: str(value) for key, value in header.items()
                          if isinstance(value, str) or (isinstance(value, int) and not isinstance(value, bool))}
            data, display = (tuple(tuple(int(v) for v in corner) for corner in header[k])
                             for k in ("dataWindow", "displayWindow"))
    except InputError:
        raise
    except (RuntimeError, ValueError) as error:  # also a truncated file (no parts)
        raise _exr_failure(path, messages) from error
    if messages:  # what the library reports and reads past (a corrupt chunk) is a file it could not read
        raise _exr_failure(path, messages)
    image = _exr_image(path, channels) if layer is None else _exr_layer(path, channels, layer)
    return _in_display_window(image, data, display).astype(np.float32), attributes


def _exr_image(path: Path, channels: dict[str, np.ndarray]) -> np.ndarray:
    """The R, G, B channels (also under one layer prefix, ``view.R``…) or the Y channel, ``(H, W, 3 | 1)``."""
    layers = sorted({name[:-2] for name in channels if name.endswith((".R", ".G", ".B"))
                     if all(f"{name[:-2]}.{c}" in channels for c in "RGB")})
    if {"R", "G", "B"} <= channels.keys():
        return np.stack([channels[c] for c in "RGB"], axis=2)
    if len(layers) == 1:
        return np.stack([channels[f"{layers[0]}.{c}"] for c in "RGB"], axis=2)
    if len(layers) > 1:
        raise InputError(f"{path}: R, G, B in several layers ({', '.join(layers)}); choose one with "
                         f"?layer=NAME (layers: {_describe_layers(channels)})")
    if "Y" in channels and {"RY", "BY"} & channels.keys():
        raise InputError(f"{path}: a luminance/chroma image (Y, RY, BY) is not supported; save it as RGB")
    if "Y" in channels:
        return channels["Y"][:, :, None]
    raise InputError(f"{path}: no R, G, B or Y channels (has {', '.join(sorted(channels)) or 'none'})")


def _exr_layers(channels: Iterable[str]) -> dict[str, list[str]]:
    """Channel names by layer (what precedes a channel name's last dot; ``""`` for the top level)."""
    layers: dict[str, list[str]] = {}
    for name in sorted(channels):
        prefix, _, channel = name.rpartition(".")
        layers.setdefault(prefix, []).append(channel)
    return layers


def _describe_layers(channels: Iterable[str]) -> str:
    """``Combined (A, B, G, R), Depth (Z)``; the top level's channels as ``top level (…)``."""
    return ", ".join(f"{name or 'top level'} ({', '.join(names)})" for name, names in _exr_layers(channels).items())


def _exr_layer(path: Path, channels: dict[str, np.ndarray], layer: str) -> np.ndarray:
    """The R, G, B (or Y) channels of the layer named ``layer`` in full or by its last part."""
    layers = _exr_layers(channels)
    chosen = [layer] if layer in layers else [name for name in layers if name.endswith(f".{layer}")]
    if len(chosen) != 1:
        problem = f"no layer {layer!r}" if not chosen else f"layer {layer!r} is ambiguous ({', '.join(chosen)})"
        raise InputError(f"{path}: {problem}; its layers: {_describe_layers(channels)}")
    prefix = f"{chosen[0]}." if chosen[0] else ""
    if all(c in layers[chosen[0]] for c in "RGB"):
        return np.stack([channels[f"{prefix}{c}"] for c in "RGB"], axis=2)
    if layers[chosen[0]] == ["Y"]:
        return channels[f"{prefix}Y"][:, :, None]
    raise InputError(f"{path}: layer {chosen[0]!r} has channels {', '.join(layers[chosen[0]])}, not R, G, B or Y; "
                     f"its layers: {_describe_layers(channels)}")


def _check_exr_size(path: Path) -> None:
    """Check the pixels the header of EXR ``path`` announces against the memory budget before any are read: its
    data window in every channel (decoded as float32 at most), the image stacked from it, and the display
    window it is placed in (as float32, twice: placed and converted).

    Raises
    ------
    InputError
        If the file is not OpenEXR, a window is empty, or the pixels take more than the budget.
    """
    messages: list[str] = []
    try:
        with captured_output() as messages, path.open("rb") as stream, OpenEXR.File(stream, header_only=True) as f:
            header = f.header()
            count = len(header.get("channels", ()))
            windows = {k: tuple(tuple(int(v) for v in corner) for corner in header[k])
                       for k in ("dataWindow", "displayWindow")}
    except (RuntimeError, ValueError, KeyError, TypeError) as error:  # also a truncated file (no parts)
        raise _exr_failure(path, messages) from error
    if messages:
        raise _exr_failure(path, messages)
    sizes = {}
    for key, ((x0, y0), (x1, y1)) in windows.items():
        if x1 < x0 or y1 < y0:
            raise InputError(f"{path}: the OpenEXR {key} {windows[key]} is empty")
        sizes[key] = (x1 - x0 + 1, y1 - y0 + 1)
    (dw, dh), (w, h) = sizes["dataWindow"], sizes["displayWindow"]
    check_allocation(f"{path}: an OpenEXR data window of {dw} x {dh} pixels x {count} channels in a display "
                     f"window of {w} x {h}", dw * dh * 4 * (count + 3) + w * h * 4 * 3 * 2)


def _in_display_window(image: np.ndarray, data: tuple, display: tuple) -> np.ndarray:
    """The pixels of the data window placed in the display window (the image's frame), zero where the data
    window holds none; what lies outside the display window (overscan) is dropped. Windows are
    ``((x_min, y_min), (x_max, y_max))``, inclusive."""
    if data == display:
        return image
    (dx0, dy0), (dx1, dy1) = data
    (x0, y0), (x1, y1) = display
    out = np.zeros((y1 - y0 + 1, x1 - x0 + 1, image.shape[2]), dtype=image.dtype)
    ys, xs = slice(max(dy0, y0), min(dy1, y1) + 1), slice(max(dx0, x0), min(dx1, x1) + 1)
    if ys.start < ys.stop and xs.start < xs.stop:
        out[ys.start - y0 : ys.stop - y0, xs.start - x0 : xs.stop - x0] = \
            image[ys.start - dy0 : ys.stop - dy0, xs.start - dx0 : xs.stop - dx0]
    return out


def read_exr(path: str | Path, layer: str | None = None) -> np.ndarray:
    """Read an OpenEXR image as float32, shape (H, W, 3) for RGB or (H, W, 1) for luminance (Y).

    See :func:`read_exr_with_attributes` (also for ``layer``); values are not checked.
    """
    return read_exr_with_attributes(path, layer)[0]


def write_exr(path: str | Path, rgb: np.ndarray, attributes: Mapping[str, str | int] | None = None) -> None:
    """Write a float32 OpenEXR image (ZIP compressed scanlines).

    Parameters
    ----------
    path
        The file to write.
    rgb
        Values, shape (H, W, 3) (written as channels R, G, B) or (H, W) / (H, W, 1) (channel Y).
    attributes
        Extra header attributes, written as strings (e.g. ``{"views_y": "9"}``).

    Raises
    ------
    InputError
        If the image has an unsupported shape or the file cannot be written.
    """
    path = Path(path)
    a = np.ascontiguousarray(grey_or_rgb(rgb, path), dtype=np.float32)
    channels = {"Y" if a.ndim == 2 else "RGB": a}
    extra = {str(key): str(value) for key, value in (attributes or {}).items()}
    clash = _EXR_RESERVED & extra.keys()
    if clash:
        raise ValueError(f"EXR attributes {sorted(clash)} are set by write_exr itself")
    header = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage, **extra}
    try:
        with path.open("wb") as stream:  # a stream: any file name, UTF-8 or not
            OpenEXR.File(header, channels).write(stream)
    except RuntimeError as error:
        raise InputError(f"{path}: cannot write OpenEXR file") from error


def write_exr_parts(path: str | Path, parts: Mapping[str, Mapping[str, np.ndarray]]) -> None:
    """Write a multi-part float32 OpenEXR file (ZIP compressed scanlines), one part per entry of ``parts``.

    Parameters
    ----------
    path
        The file to write.
    parts
        Part name → its channels, channel name → ``(H, W)`` values (e.g. ``{"front": {"s00.R": …}}``). Parts
        may differ in size: each part's data window is its own, the display window (which OpenEXR requires
        to be the same in every part) spans the largest.

    Raises
    ------
    InputError
        If the file cannot be written.
    """
    path = Path(path)
    arrays = {name: {c: np.ascontiguousarray(v, dtype=np.float32) for c, v in channels.items()}
              for name, channels in parts.items()}
    for name, channels in arrays.items():
        if len({v.shape for v in channels.values()}) != 1 or next(iter(channels.values())).ndim != 2:
            raise ValueError(f"EXR part {name!r}: channels must be 2-D arrays of one shape")
    sizes = [next(iter(channels.values())).shape for channels in arrays.values()]
    display = ((0, 0), (max(w for _, w in sizes) - 1, max(h for h, _ in sizes) - 1))
    exr_parts = [OpenEXR.Part({"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage,
                               "displayWindow": display, "dataWindow": ((0, 0), (w - 1, h - 1))}, channels, name)
                 for (name, channels), (h, w) in zip(arrays.items(), sizes, strict=True)]
    try:
        with path.open("wb") as stream:  # a stream: any file name, UTF-8 or not
            OpenEXR.File(exr_parts).write(stream)
    except RuntimeError as error:
        raise InputError(f"{path}: cannot write OpenEXR file") from error
