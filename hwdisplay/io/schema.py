"""The schema of ``result.json``, one per kind of result, checked before any reader uses a record.

The record is written and read by :mod:`hwdisplay.io.record` (which checks its header: ``format_version``,
``kind``, ``hwdisplay_version``, ``command_line``); three kinds are written (``hwdisplay/io/results.py``,
``hwdisplay/io/hdr_results.py``):

* a light-field result (``synth``, ``dryrun``, a frame of an animation): ``display`` a light-field display
  of :mod:`hwdisplay.registry`, ``lattice`` (the target's ray lattice), ``display_config`` (the display's
  configuration, checked by its registry entry's ``geometry``; for stacked layers the geometry of
  :class:`~hwdisplay.displays.layers.LayerStack`, which
  must be the one its ``layer_depths``, ``layer_scale`` and ``lattice`` give, for pixel sharing the panel
  size its ``factor`` gives), ``scene`` and ``target_scale`` where present;
* an animation (``animate``): ``display``, ``frames`` and ``display_config`` with its ``rank``, one light-field
  result per frame in ``frames/NNN/`` (``000`` to ``frames - 1``, no other folder there);
* an HDR result (``hdr synth``): ``display: "hdr"``, ``frames``, ``lcd_size`` and ``led_grid`` where present.

A record edited by hand into something else (``layer_shape: 5``, ``margin: [-5, -5]``, ``layer_scale: 0``) is
refused naming the file, the field and the value, before the layers are read or played: the observer and the
player would otherwise look through the wrong geometry without a word.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

from hwdisplay import registry
from hwdisplay.errors import InputError
from hwdisplay.io.numbered import natural_key

_LATTICE_KEYS = ("frames", "views_y", "views_x", "height", "width", "channels")


def _integer(value: object, low: int = 1) -> bool:
    return isinstance(value, int) and not isinstance(value, bool) and value >= low


def _number(value: object) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)


def _pair(value: object, low: int) -> bool:
    return isinstance(value, list) and len(value) == 2 and all(_integer(v, low) for v in value)


def _field(path: Path, name: str, value: object, expected: str) -> InputError:
    return InputError(f"{path}: {name} must be {expected}, got {json.dumps(value)[:80]}")


def _display(record: dict, path: Path, displays: tuple[str, ...]) -> str:
    display = record.get("display")
    if display in displays:
        return display
    got = repr(display)[:40]
    if displays == registry.names("hdr"):
        raise InputError(f"{path}: display is {got}, not 'hdr' (play other results with `hwdisplay play`)")
    hint = " (an HDR result? play it with hwdisplay hdr play)" if display in registry.names("hdr") else ""
    raise InputError(f"{path}: display is {got}, not one of {', '.join(displays)}{hint}")


def _rank(config: dict, path: Path, display: str) -> int:
    rank = config.get("rank")
    fixed = registry.get(display).rank
    if not _integer(rank) or (fixed is not None and rank != fixed):
        raise _field(path, "display_config.rank", rank, f"{fixed} for {display}" if fixed else "an integer >= 1")
    return rank


def _config(record: dict, path: Path) -> dict:
    config = record.get("display_config")
    if not isinstance(config, dict):
        raise _field(path, "display_config", config, "an object")
    return config


def check_light_field_record(record: dict, path: Path) -> dict:
    """Check a light-field result's record (see the module docstring); return its ``display_config``.

    Raises
    ------
    InputError
        Naming ``path``, the field and its value, where a field is missing, of the wrong type or out of range,
        or the layer geometry is not the one the record's depths, scale and lattice give.
    """
    from hwdisplay.rays import RayLattice

    display = _display(record, path, registry.names())
    lattice = record.get("lattice")
    if not isinstance(lattice, dict) or not all(_integer(lattice.get(k)) for k in _LATTICE_KEYS):
        raise _field(path, "lattice", lattice, f"an object of positive integers {', '.join(_LATTICE_KEYS)}")
    config = _config(record, path)
    _rank(config, path, display)
    if "scene" in record and not isinstance(record["scene"], str):
        raise _field(path, "scene", record["scene"], "a string")
    if "target_scale" in record and not (_number(record["target_scale"]) and record["target_scale"] > 0):
        raise _field(path, "target_scale", record["target_scale"], "a positive number")
    if not _pair(config.get("layer_shape"), 1):
        raise _field(path, "display_config.layer_shape", config.get("layer_shape"),
                     "[height, width], two integers >= 1")
    lat = RayLattice(*(lattice[k] for k in ("views_y", "views_x", "height", "width")), frames=lattice["frames"],
                     channels=lattice["channels"])
    expected = registry.get(display).get("geometry")(config, lat, path)
    for key in ("layer_shape", "margin"):
        if key in expected and list(config[key]) != list(expected[key]):
            shown = [f"{v[1]}x{v[0]}" if key == "layer_shape" else str(list(v)) for v in (config[key], expected[key])]
            raise InputError(f"{path}: display_config.{key} is {shown[0]}, but its lattice and layer geometry give "
                             f"{shown[1]} (the record was changed?)")
    return config


def layer_names(record: dict) -> list[str]:
    """The layer names a checked light-field record's display has, front first (its registry entry's)."""
    return list(registry.get(record["display"]).get("layer_names")(record["display_config"]))


def front_back(config: dict) -> list[str]:
    """The layers of a display of two: ``front``, ``back``."""
    return ["front", "back"]


def numbered_layers(config: dict) -> list[str]:
    """The layers of a stack of ``config["layers"]``: ``layer_0`` (the front) to ``layer_{N-1}``."""
    return [f"layer_{n}" for n in range(config["layers"])]


def sharing_geometry(config: dict, lat, path: Path) -> dict:
    """Check a pixel-sharing ``display_config`` (``factor``, ``jumble``); the panel size its factor gives."""
    from hwdisplay.displays.pixel_sharing import JUMBLES

    factor = config.get("factor")
    if not _integer(factor, 2):
        raise _field(path, "display_config.factor", factor, "an integer >= 2")
    if "jumble" in config and config["jumble"] not in JUMBLES:
        raise _field(path, "display_config.jumble", config["jumble"], f"one of {', '.join(JUMBLES)}")
    return {"layer_shape": [-(-lat.height // factor), -(-lat.width // factor)]}


def pair_geometry(config: dict, lat, path: Path) -> dict:
    """Check the ``display_config`` of two stacked layers (dual-layer); the geometry :func:`layer_geometry` gives."""
    return layer_geometry(config, lat, path, 2)


def stack_geometry(config: dict, lat, path: Path) -> dict:
    """Check the ``display_config`` of ``layers`` >= 2 stacked layers (multilayer); see :func:`layer_geometry`."""
    count = config.get("layers")
    if not _integer(count, 2):
        raise _field(path, "display_config.layers", count, "an integer >= 2")
    return layer_geometry(config, lat, path, count)


def layer_geometry(config: dict, lat, path: Path, count: int) -> dict:
    """Check the ``layer_depths`` (``count`` of them), ``layer_scale`` and ``margin`` of a stack of layers over
    the lattice ``lat``; the geometry they give (:meth:`~hwdisplay.displays.layers.LayerStack.config`)."""
    from hwdisplay.displays.layers import LayerStack

    depths, scale = config.get("layer_depths"), config.get("layer_scale", 1.0)
    if not (isinstance(depths, list) and len(depths) == count and all(_number(d) for d in depths)):
        raise _field(path, "display_config.layer_depths", depths, f"a list of {count} finite numbers")
    if not (_number(scale) and 0 < scale <= 16):
        raise _field(path, "display_config.layer_scale", scale, "a number in (0, 16]")
    if not _pair(config.get("margin"), 0):
        raise _field(path, "display_config.margin", config.get("margin"), "[y, x], two integers >= 0")
    try:
        return LayerStack(lat, tuple(depths), scale).config()
    except InputError as error:
        raise InputError(f"{path}: display_config: {error}") from None


def check_layer_files(record: dict, path: Path, shapes: dict[str, tuple[int, int]]) -> None:
    """Check the layer images found beside a checked light-field record: its display's layer names, each
    ``(height, width)`` the record's ``layer_shape``.

    Raises
    ------
    InputError
        Naming the record and the layer where the names or sizes disagree.
    """
    names = layer_names(record)
    if sorted(shapes) != sorted(names):
        raise InputError(f"{path}: a {record['display']} result has layers {', '.join(names)}, the files are "
                         f"{', '.join(shapes) or 'none'}")
    expected = tuple(record["display_config"]["layer_shape"])
    for name, shape in shapes.items():
        if tuple(shape) != expected:
            raise InputError(f"{path}: layer {name!r} is {shape[1]}x{shape[0]}, but layer_shape is "
                             f"{expected[1]}x{expected[0]}")


def check_animation_record(record: dict, path: Path) -> int:
    """Check an animation's record (see the module docstring); return its rank M.

    Raises
    ------
    InputError
        Naming ``path``, the field and its value.
    """
    display = _display(record, path, registry.names())
    frames = record.get("frames")
    if not _integer(frames):
        raise _field(path, "frames", frames, "an integer >= 1")
    folder = path.parent / "frames"
    held = {p.name for p in folder.iterdir() if p.is_dir()} if folder.is_dir() else set()
    if len(held) != frames:  # before a set of `frames` names is made: a tampered count may be huge
        raise InputError(f"{path}: frames is {frames}, but {folder} holds {len(held)} frame folder(s)")
    stray = sorted(held - {f"{n:03d}" for n in range(frames)}, key=natural_key)
    if stray:
        raise InputError(f"{path}: frames is {frames}, but {folder} holds {', '.join(stray[:3])}, not only the "
                         f"frame folders 000 to {frames - 1:03d}")
    return _rank(_config(record, path), path, display)


def check_hdr_record(record: dict, path: Path) -> int:
    """Check an HDR result's record (see the module docstring); return its frame count.

    Raises
    ------
    InputError
        Naming ``path``, the field and its value.
    """
    _display(record, path, registry.names("hdr"))
    if not _integer(record.get("frames")):
        raise _field(path, "frames", record.get("frames"), "a positive integer")
    for key, what in (("lcd_size", "[width, height]"), ("led_grid", "[columns, rows]")):
        if record.get(key) is not None and not _pair(record[key], 1):
            raise _field(path, key, record[key], f"{what}, two positive integers")
    return record["frames"]
