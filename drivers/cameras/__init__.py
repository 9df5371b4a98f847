"""Cameras for hardware-in-the-loop calibration (``--camera``): ``uvc:N``, ``folder:DIR``, ``virtual:RIG.toml``.

================  =========================================================================================
``base.py``       the :class:`Camera` interface, the exposure check (:class:`ExposureError`), intrinsics
``uvc.py``        a USB camera through ``cv2.VideoCapture``
``folder.py``     a tethered still camera through a folder of patterns and captures
``virtual.py``    the virtual rig's camera looking at the virtual panel
``render.py``     what the virtual camera records (``shaders/camera.frag`` and the sensor model)
``bench.py``      a prototype's panels and a camera together: show a pattern, capture it
================  =========================================================================================
"""

from __future__ import annotations

from hwdisplay.drivers.cameras.base import Camera, ExposureError, Intrinsics, check_exposure

from hwdisplay.errors import InputError

__all__ = ["Camera", "ExposureError", "Intrinsics", "check_exposure", "open_camera"]

KINDS = ("uvc", "folder", "virtual")


def open_camera(spec: str, capture_command: str | None = None, timeout_s: float = 120.0,
                intrinsics: Intrinsics | None = None) -> Camera:
    """The camera ``spec`` names (not yet opened): ``uvc:N``, ``folder:DIR`` or ``virtual:RIG.toml``.

    Parameters
    ----------
    spec
        The ``--camera`` value.
    capture_command
        ``folder:`` only: the command that makes each capture (``{path}`` replaced by its file).
    timeout_s
        ``folder:`` only: how long to wait for a capture.
    intrinsics
        ``K`` and distortion of a real camera calibrated beforehand.

    Raises
    ------
    InputError
        If the spec is not one of the three forms, or a rig file is bad.
    """
    kind, _, rest = spec.partition(":")
    if kind not in KINDS or not rest:
        raise InputError(f"camera {spec!r}: expected uvc:N, folder:DIR or virtual:RIG.toml", field="camera")
    if capture_command is not None and kind != "folder":
        raise InputError(f"capture_command is for folder: cameras, not {spec!r}", field="capture_command")
    if kind == "uvc":
        if not rest.isdigit():
            raise InputError(f"camera {spec!r}: uvc:N needs the device index N (0, 1, …)", field="camera")
        from hwdisplay.drivers.cameras.uvc import UvcCamera

        return UvcCamera(int(rest), intrinsics=intrinsics)
    if kind == "folder":
        from hwdisplay.drivers.cameras.folder import FolderCamera

        return FolderCamera(rest, capture_command=capture_command, timeout_s=timeout_s, intrinsics=intrinsics)
    from hwdisplay.drivers.cameras.virtual import VirtualCamera

    return VirtualCamera(rest)
