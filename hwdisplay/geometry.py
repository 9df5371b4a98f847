"""The geometry of a physical prototype: from its ``[viewing]`` table and its panels, the layer disparities per
view step and the target resolution at which the layers come out at exactly the panels' resolution.

The stack, seen from above (the viewer at the bottom, ``position_mm`` growing away from the viewer)::

        back panel  ──────────────────────────  position_mm = z_b
                              ╲
        display plane ········●···············  display_plane_mm = z_0   (disparity 0, the target's pixels)
                                ╲
        front panel ─────────────●────────────  position_mm = z_f = 0
                                  ╲  θ_ν       the ray of view ν
                             viewer (viewer_distance_mm in front of the front panel)

This is the stacked-layer prototype of the paper's Fig. 7 (two LCDs, a dual-layer display) and Fig. 6 (printed
transparencies on acrylic spacers), in the light-field parametrisation of Eq. 6 and 8: the ray of view offset ν
(view steps from the central view, :mod:`hwdisplay.rays`) through target pixel ``x`` crosses a layer of
disparity ``d`` at ``x + d ν``. The views are parallel ray bundles whose directions span the field of view:
view ν travels at slope ``tan θ_ν = ν · t`` (lateral mm per mm of depth), with

    ``t = 2 tan(fov / 2) / (views - 1)``     (the outermost views at ±fov/2; t = 0 for a single view)

per axis (``fov_x_deg`` over ``views_x``, ``fov_y_deg`` over ``views_y``). A ray at slope ``ν t`` that crosses
the display plane at ``x`` crosses the panel ``z_0 - z_n`` mm in front of it at ``x + (z_0 - z_n) ν t / p``
pixels (``p`` the pixel pitch), so the panel's disparity per view step is

    ``d_n = (z_0 - z_n) · t / p``            (panel offset from the display plane × tan(view step) / pitch)

positive for a panel in front of the display plane. The layer model has one disparity per layer for both axes,
so where both axes have several views their steps ``t`` must agree (the error names the view count that would);
one grid of layer pixels for all layers, so all panels must share one resolution and pixel pitch.

Layer resolution: a layer extends ``m = ⌈max_n |d_n| · (views - 1) / 2⌉`` target pixels beyond the target on each
side (:class:`hwdisplay.displays.layers.LayerStack`), one layer pixel per target pixel (``layer_scale`` 1, the
target pixel is the panel pixel on the display plane), so a target of ``(H - 2 m_y) × (W - 2 m_x)`` pixels gives
layers of exactly the panels' ``W × H``.

The viewer distance ``D`` frames a rendered scene (:mod:`hwdisplay.scenes.fitted`): the target, ``W_t · p`` mm
wide on the display plane, spans ``2 atan(W_t p / 2 D)`` as seen from the central view; it is also the distance
at which the views' cone is ``2 D tan(fov / 2)`` mm wide (the eye box, recorded). Defaults (:data:`DEFAULTS`):
500 mm, 10° × 10°, the display plane midway between the front and the back panel.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from hwdisplay.errors import InputError

#: The ``[viewing]`` keys and their defaults; ``display_plane_mm`` ``None``: midway between front and back panel.
DEFAULTS: dict[str, float | None] = {"viewer_distance_mm": 500.0, "fov_x_deg": 10.0, "fov_y_deg": 10.0,
                                     "display_plane_mm": None}
#: How far the view steps of the two axes may differ, relative (the layers have one disparity for both).
STEP_TOLERANCE = 1e-6
#: How far a recorded float may differ from the prototype's, relative, and still be the same geometry.
MATCH_TOLERANCE = 1e-6


@dataclass(frozen=True)
class Viewing:
    """The ``[viewing]`` table of a prototype (the module docstring).

    Attributes
    ----------
    viewer_distance_mm
        The viewer's distance from the front panel.
    fov_x_deg, fov_y_deg
        The field of view the views span, horizontally and vertically, in degrees (0-170).
    display_plane_mm
        Where the display plane (disparity 0) lies, as a ``position_mm``; ``None``: midway between the front
        and the back panel.
    """

    viewer_distance_mm: float = 500.0
    fov_x_deg: float = 10.0
    fov_y_deg: float = 10.0
    display_plane_mm: float | None = None


def viewing_from_table(table: Any, where: str) -> Viewing:
    """The ``[viewing]`` table ``table`` read from ``where`` (a file name for the errors), defaults filled in.

    Raises
    ------
    InputError
        Naming the key: an unknown key, a distance that is not finite and positive, a field of view outside
        (0, 170) degrees, a display plane that is not finite.
    """
    if table is None:
        return Viewing()
    if not isinstance(table, dict):
        raise InputError(f"{where}: viewing must be a table")
    unknown = set(table) - set(DEFAULTS)
    if unknown:
        raise InputError(f"{where}: viewing: unknown key(s) {', '.join(sorted(unknown))} (known: "
                         f"{', '.join(DEFAULTS)})")
    values: dict[str, float] = {}
    for key, value in table.items():
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            raise InputError(f"{where}: viewing.{key} must be a finite number, got {value!r}")
        values[key] = float(value)
    if values.get("viewer_distance_mm", 1.0) <= 0:
        raise InputError(f"{where}: viewing.viewer_distance_mm must be positive, got {values['viewer_distance_mm']}")
    for key in ("fov_x_deg", "fov_y_deg"):
        if key in values and not 0 < values[key] < 170:
            raise InputError(f"{where}: viewing.{key} must be in (0, 170) degrees, got {values[key]}")
    return Viewing(**values)


def view_slope(fov_deg: float, views: int) -> float:
    """``t = 2 tan(fov / 2) / (views - 1)``: the slope per view step of views spanning ``fov_deg`` (0 for one)."""
    return 0.0 if views < 2 else 2 * math.tan(math.radians(fov_deg) / 2) / (views - 1)


@dataclass(frozen=True)
class PrototypeGeometry:
    """The geometry a prototype gives a target of ``views`` (:func:`prototype_geometry`).

    Attributes
    ----------
    name
        The prototype's name.
    viewing
        Its ``[viewing]`` table, the display plane filled in.
    panels
        Per panel, front first: ``name``, ``resolution`` ``[W, H]``, ``pixel_pitch_mm``, ``position_mm``.
    views
        ``(views_y, views_x)`` of the target.
    slope
        ``t``, the slope per view step (the module docstring).
    layer_depths
        ``d_n`` per panel, front first, target pixels per view step.
    margin
        ``(m_y, m_x)`` target pixels of layer beyond the target on each side.
    target
        ``(height, width)`` of the target in pixels.
    """

    name: str
    viewing: Viewing
    panels: tuple[dict[str, Any], ...]
    views: tuple[int, int]
    slope: float
    layer_depths: tuple[float, ...]
    margin: tuple[int, int]
    target: tuple[int, int]

    @property
    def layer_shape(self) -> tuple[int, int]:
        """``(H, W)`` of each layer: the panels' resolution."""
        width, height = self.panels[0]["resolution"]
        return height, width

    def record(self) -> dict[str, Any]:
        """The ``geometry`` field of ``result.json`` (JSON-ready)."""
        v = self.viewing
        half = [math.degrees(math.atan(self.slope * (n - 1) / 2)) for n in self.views]
        return {"prototype": self.name,
                "viewing": {"viewer_distance_mm": v.viewer_distance_mm, "fov_x_deg": v.fov_x_deg,
                            "fov_y_deg": v.fov_y_deg, "display_plane_mm": v.display_plane_mm},
                "panels": [dict(p) for p in self.panels],
                "views": list(self.views), "view_slope": self.slope,
                "view_step_deg": math.degrees(math.atan(self.slope)),
                "views_span_deg": [2 * h for h in half],
                "eye_box_mm": [2 * v.viewer_distance_mm * math.tan(math.radians(f)) for f in half],
                "layer_depths": list(self.layer_depths), "margin": list(self.margin),
                "target": list(self.target), "layer_shape": list(self.layer_shape), "layer_scale": 1.0}


