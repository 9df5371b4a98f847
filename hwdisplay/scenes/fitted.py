"""Targets made for a prototype's geometry (:mod:`hwdisplay.geometry`): its cone of views and its resolution.

* A built-in procedural scene (``builtin:planes``, ``builtin:moving``, ``builtin:edges``) is rendered at the
  target resolution the geometry gives (its ``height`` and ``width`` options); its views are the geometry's
  view steps. Its ``depth`` (the occluder's disparity, the background's is ``-depth``) defaults to the front
  panel's disparity, so that the content spans the physical depth of the stack; ``depth=`` sets another.
* A Mitsuba scene (:mod:`hwdisplay.scenes.rendered`) is rendered at the target resolution, its views
  ``view_slope = t`` apart (the baseline as a share of the focus distance: the prototype's view step) and its
  display plane framed as the viewer sees the target: ``fov = 2 atan(W_t p / 2 D)``.
* A light field from files is taken to span the cone (its views are the geometry's views, whatever its
  camera spacing) and each view is resampled to the target resolution with OpenCV's area resampling
  (``cv2.resize``, ``INTER_AREA``); the disparities its files give scale with the width. The resampled scene is
  named with the options ``height`` and ``width`` (``PATH?height=H&width=W``), which :func:`hwdisplay.scenes.
  open_scene` takes for a light field from files (:func:`open_resampled`): ``result.json``'s ``scene`` then
  reopens it at the resolution it was solved at (``play --observe``, ``export``, ``verify``).

An option that fixes what the prototype fixes (``height``, ``width``, ``fov``, ``view_slope``, ``baseline``)
and disagrees with it is refused, naming both.
"""

from __future__ import annotations

import math
import warnings
from urllib.parse import parse_qsl, urlencode

import numpy as np

from hwdisplay.errors import FieldWarning, InputError
from hwdisplay.scenes.base import Scene

#: How the built-in options and the prototype are told apart in errors.
_WHAT = "prototype"


def _split(spec: str) -> tuple[str, dict[str, str]]:
    path, _, query = spec.partition("?")
    return path, dict(parse_qsl(query, keep_blank_values=True))


def kind(spec: str) -> str:
    """``builtin`` (a procedural scene), ``rendered`` (Mitsuba) or ``files`` (a light field on disk)."""
    from hwdisplay.scenes import _rendered

    path = spec.partition("?")[0]
    if _rendered(path):
        return "rendered"
    return "builtin" if path.startswith("builtin:") else "files"


def spec_views(spec: str) -> tuple[int, int]:
    """``(views_y, views_x)`` that a built-in or Mitsuba scene specification renders (its options or defaults)."""
    from hwdisplay.scenes import open_scene

    if kind(spec) == "rendered":
        from hwdisplay.scenes.rendered import _parse

        path, options = _split(spec)
        values = _parse(options, spec)
        return int(values["views_y"]), int(values["views_x"])
    lattice = open_scene(spec).lattice  # procedural: made, not rendered
    return lattice.views_y, lattice.views_x


def _fix(options: dict[str, str], key: str, value: object, spec: str, close) -> None:
    """Set option ``key`` to the prototype's ``value``, refusing a given one that ``close`` says differs."""
    if key in options:
        try:
            same = close(float(options[key]), float(value))
        except ValueError:
            same = False
        if not same:
            raise InputError(f"scene {spec}: option {key}={options[key]} and {_WHAT} (which gives {key}={value}) "
                             "disagree: leave the option out", field=("scene", "prototype"))
    options[key] = str(value)


def fitted_spec(spec: str, geometry) -> str:
    """The specification of a built-in or Mitsuba scene rendered for ``geometry`` (the module docstring).

    Raises
    ------
    InputError
        A scene without a resolution to set (``builtin:slice2d``), or an option that disagrees with the
        prototype (naming both).
    """
    from hwdisplay.scenes.procedural import BUILTIN

    path, options = _split(spec)
    height, width = geometry.target
    exact = lambda a, b: a == b  # noqa: E731
    near = lambda a, b: math.isclose(a, b, rel_tol=1e-9)  # noqa: E731
    if kind(spec) == "builtin":
        types = BUILTIN[path[len("builtin:"):]][1]
        if "height" not in types or "width" not in types:
            raise InputError(f"scene {spec}: has no height and width to render at the resolution {_WHAT} gives",
                             field=("scene", "prototype"))
        if "depth" in types and "depth" not in options:
            options["depth"] = repr(float(abs(geometry.layer_depths[0])))
    else:
        pitch, distance = geometry.panels[0]["pixel_pitch_mm"], geometry.viewing.viewer_distance_mm
        _fix(options, "fov", repr(math.degrees(2 * math.atan(width * pitch / (2 * distance)))), spec, near)
        if "baseline" in options:
            raise InputError(f"scene {spec}: option baseline and {_WHAT} (which sets view_slope) disagree: leave "
                             "baseline out", field=("scene", "prototype"))
        if geometry.slope > 0:
            _fix(options, "view_slope", repr(geometry.slope), spec, near)
    _fix(options, "height", height, spec, exact)
    _fix(options, "width", width, spec, exact)
    return f"{path}?{urlencode(options)}"


