"""The virtual rigs that ``benchmarks.camera_loop`` and the camera tests share, written as TOML: a prototype of
panels (:func:`panels`), and a ``[camera]`` table (:func:`camera`) made from one camera, :data:`CAMERA`, with what
a test changes. The tables are those of :mod:`hwdisplay.rig` and :mod:`hwdisplay.drivers.prototype`."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from hwdisplay.calibrate.profile import toml_value

#: The viewer of the verify and refine tests: 500 mm away, a cone of 24° x 24°.
VIEWING = {"viewer_distance_mm": 500.0, "fov_x_deg": 24.0, "fov_y_deg": 24.0}

#: A distorted, noisy, gamma-encoding 512 x 384 camera 20 mm off axis, 400 mm in front of the panels (about
#: 1.3 camera px per panel px of :func:`panels`' default pair): the verify and refine tests' and benchmark's.
CAMERA = {"resolution": [512, 384], "focal_px": 1900.0, "distortion": [-0.05, 0.01, 0.0, 0.0, 0.0],
          "position_mm": [20.0, 0.0, -400.0], "response_gamma": 2.2, "read_noise": 0.002, "shot_noise": 0.004,
          "bit_depth": 12, "exposure": 0.8, "supersample": 2, "blur_px": 0.5, "seed": 0}


def table(header: str, values: dict[str, Any]) -> str:
    """``[header]`` and a ``key = value`` line per item (a value ``None`` is left out)."""
    return f"[{header}]\n" + "".join(f"{key} = {toml_value(v)}\n" for key, v in values.items() if v is not None)


def camera(**changes: Any) -> str:
    """The ``[camera]`` table of :data:`CAMERA` with ``changes`` (a key set to ``None`` is left out: the rig's
    default)."""
    return table("camera", {**CAMERA, **changes})


def panels(name: str, viewing: dict[str, float] | None = None, resolution: Sequence[int] = (320, 240),
           pitch_mm: float = 0.2715, positions_mm: Sequence[float] = (0.0, 6.0),
           names: Sequence[str] = ("front", "back")) -> str:
    """A prototype named ``name``: its ``[viewing]`` table where given, then one panel per name, front first, of
    ``resolution`` and ``pitch_mm`` at ``positions_mm`` (by default two 320 x 240 panels 6 mm apart)."""
    text = f"name = {toml_value(name)}\n" + (table("viewing", viewing) if viewing else "")
    return text + "".join(table("[panels]", {"name": n, "resolution": list(resolution), "pixel_pitch_mm": pitch_mm,
                                             "position_mm": z}) for n, z in zip(names, positions_mm, strict=True))