def _panels(prototype) -> tuple[dict[str, Any], ...]:
    """The panels' geometry, checked: each has a pixel pitch and a position, all share one resolution and pitch."""
    where = prototype.source or "prototype"
    for p in prototype.panels:
        missing = [k for k in ("pixel_pitch_mm", "position_mm") if getattr(p, k) is None]
        if missing:
            raise InputError(f"{where}: panel {p.name!r} has no {' and no '.join(missing)} (the geometry of "
                             "synthesis for a prototype needs both)")
    first = prototype.panels[0]
    for p in prototype.panels[1:]:
        if p.resolution != first.resolution or not math.isclose(p.pixel_pitch_mm, first.pixel_pitch_mm,
                                                                 rel_tol=MATCH_TOLERANCE):
            raise InputError(f"{where}: panel {p.name!r} is {p.width}x{p.height} at {p.pixel_pitch_mm:g} mm but "
                             f"{first.name!r} is {first.width}x{first.height} at {first.pixel_pitch_mm:g} mm: the "
                             "layers share one pixel grid, so the panels must share resolution and pixel pitch")
    return tuple({"name": p.name, "resolution": list(p.resolution), "pixel_pitch_mm": p.pixel_pitch_mm,
                  "position_mm": p.position_mm} for p in prototype.panels)


