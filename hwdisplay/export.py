"""``hwdisplay export``: a result's views in a format other tools read, a Looking Glass quilt.

The views are the perceived light field or the target, one row of views (a quilt has horizontal parallax
only): of a light field with several rows of views, the central row ``(views_y - 1) // 2`` unless another
is asked for. The perceived views come from ``views/perceived.exr`` where the result has it (the perceived
light field in full, tiled as :func:`~hwdisplay.scenes.lightfield.load_exr_tiled` reads it); otherwise they
are computed from the stored float layers (``layers/NAME_MM.exr``) with the display's numpy forward model
(Eq. 6, 8, 13), the display rebuilt from ``display_config``: for a frame of an animation that is the
frame's own subframes, without what earlier frames add. The target is the result's scene reopened from
``result.json`` and scaled by its ``target_scale``, as the synthesis saw it.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np

from hwdisplay import registry
from hwdisplay.displays.base import DisplayModel
from hwdisplay.errors import InputError
from hwdisplay.io.images import read_exr
from hwdisplay.io.outdir import record_written
from hwdisplay.io.quilt import ASPECT_TOLERANCE, SUFFIXES, QuiltLayout, layout_for, parse_quilt_name, write_quilt
from hwdisplay.io.record import read_record
from hwdisplay.io.schema import check_light_field_record
from hwdisplay.rays import RayLattice

SOURCES = ("perceived", "target")


def read_summary(result_dir: Path) -> dict:
    """The ``result.json`` of a light-field result directory, checked against its schema
    (:func:`~hwdisplay.io.schema.check_light_field_record`).

    Raises
    ------
    InputError
        If the directory or its record is missing or unreadable, it is an animation, or the record is not a
        light-field result's (an HDR result, a field missing or out of range).
    """
    if (result_dir / "frames").is_dir():
        raise InputError(f"{result_dir}: an animation; export one of its frames ({result_dir}/frames/NNN)")
    summary = read_record(result_dir)
    check_light_field_record(summary, result_dir / "result.json")
    return summary


def _lattice(summary: dict) -> RayLattice:
    lat = summary["lattice"]
    return RayLattice(lat["views_y"], lat["views_x"], lat["height"], lat["width"], channels=lat["channels"])


def _stored_layer(result_dir: Path, name: str, subframes: int, shape: tuple[int, int], channels: int) -> np.ndarray:
    """Layer ``name``'s subframes ``(subframes, pixels, channels)`` from ``layers/NAME_MM.exr``, checked."""
    images = []
    for m in range(subframes):
        path = result_dir / "layers" / f"{name}_{m:02d}.exr"
        image = read_exr(path)
        if image.shape != (*shape, channels):
            raise InputError(f"{path}: is {image.shape[1]}x{image.shape[0]}x{image.shape[2]}, the display_config "
                             f"gives {shape[1]}x{shape[0]}x{channels}")
        images.append(image.reshape(-1, channels))
    return np.stack(images)


#: Reads one stored layer: ``(name, subframes, (height, width)) -> (subframes, pixels, channels)``.
LayerReader = Callable[[str, int, tuple[int, int]], np.ndarray]


def restore_dual_layer(lattice: RayLattice, config: dict, layer: LayerReader) -> DisplayModel:
    """A dual-layer display with the stored ``front`` and ``back`` as its layers (its registry entry's
    ``restore``)."""
    from hwdisplay.displays.dual_layer import DualLayerDisplay

    display = DualLayerDisplay(lattice, int(config["rank"]), tuple(config["layer_depths"]),
                               float(config["layer_scale"]), dtype=np.dtype(config.get("dtype", "float32")))
    for name in ("front", "back"):  # stored (M, pixels, C), held (pixels, M, C)
        stored = layer(name, display.rank, display.layer_shape)
        setattr(display, name, np.ascontiguousarray(stored.transpose(1, 0, 2), dtype=display.dtype))
    return display