def resample_views(views: np.ndarray, height: int, width: int) -> np.ndarray:
    """``(views_y, views_x, h, w, c)`` views resampled to ``height × width`` with ``cv2.INTER_AREA``."""
    import cv2

    vy, vx, _, _, channels = views.shape
    out = np.empty((vy, vx, height, width, channels), dtype=np.float32)
    for j in range(vy):
        for i in range(vx):
            out[j, i] = cv2.resize(views[j, i], (width, height), interpolation=cv2.INTER_AREA).reshape(
                height, width, channels)
    return out


#: The options of a light field from files that resample its views (:func:`open_resampled`).
RESAMPLE_OPTIONS = ("height", "width")


def resampled(scene: Scene, height: int, width: int, name: str, warn: bool = False) -> Scene:
    """``scene`` (a light field from files) resampled to ``height × width`` and named ``name``.

    The disparities its files give scale with the width; the metadata records the resample. ``warn``: a
    ``FieldWarning`` where the resample changes the aspect ratio (by over 1 %).

    Raises
    ------
    InputError
        A scene that is not held as views in memory (nothing to resample), or one too large for the budget.
    """
    from hwdisplay.memory import check_allocation
    from hwdisplay.scenes.lightfield import LightFieldScene

    lat = scene.lattice
    if (lat.height, lat.width) == (height, width):
        return scene
    if not isinstance(scene, LightFieldScene):
        raise InputError(f"scene {scene.name}: {lat.width}x{lat.height} pixels, and {_WHAT} needs "
                         f"{width}x{height}: only light fields from files are resampled", field=("scene", "prototype"))
    if warn and not math.isclose(lat.width / lat.height, width / height, rel_tol=0.01):
        warnings.warn(FieldWarning(f"scene {scene.name}: {lat.width}x{lat.height} resampled to {width}x{height} for "
                                   "the prototype's panels changes its aspect ratio", field="scene"), stacklevel=3)
    check_allocation(f"scene {scene.name} resampled to {width}x{height}",
                     lat.views * height * width * lat.channels * 4, field="scene")
    factor = width / lat.width
    found = scene.depth_range()
    disparity = None if found is None else (found[0] * factor, found[1] * factor)
    metadata = {**scene.metadata, "resampled": {"from": [lat.width, lat.height], "to": [width, height],
                                                "interpolation": "cv2.INTER_AREA"}}
    return LightFieldScene(resample_views(scene.views, height, width), name, metadata, disparity)


def open_resampled(path: str, options: dict[str, str], spec: str) -> Scene:
    """The light field from files ``path`` opened with ``options``, resampled to the ``height`` and ``width``
    among them where given (both, positive integers): what :func:`fit_scene` names its scene with.

    Raises
    ------
    InputError
        Only one of ``height`` and ``width``, or a value that is not a positive integer (and what
        :func:`hwdisplay.scenes.lightfield.open_lightfield` raises).
    """
    from hwdisplay.scenes.base import positive_int
    from hwdisplay.scenes.lightfield import OPTIONS, open_lightfield, refuse_unknown

    refuse_unknown(path, options, (*OPTIONS, *RESAMPLE_OPTIONS))
    size = {key: options.pop(key) for key in RESAMPLE_OPTIONS if key in options}
    scene = open_lightfield(path, options)
    if not size:
        return scene
    if len(size) < len(RESAMPLE_OPTIONS):
        raise InputError(f"scene {spec}: a light field from files is resampled with both options height and width",
                         field="scene")
    height, width = (positive_int(size[key], f"scene {spec}: option {key}", field="scene")
                     for key in RESAMPLE_OPTIONS)
    return resampled(scene, height, width, scene.name)


def fit_scene(scene: Scene, geometry) -> Scene:
    """``scene`` (a light field from files) at the resolution of ``geometry``: resampled where it differs, and
    named ``PATH?…&height=H&width=W`` so that its name reopens it so (:func:`open_resampled`).

    Raises
    ------
    InputError
        A scene of another resolution that is not held as views in memory (nothing to resample), or options
        ``height``/``width`` in its specification that disagree with the prototype's.
    """
    height, width = geometry.target
    path, options = _split(scene.name)
    exact = lambda a, b: a == b  # noqa: E731
    _fix(options, "height", height, scene.name, exact)
    _fix(options, "width", width, scene.name, exact)
    return resampled(scene, height, width, f"{path}?{urlencode(options)}", warn=True)