def _slope(viewing: Viewing, views: tuple[int, int], where: str) -> float:
    """The shared slope per view step of both axes (the module docstring); refused where they differ."""
    ty, tx = view_slope(viewing.fov_y_deg, views[0]), view_slope(viewing.fov_x_deg, views[1])
    if views[0] > 1 and views[1] > 1 and not math.isclose(ty, tx, rel_tol=STEP_TOLERANCE):
        match = 1 + 2 * math.tan(math.radians(viewing.fov_y_deg) / 2) / tx
        raise InputError(f"{where}: viewing.fov_y_deg {viewing.fov_y_deg:g} over {views[0]} views and "
                         f"viewing.fov_x_deg {viewing.fov_x_deg:g} over {views[1]} views give view steps of "
                         f"{math.degrees(math.atan(ty)):.4g} and {math.degrees(math.atan(tx)):.4g} degrees; the "
                         f"layers have one disparity for both axes (about {match:.2f} views vertically would match, "
                         "or make the fields of view proportional to views - 1)")
    return tx if views[1] > 1 else ty


def prototype_geometry(prototype, views: tuple[int, int]) -> PrototypeGeometry:
    """The geometry that ``prototype`` (:class:`hwdisplay.drivers.prototype.Prototype`) gives a target of
    ``views = (views_y, views_x)`` (the module docstring's ``d_n``, margin and target).

    Raises
    ------
    InputError
        A panel without pitch or position, panels of different resolution or pitch, view steps that differ
        between the axes, or panels too small for the margin the disparities need.
    """
    where = prototype.source or "prototype"
    panels = _panels(prototype)
    viewing = prototype.viewing
    positions = [p["position_mm"] for p in panels]
    plane = viewing.display_plane_mm
    if plane is None:
        plane = 0.5 * (positions[0] + positions[-1])
        viewing = Viewing(viewing.viewer_distance_mm, viewing.fov_x_deg, viewing.fov_y_deg, plane)
    slope = _slope(viewing, views, where)
    pitch = panels[0]["pixel_pitch_mm"]
    depths = tuple((plane - z) * slope / pitch for z in positions)
    reach = max(abs(d) for d in depths)
    margin = (int(math.ceil(reach * ((views[0] - 1) / 2))), int(math.ceil(reach * ((views[1] - 1) / 2))))
    width, height = panels[0]["resolution"]
    target = (height - 2 * margin[0], width - 2 * margin[1])
    if min(target) < 1:
        shown = ", ".join(f"{d:.4g}" for d in depths)
        raise InputError(f"{where}: the panels' {width}x{height} pixels leave no target inside the margin of "
                         f"{margin[1]}x{margin[0]} pixels that layer disparities {shown} px per view step need over "
                         f"{views[1]}x{views[0]} views (narrow the field of view)")
    return PrototypeGeometry(prototype.name, viewing, panels, (int(views[0]), int(views[1])), slope, depths, margin,
                             target)


def lcd_geometry(prototype) -> dict[str, Any]:
    """The ``geometry`` of an HDR result (``hdr synth --prototype``): the prototype's ``[viewing]`` table and its
    LCD (``backlight.lcd``), whose resolution the target is resampled to; one image serves every view."""
    v, lcd = prototype.viewing, prototype.lcd
    return {"prototype": prototype.name,
            "viewing": {"viewer_distance_mm": v.viewer_distance_mm, "fov_x_deg": v.fov_x_deg,
                        "fov_y_deg": v.fov_y_deg, "display_plane_mm": v.display_plane_mm},
            "panels": [{"name": lcd.name, "resolution": list(lcd.resolution), "pixel_pitch_mm": lcd.pixel_pitch_mm,
                        "position_mm": lcd.position_mm}],
            "layer_shape": [lcd.height, lcd.width]}