def restore_multilayer(lattice: RayLattice, config: dict, layer: LayerReader) -> DisplayModel:
    """A multilayer display with the stored ``layer_N`` transmittances as its attenuation (its registry entry's
    ``restore``)."""
    from hwdisplay.displays.multilayer import MultilayerDisplay

    display = MultilayerDisplay(lattice, tuple(config["layer_depths"]), float(config["layer_scale"]),
                                float(config["min_transmittance"]))
    stored = [layer(f"layer_{n}", 1, display.stack.shape)[0] for n in range(display.layer_count)]
    display.attenuation = -np.log(np.maximum(np.stack(stored).astype(np.float64), np.finfo(np.float32).tiny))
    return display


def restore_pixel_sharing(lattice: RayLattice, config: dict, layer: LayerReader) -> DisplayModel:
    """A pixel-sharing display with the stored panels' time steps (its registry entry's ``restore``)."""
    from hwdisplay.displays.pixel_sharing import PixelSharingDisplay

    display = PixelSharingDisplay(lattice, int(config["factor"]), str(config.get("jumble", "tile")))
    display.front = layer("front", 2, display.panel_shape).astype(np.float64)
    display.back = layer("back", 2, display.panel_shape)[1].astype(np.float64)
    return display


def stored_display(result_dir: Path, summary: dict) -> DisplayModel:
    """The result's display, its parameters ξ the stored float layers: what its ``forward`` showed (its
    registry entry's ``restore``).

    Raises
    ------
    InputError
        If the display is not a light-field display that can be restored, its configuration is incomplete, or a
        layer file is missing or of another size than the configuration gives.
    """
    lattice, config, name = _lattice(summary), summary["display_config"], summary.get("display")
    restore = registry.get(name).get("restore") if name in registry.names() else None
    if restore is None:
        restorable = [e.name for e in registry.entries() if e.restore is not None]
        raise InputError(f"{result_dir}: a {name!r} result; export takes {', '.join(restorable[:-1])} and "
                         f"{restorable[-1]} results")

    def layer(layer_name: str, subframes: int, shape: tuple[int, int]) -> np.ndarray:
        return _stored_layer(result_dir, layer_name, subframes, shape, lattice.channels)

    try:
        return restore(lattice, config, layer)
    except InputError:  # a ValueError too, but one that names its cause
        raise
    except (KeyError, TypeError, ValueError) as error:
        raise InputError(f"{result_dir}/result.json: display_config lacks what the {name} display needs "
                         f"({error!r})") from None


def _row_indices(lattice: RayLattice, row: int) -> np.ndarray:
    """Flat ray indices of every view of view row ``row``, view-major: ``(views_x · height · width,)``."""
    vx, y, x = np.meshgrid(np.arange(lattice.views_x), np.arange(lattice.height), np.arange(lattice.width),
                           indexing="ij")
    return lattice.index(0, row, vx.ravel(), y.ravel(), x.ravel())


def row_views(result_dir: Path, summary: dict, source: str, row: int) -> np.ndarray:
    """The views of view row ``row`` of a result, ``(views_x, height, width, channels)`` float32 (see the
    module docstring for where they come from)."""
    lattice = _lattice(summary)
    shape = (lattice.views_x, lattice.height, lattice.width, lattice.channels)
    if source == "target":
        from hwdisplay.scenes import open_target

        if "scene" not in summary:
            raise InputError(f"{result_dir}/result.json: records no scene to reopen for source target", field="source")
        scene = open_target(summary["scene"], summary["display"])
        if scene.lattice != lattice:
            raise InputError(f"{result_dir}: scene {summary['scene']!r} no longer has the result's lattice "
                             f"{summary['lattice']}")
        scale = summary.get("target_scale")
        if isinstance(scale, bool) or not isinstance(scale, (int, float)) or not (np.isfinite(scale) and scale > 0):
            raise InputError(f"{result_dir}/result.json: 'target_scale' must be a positive number, got {scale!r}")
        return (scene.reference(_row_indices(lattice, row)) * np.float32(scale)).reshape(shape)
    perceived = result_dir / "views" / "perceived.exr"
    if perceived.is_file():
        from hwdisplay.scenes.lightfield import load_exr_tiled

        views = load_exr_tiled(perceived).views
        if views.shape != (lattice.views_y, *shape):
            raise InputError(f"{perceived}: holds views of shape {views.shape}, the result's lattice is "
                             f"{(lattice.views_y, *shape)}")
        return views[row]
    return stored_display(result_dir, summary).forward(_row_indices(lattice, row)).astype(np.float32).reshape(shape)


