"""What ``hwdisplay calibrate`` writes: the profile ``play`` reads, its report, and the captures it used.

The profile is the format of ``drivers/calibration.py`` (one table per panel; the geometry step writes
``homography``); the report (``PROFILE.report.json``) holds the pose, reprojection errors and residuals; with
``keep_captures`` the captures go to ``PROFILE-captures/NAME.png`` (16-bit, linear).
"""

from __future__ import annotations

import dataclasses
import json
import math
import re
from pathlib import Path
from typing import Any

import numpy as np

from hwdisplay.calibrate.backlight import BacklightFit, calibrate_backlight
from hwdisplay.calibrate.geometry import GeometryResult, calibrate_geometry
from hwdisplay.calibrate.response import PanelResponse, calibrate_response
from hwdisplay.drivers.calibration import PanelCalibration
from hwdisplay.drivers.cameras import Camera
from hwdisplay.drivers.cameras.bench import Bench
from hwdisplay.drivers.prototype import Prototype
from hwdisplay.errors import InputError

STEPS = ("geometry", "response", "backlight")
BUILT = ("geometry", "response", "backlight")


def toml_value(value: Any) -> str:
    """``value`` (a number, string, bool or nested list of them) as TOML."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int | np.integer):
        return str(int(value))
    if isinstance(value, float | np.floating):
        if not math.isfinite(value):
            raise ValueError(f"TOML profile: {value} is not finite")
        return repr(float(value))
    if isinstance(value, str):
        return json.dumps(value)
    if isinstance(value, list | tuple | np.ndarray):
        return "[" + ", ".join(toml_value(v) for v in value) + "]"
    raise TypeError(f"TOML profile: cannot write {type(value).__name__}")


def write_profile(path: Path, tables: dict[str, dict[str, Any]], comment: str) -> None:
    """Write a profile: ``comment`` lines, then one ``[panel]`` table per name."""
    lines = [f"# {line}" for line in comment.splitlines()]
    for name, table in tables.items():
        lines += ["", f"[{name}]" if re.fullmatch(r"[A-Za-z0-9_-]+", name) else f"[{json.dumps(name)}]"]
        lines += [f"{key} = {toml_value(value)}" for key, value in table.items()]
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")


def parse_steps(text: str) -> tuple[str, ...]:
    """``--steps``: a comma-separated subset of :data:`STEPS`, of those built so far."""
    steps = tuple(s.strip() for s in text.split(",") if s.strip())
    unknown = [s for s in steps if s not in STEPS]
    if not steps or unknown:
        raise InputError(f"steps {text!r}: expected a comma-separated list of {', '.join(STEPS)}", field="steps")
    missing = [s for s in steps if s not in BUILT]
    if missing:
        raise InputError(f"steps: the {', '.join(missing)} step(s) are not built yet (have {', '.join(BUILT)})",
                         field="steps")
    return steps


def supported_steps(prototype: Prototype, camera: Camera) -> tuple[str, ...]:
    """The steps ``prototype`` and ``camera`` support, the default of ``steps``: ``geometry``; ``response`` where
    the camera sets its exposure (the step brackets exposures); ``backlight`` where the prototype has a
    ``[backlight]`` table."""
    return ("geometry", *(("response",) if hasattr(camera, "exposure") else ()),
            *(("backlight",) if prototype.backlight is not None else ()))


def uncalibrated(prototype: Prototype) -> Prototype:
    """The prototype with every panel's calibration the identity (what a calibration measures through)."""
    panels = [dataclasses.replace(p, calibration=PanelCalibration(bits=p.bit_depth)) for p in prototype.panels]
    return dataclasses.replace(prototype, panels=panels)


def write_lut(path: Path, response: PanelResponse) -> None:
    """The inverse response as the profile's ``lut`` CSV: one ``r,g,b`` row of drive per transmittance."""
    np.savetxt(path, response.lut, delimiter=",", fmt="%.6f")