def _flat(value: Any, prefix: str = "") -> dict[str, Any]:
    """``{"a.b": leaf}`` of nested dicts, panels keyed by their name."""
    if isinstance(value, dict):
        return {k: v for key, item in value.items() for k, v in _flat(item, f"{prefix}{key}.").items()}
    if isinstance(value, list) and value and all(isinstance(p, dict) and "name" in p for p in value):
        return {k: v for p in value for k, v in _flat(p, f"{prefix}{p['name']}.").items()}
    return {prefix[:-1]: value}


def _same(a: Any, b: Any) -> bool:
    if isinstance(a, (int, float)) and isinstance(b, (int, float)) and not isinstance(a, bool):
        return math.isclose(a, b, rel_tol=MATCH_TOLERANCE, abs_tol=1e-12)
    if isinstance(a, list) and isinstance(b, list):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b, strict=True))
    return a == b


#: The fields of the record that say which geometry it is (the rest follows from them or only describes it).
COMPARED = ("viewing", "panels", "views", "layer_depths", "target", "layer_shape")


def geometry_differences(recorded: dict[str, Any], geometry: PrototypeGeometry | dict[str, Any],
                         compared: tuple[str, ...] = COMPARED) -> list[str]:
    """The fields of ``compared`` in which a recorded ``geometry`` differs from ``geometry`` (or from its
    ``record()``), one ``"field: result X, prototype Y"`` each (empty where they are the same)."""
    mine = geometry if isinstance(geometry, dict) else geometry.record()
    theirs = {k: v for k, v in _flat({k: recorded.get(k) for k in compared}).items()}
    ours = _flat({k: mine.get(k) for k in compared})
    return [f"{key}: result {json.dumps(theirs.get(key))}, prototype {json.dumps(ours.get(key))}"
            for key in sorted(set(theirs) | set(ours)) if not _same(theirs.get(key), ours.get(key))]


def recorded_geometry(result_dir: str | Path) -> dict[str, Any] | None:
    """The ``geometry`` field of a result's ``result.json`` (an animation's: its first frame's), or ``None``
    where it was made without ``--prototype``."""
    from hwdisplay.io.record import read_record

    record = read_record(result_dir)
    if isinstance(record.get("geometry"), dict):
        return record["geometry"]
    frames = record.get("frame_results")
    if isinstance(frames, list) and frames and isinstance(frames[0], dict) and isinstance(frames[0].get("geometry"),
                                                                                          dict):
        return frames[0]["geometry"]
    return None


def check_result_geometry(prototype, result_dir: str | Path) -> None:
    """Refuse to play on ``prototype`` a result made for another geometry (``play``): its recorded geometry,
    recomputed for the prototype at the result's views, must agree field by field.

    Raises
    ------
    InputError
        Naming each field that differs, with the result's and the prototype's value.
    """
    recorded = recorded_geometry(result_dir)
    if recorded is None:
        return
    views = recorded.get("views")
    if not (isinstance(views, list) and len(views) == 2 and all(isinstance(n, int) and n >= 1 for n in views)):
        raise InputError(f"{result_dir}/result.json: geometry.views must be two positive integers, got "
                         f"{json.dumps(views)[:80]}")
    _refuse(prototype, result_dir, geometry_differences(recorded, prototype_geometry(prototype, (views[0], views[1]))))


#: The fields of an HDR result's geometry (:func:`lcd_geometry`) that say which LCD it was made for; its
#: ``viewing`` is left out: one image serves every view.
HDR_COMPARED = ("panels", "layer_shape")


def check_hdr_result_geometry(prototype, result_dir: str | Path) -> None:
    """Refuse to play on ``prototype`` an HDR result made for another LCD (``hdr play``, HDR ``verify``): its
    recorded geometry must agree with :func:`lcd_geometry` of the prototype in :data:`HDR_COMPARED`.

    Raises
    ------
    InputError
        Naming each field that differs, with the result's and the prototype's value.
    """
    recorded = recorded_geometry(result_dir)
    if recorded is not None:
        _refuse(prototype, result_dir, geometry_differences(recorded, lcd_geometry(prototype), HDR_COMPARED))


def _refuse(prototype, result_dir: str | Path, differences: list[str]) -> None:
    """The error of a result made for another geometry, naming ``differences`` (none: nothing raised)."""
    if differences:
        # "with prototype" before the differences: the command line writes the field's first word as its option
        raise InputError(f"{result_dir} was made for another geometry than {prototype.source or 'the prototype'}: "
                         f"synthesize it again with prototype ({'; '.join(differences)})", field="prototype")