def quilt_path(out: Path | None, result_dir: Path, source: str, layout: QuiltLayout) -> Path:
    """Where the quilt goes: ``out`` (a file whose stem gains the quilt tag unless it has one, which must
    agree with ``layout``, or a folder), by default ``RESULT/SOURCE_qsCxRaA.png``.

    Raises
    ------
    InputError
        If ``out`` is not ``.png``/``.exr``, its folder does not exist, or its quilt tag disagrees with the
        layout.
    """
    if out is None or out.is_dir():
        return (out or result_dir) / f"{source}_{layout.tag()}.png"
    if not out.parent.is_dir():
        raise InputError(f"out {out}: no folder {out.parent}", field="out")
    if out.suffix.lower() not in SUFFIXES:
        raise InputError(f"out {out}: a quilt is written as .png (8-bit sRGB) or .exr (float)", field="out")
    named = parse_quilt_name(out)
    if named is None:
        return out.with_name(f"{out.stem}_{layout.tag()}{out.suffix}")
    if (named.columns, named.rows) != (layout.columns, layout.rows) or (
            named.aspect is not None and abs(named.aspect / layout.aspect - 1) > ASPECT_TOLERANCE):
        raise InputError(f"out {out}: its name says {named.tag()}, but the quilt is {layout.tag()}; name it "
                         "without the tag to have it added", field="out")
    return out


#: The first bytes of each quilt format's files: what an earlier quilt at the output path begins with.
_MAGIC = {".png": b"\x89PNG\r\n\x1a\n", ".exr": b"\x76\x2f\x31\x01"}


def _check_overwrite(path: Path) -> None:
    """Raise ``InputError`` unless ``path`` is new or an earlier image of its format (an earlier quilt, replaced):
    never a folder, a link or another program's file."""
    if path.is_symlink() or path.is_dir():
        raise InputError(f"out {path}: is a {'link' if path.is_symlink() else 'folder'}; not overwritten", field="out")
    if path.exists():
        with path.open("rb") as stream:
            if stream.read(8)[:len(_MAGIC[path.suffix.lower()])] != _MAGIC[path.suffix.lower()]:
                raise InputError(f"out {path}: exists and is not a {path.suffix.lower()[1:].upper()} image; "
                                 "not overwritten", field="out")


def export_quilt(result_dir: str | Path, source: str = "perceived", out: str | Path | None = None,
                 row: int | None = None) -> tuple[Path, QuiltLayout, int]:
    """Write one row of a result's views as a Looking Glass quilt (:mod:`hwdisplay.io.quilt`), listed in the
    manifest of the result directory it is written into (:func:`~hwdisplay.io.outdir.record_written`), so that a
    later ``synth --out`` there may still replace the result.

    Parameters
    ----------
    result_dir
        A light-field result directory of ``hwdisplay synth``.
    source
        ``perceived`` (what the display shows) or ``target``.
    out
        The quilt file (``.png``: 8-bit sRGB; ``.exr``: float32 linear) or a folder; see :func:`quilt_path`.
    row
        The view row; default the central one.

    Returns
    -------
    path, layout, row
        The file written, its layout (one tile per view, as near square as the view count allows) and the
        row of views it holds.

    Raises
    ------
    InputError
        For a bad result, source, row or output name.
    """
    result_dir = Path(result_dir)
    if source not in SOURCES:
        raise InputError(f"source must be one of {', '.join(SOURCES)}, got {source!r}", field="source")
    summary = read_summary(result_dir)
    lattice = _lattice(summary)
    row = (lattice.views_y - 1) // 2 if row is None else row
    if not 0 <= row < lattice.views_y:
        raise InputError(f"row must be a view row 0-{lattice.views_y - 1} of the result's "
                         f"{lattice.views_y} x {lattice.views_x} views, got {row}", field="row")
    layout = layout_for(lattice.views_x, lattice.height, lattice.width)
    path = quilt_path(None if out is None else Path(out), result_dir, source, layout)
    _check_overwrite(path)
    views = row_views(result_dir, summary, source, row)
    write_quilt(path, views, layout)
    record_written(path)  # a quilt in the result directory (the default) does not keep a later run from replacing it
    return path, layout, row