def write_backlight(out: Path, fit: BacklightFit) -> dict[str, Any]:
    """The backlight step's files beside the profile ``out`` (the measured PSF EXR, the LED ``positions`` and
    ``gains`` CSVs) and the profile's ``[backlight]`` table naming them (``drivers/backlight_tables.py``)."""
    from hwdisplay.io.exr import write_exr

    names = {key: out.with_name(f"{out.stem}-{suffix}") for key, suffix in
             (("psf", "psf.exr"), ("positions", "led-positions.csv"), ("gains", "led-gains.csv"))}
    write_exr(names["psf"], np.repeat(fit.kernel[..., None], 3, axis=2))
    np.savetxt(names["positions"], fit.positions, delimiter=",", fmt="%.4f")
    np.savetxt(names["gains"], fit.gains, fmt="%.6f")
    return {"psf_sigma": round(fit.psf_sigma, 6), **{key: path.name for key, path in names.items()}}


def _open_leds(bench: Bench, prototype: Prototype, camera: Camera) -> None:
    """The prototype's LED driver on the bench (none for a virtual rig, whose camera lights its own LCD)."""
    if not camera.spec.startswith("virtual:") and prototype.backlight is not None:
        from hwdisplay.hdr_play import open_backlight

        bench.driver = open_backlight(prototype.backlight)


def calibrate(prototype: Prototype, camera: Camera, out: Path, steps: tuple[str, ...],
              virtual: bool = False, keep_captures: bool = False, square_px: int | None = None) -> GeometryResult:
    """Run the calibration ``steps`` (``hwdisplay calibrate``'s default: :func:`supported_steps`) on
    ``prototype`` seen by ``camera``; write the profile ``out`` (and each panel's ``lut`` CSV beside it), its
    report and (``keep_captures``) the captures. The camera is opened before any pattern is shown; the response
    step places its patches by the geometry step's fit, which runs in any case."""
    if not out.parent.is_dir():
        raise InputError(f"out {out}: its folder {out.parent} does not exist", field="out")
    if out.suffix != ".toml" or out.is_dir():
        raise InputError(f"out {out}: must be the profile's .toml file", field="out")
    if "response" in steps and not hasattr(camera, "exposure"):
        raise InputError(f"steps response brackets exposures, and camera {camera.spec} cannot set its exposure "
                         "(calibrate the response with a uvc: or virtual: camera, or give the profile a lut)",
                         field="steps")
    measured = uncalibrated(prototype)
    responses: dict[str, PanelResponse] = {}
    leds: BacklightFit | None = None
    if "backlight" in steps and prototype.backlight is None:
        raise InputError(f"steps backlight: {prototype.source or 'the prototype'} has no [backlight] table",
                         field="steps")
    folder = out.with_name(f"{out.stem}-captures") if keep_captures else None
    with Bench(measured, camera, virtual=virtual, keep=folder) as bench:
        geometry = calibrate_geometry(bench, measured, square_px)
        if "response" in steps:
            responses = calibrate_response(bench, measured, geometry)
        if "backlight" in steps:
            _open_leds(bench, measured, camera)
            try:
                leds = calibrate_backlight(bench, measured, geometry)
            finally:
                if bench.driver is not None:
                    bench.driver.close()
    tables: dict[str, dict[str, Any]] = {name: {} for name in geometry.panels}
    report: dict[str, Any] = {"prototype": str(prototype.source), "camera": camera.spec, "steps": list(steps),
                              "geometry": geometry.report()}
    if "geometry" in steps:
        for name, g in geometry.panels.items():
            tables[name]["homography"] = g.homography.tolist()
    for name, response in responses.items():
        lut = out.with_name(f"{out.stem}-{name}-inverse-response.csv")
        write_lut(lut, response)
        tables[name]["lut"] = lut.name
    if responses:
        report["response"] = {name: {"gamma": r.gamma.round(4).tolist(), "drive": r.drive.round(6).tolist(),
                                     "transmittance": np.round(r.transmittance, 6).tolist()}
                              for name, r in responses.items()}
    if leds is not None:
        tables["backlight"] = write_backlight(out, leds)
        report["backlight"] = leds.report()
    gammas = "".join(f"\n{name}: fitted gamma (r, g, b) {r.gamma.round(3).tolist()}" for name, r in responses.items())
    write_profile(out, tables, f"hwdisplay calibrate --steps {','.join(steps)} of {prototype.source}, camera "
                               f"{camera.spec}\nhomography: panel pixel -> layer pixel; lut: drive per transmittance "
                               f"(drivers/calibration.py){gammas}")
    if folder is not None:
        report["captures"] = str(folder)
    out.with_suffix(".report.json").write_text(json.dumps(report, indent=2) + "\n", encoding="utf-8")
    return geometry
