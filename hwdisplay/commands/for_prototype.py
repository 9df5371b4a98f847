"""``--prototype FILE`` on ``synth``, ``dryrun`` and ``animate``: the synthesis made for a prototype's geometry.

The prototype (:mod:`hwdisplay.drivers.prototype`, its ``[viewing]`` table) fixes what ``--layer-depths`` and
``--layer-scale`` would otherwise choose: the layer disparities per view step and one layer pixel per target
pixel (:mod:`hwdisplay.geometry`), and the target is made for its cone and at the resolution that gives layers
of exactly the panels' resolution (:mod:`hwdisplay.scenes.fitted`). An explicit ``--layer-depths``, a
``--layer-scale`` other than 1 or a ``--layers`` other than the panel count is refused, naming both. The
geometry is recorded in ``result.json`` as ``geometry``; ``play`` refuses a result made for another one
(:func:`hwdisplay.geometry.check_result_geometry`).
"""

from __future__ import annotations

import argparse
from pathlib import Path

from hwdisplay import registry
from hwdisplay.errors import InputError

HELP = ("synthesize for this prototype (TOML, calibration/example-prototype.toml): its [viewing] table and its "
        "panels' position_mm and pixel_pitch_mm fix the layer disparities, and the target is made for its field "
        "of view at the resolution that gives layers of exactly its panels' resolution (not with --layer-depths "
        "or --layer-scale)")


def add_option(p: argparse.ArgumentParser, help_text: str = HELP) -> None:
    """Add ``--prototype FILE``."""
    p.add_argument("--prototype", type=Path, metavar="FILE", help=help_text)


def _fix_options(args: argparse.Namespace, geometry) -> None:
    """Set the layer options of ``args`` to ``geometry``'s, refusing explicit ones that would conflict."""
    where = f"--prototype {args.prototype}"
    display = getattr(args, "display", "dual-layer")
    entry, count = registry.get(display), len(geometry.layer_depths)
    if entry.count is None:  # a display whose layers are not placed in a stack (its registry entry counts nothing)
        stacks = ", ".join(e.name for e in registry.entries() if e.count is not None)
        raise InputError(f"{where} makes the layers of a stack ({stacks}), not {display}")
    if entry.count.layers:  # the layer count is an option: its default is taken as "not given" (the panel count)
        given = getattr(args, entry.count.field)
        if given not in (count, entry.default(entry.count.field)):
            raise InputError(f"--{entry.count.field} {given} and {where} (which has {count} panels) disagree")
        setattr(args, entry.count.field, count)
    if getattr(args, "layer_depths", None) is not None and tuple(args.layer_depths) != geometry.layer_depths:
        raise InputError(f"--layer-depths {','.join(f'{d:g}' for d in args.layer_depths)} and {where} (which gives "
                         f"{','.join(f'{d:.6g}' for d in geometry.layer_depths)}) both place the layers: give one")
    if getattr(args, "layer_scale", 1.0) != 1.0:
        raise InputError(f"--layer-scale {args.layer_scale:g} and {where} (one layer pixel per target pixel, the "
                         "panels' resolution) both set the layers' resolution: give one")
    args.layer_depths, args.layer_scale = geometry.layer_depths, 1.0


def _load(args: argparse.Namespace):
    from hwdisplay.drivers.prototype import load_prototype

    prototype = load_prototype(args.prototype)
    display = getattr(args, "display", "dual-layer")
    counted = registry.get(display).count
    if counted is not None and not counted.layers and len(prototype.panels) != 2:  # a stack of two (dual-layer)
        raise InputError(f"--prototype {args.prototype} has {len(prototype.panels)} panel(s); a {display} display "
                         "needs 2 (or --display multilayer)")
    return prototype


def _geometry(args: argparse.Namespace, prototype, views: tuple[int, int]):
    from hwdisplay.geometry import prototype_geometry

    geometry = prototype_geometry(prototype, views)
    _fix_options(args, geometry)
    return geometry


def has_geometry(prototype) -> bool:
    """Whether every panel of ``prototype`` has a ``position_mm`` and a ``pixel_pitch_mm``."""
    return all(p.position_mm is not None and p.pixel_pitch_mm is not None for p in prototype.panels)


def open_still(args: argparse.Namespace, method: str, optional: bool = False):
    """The still target of ``synth``/``dryrun`` (:func:`hwdisplay.commands.runs.open_still`), made for
    ``--prototype`` where one is given; returns ``(scene, geometry)`` (``geometry`` ``None`` without one).
    ``optional`` (``dryrun``, whose prototype also only names the panels to simulate): a prototype whose panels
    lack ``position_mm`` or ``pixel_pitch_mm`` gives no geometry (the layers are then checked against its panels
    as before)."""
    from hwdisplay.commands import runs
    from hwdisplay.drivers.prototype import load_prototype
    from hwdisplay.scenes import fitted

    if args.prototype is None or (optional and not has_geometry(load_prototype(args.prototype))):
        return runs.open_still(args, method), None
    prototype = _load(args)
    if fitted.kind(args.scene) != "files":
        geometry = _geometry(args, prototype, fitted.spec_views(args.scene))
        args.scene = fitted.fitted_spec(args.scene, geometry)
        return runs.open_still(args, method), geometry
    if getattr(args, "layer_depths", None) is None:  # the footprint of one display, not of the placements tried
        args.layer_depths = (0.0,) * (len(prototype.panels))
        given = None
    else:
        given = args.layer_depths
    scene = runs.open_still(args, method)
    args.layer_depths = given
    geometry = _geometry(args, prototype, (scene.lattice.views_y, scene.lattice.views_x))
    scene = fitted.fit_scene(scene, geometry)
    runs.check_footprint(args, method, scene.lattice)
    return scene, geometry


def open_frames(args: argparse.Namespace) -> tuple[list, object]:
    """The frames of ``animate``'s target, made for ``--prototype`` where one is given; ``(frames, geometry)``."""
    from hwdisplay.frame_sequence import FrameScene
    from hwdisplay.scenes import fitted
    from hwdisplay.scenes.sequence import open_sequence

    if args.prototype is None:
        return open_sequence(args.scene), None
    prototype = _load(args)
    if fitted.kind(args.scene) != "files":
        geometry = _geometry(args, prototype, fitted.spec_views(args.scene))
        args.scene = fitted.fitted_spec(args.scene, geometry)
        return open_sequence(args.scene), geometry
    frames = open_sequence(args.scene)
    geometry = _geometry(args, prototype, (frames[0].lattice.views_y, frames[0].lattice.views_x))
    fits = [fitted.fit_scene(f.base, geometry) for f in frames]  # a resampled one is named so that it reopens so
    return [FrameScene(b, 0, f.name if b is f.base else b.name) for f, b in zip(frames, fits, strict=True)], geometry


def check_display(display, geometry) -> None:
    """Check that ``display``'s layers are exactly the panels' resolution (what the geometry promised)."""
    if geometry is None:
        return
    shape = tuple(display.stack.shape)
    if shape != geometry.layer_shape:
        raise InputError(f"the layers came out {shape[1]}x{shape[0]}, not the prototype's "
                         f"{geometry.layer_shape[1]}x{geometry.layer_shape[0]} (a bug: please report it)")


def record(geometry) -> dict[str, object]:
    """The ``result.json`` field of ``geometry``: ``{"geometry": …}``, or nothing without a prototype."""
    return {} if geometry is None else {"geometry": geometry.record()}
