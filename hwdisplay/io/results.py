"""The result directory of a synthesis run, written atomically.

Layout::

    result.json              the record (:mod:`hwdisplay.io.record`, kind ``light-field``: its header, then
                             SynthesisResult.summary)
    layers/front_MM.png      subframe MM of each layer: 16-bit PNG, linear transmittance in [0, 1] (gAMA 1.0)
    layers/front_MM.exr      the same as float32 EXR (back_MM.* likewise)
    layers/layers.exr        all of them in one multi-part float32 EXR: one part per layer (named as the
                             layer: front, back, …), subframe MM in its channels sMM.R, sMM.G, sMM.B
                             (sMM.Y for a grey layer)
    views/perceived.exr      the perceived light field in full (display.forward of every ray, float32),
                             the views tiled row-major with views_y/views_x attributes: the layout
                             hwdisplay.scenes.lightfield.load_exr_tiled reads, so it opens as a scene
                             (4 bytes × rays × channels before ZIP compression: the default builtin:planes,
                             21 × 21 views of 64 × 48 RGB, is 15.5 MiB, 4 MB on disk, 0.7 s to write; one
                             over MAX_PERCEIVED_BYTES is not written, with a warning)
    views/perceived_*.png    simulated perceived views (8-bit sRGB), beside target_*.png
    transparencies/*.png     multilayer only: print-ready layers (16 bit, gAMA 1.0, DPI, registration marks)
    density.png              where the solver's samples fell (log scale) over the target view in grey
    convergence.png          PSNR vs rays rendered and vs time, the estimate's standard-error band, the
                             target PSNR (where given)

Everything is written into a hidden sibling directory that replaces ``out`` at the end
(:func:`hwdisplay.io.outdir.atomic_directory`): an error or an interrupt leaves the earlier result or the
complete new one, never a partial one; only a directory hwdisplay wrote (its manifest,
``.hwdisplay-manifest.json``, lists everything in it) is replaced, and one run at a time writes it.
"""

from __future__ import annotations

import warnings
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np

from hwdisplay import registry
from hwdisplay.animation import Animation
from hwdisplay.io.images import linear_to_srgb, write_exr, write_exr_parts, write_png
from hwdisplay.io.outdir import atomic_directory
from hwdisplay.io.record import write_record
from hwdisplay.plots import convergence_plot, density_plot, perceived_timeline_plot
from hwdisplay.synthesis import SynthesisResult, json_ready
from hwdisplay.temporal import DEFAULT_SUBFRAME_HZ

#: The largest perceived light field written in full to ``views/perceived.exr`` (float32 bytes before
#: compression); beyond it the previews alone are written (the paper's 21 × 85 views of 840 × 525 would be 9 GiB).
MAX_PERCEIVED_BYTES = 512 << 20


def preview_views(result: SynthesisResult) -> list[tuple[int, int]]:
    """The views worth showing: the centre and the four corners (fewer for small view grids)."""
    lat = result.scene.lattice
    ys = sorted({0, (lat.views_y - 1) // 2, lat.views_y - 1})
    xs = sorted({0, (lat.views_x - 1) // 2, lat.views_x - 1})
    centre = ((lat.views_y - 1) // 2, (lat.views_x - 1) // 2)
    corners = [(y, x) for y in (ys[0], ys[-1]) for x in (xs[0], xs[-1])]
    return list(dict.fromkeys([centre, *corners]))


def _image(lat_shape: tuple[int, int], index: np.ndarray, radiance: Callable[[np.ndarray], np.ndarray]):
    values = radiance(index)
    return values.reshape(*lat_shape, values.shape[-1])


def layer_channels(frames: np.ndarray) -> dict[str, np.ndarray]:
    """A layer's subframes ``(M, H, W, C)`` as the channels of its part of ``layers/layers.exr``: ``sMM.R``,
    ``sMM.G``, ``sMM.B`` (``sMM.Y`` for C = 1), each ``(H, W)``."""
    names = "Y" if frames.shape[-1] == 1 else "RGB"
    return {f"s{m:02d}.{c}": frame[:, :, k] for m, frame in enumerate(frames) for k, c in enumerate(names)}


def write_layers(work: Path, display) -> None:
    """Write ``display``'s layers into the result folder ``work`` (see the module docstring):
    ``layers/NAME_MM.png`` (16-bit, linear), ``layers/NAME_MM.exr`` (float32) and ``layers/layers.exr`` (all of
    them, one part per layer); a refined result (:mod:`hwdisplay.refine`) writes its layers so too."""
    (work / "layers").mkdir(exist_ok=True)
    for name, frames in display.parameters().items():
        for m, frame in enumerate(frames):
            write_png(work / "layers" / f"{name}_{m:02d}.png", frame, bits=16, linear=True)
            write_exr(work / "layers" / f"{name}_{m:02d}.exr", frame.astype(np.float32))
    write_exr_parts(work / "layers" / "layers.exr",
                    {name: layer_channels(frames) for name, frames in display.parameters().items()})


def perceived_lightfield(result: SynthesisResult) -> np.ndarray:
    """The perceived light field of a result, tiled: ``(views_y·H, views_x·W, C)`` float32, view ``(vy, vx)``
    at rows ``vy·H …`` and columns ``vx·W …`` (the layout of ``load_exr_tiled``). One view row at a time."""
    lat = result.scene.lattice
    y, vx, x = np.mgrid[0 : lat.height, 0 : lat.views_x, 0 : lat.width]  # a view row, tiled: (H, VX, W)
    rows = [result.display.forward(lat.index(0, vy, vx.ravel(), y.ravel(), x.ravel())).astype(np.float32)
            for vy in range(lat.views_y)]
    return np.concatenate(rows).reshape(lat.views_y * lat.height, lat.views_x * lat.width, lat.channels)


def _grey(image: np.ndarray) -> np.ndarray:
    """A linear image ``(..., C)`` as display-encoded grey in [0, 1], scaled to its peak (a background)."""
    grey = image.mean(axis=-1)
    return linear_to_srgb(np.clip(grey / max(float(grey.max()), 1e-12), 0.0, 1.0))


def write_result(result: SynthesisResult, out: str | Path, print_dpi: float = 600.0, print_dots: int = 4, *,
                 command_line: Sequence[str] | None = None, previews: bool = True) -> Path:
    """Write the result directory of a synthesis run (see the module docstring); return its path.

    Multilayer results also get ``transparencies/LAYER.png``: print-ready sheets at ``print_dpi`` with
    ``print_dots`` printer dots per layer pixel (:mod:`hwdisplay.io.transparencies`). ``command_line`` is
    recorded in ``result.json`` as the command that made it (``None``: none). ``previews=False`` leaves out
    ``views/``, ``density.png`` and ``convergence.png`` (:func:`write_previews`): the layers, the sheets and
    ``result.json`` alone, all that ``play``, ``verify`` and ``refine`` read (``export`` then computes the
    perceived views from the layers)."""
    with atomic_directory(Path(out)) as work:
        write_layers(work, result.display)
        own_files = registry.get(result.display.name).get("files")  # multilayer: print-ready sheets, marks
        if own_files is not None:
            own_files(result.display, work, print_dpi=print_dpi, print_dots=print_dots)
        if previews:
            write_previews(work, result)
        write_record(work, "light-field", result.summary(), command_line)
    return Path(out)


def write_previews(work: Path, result: SynthesisResult) -> None:
    """Write a result's previews into its folder ``work``: ``views/`` (the perceived light field and the
    perceived and target preview views), ``density.png`` and ``convergence.png`` (see the module docstring)."""
    lat = result.scene.lattice
    display = result.display

    def target(index: np.ndarray) -> np.ndarray:
        return result.scene.reference(index) * result.scale

    (work / "views").mkdir()
    perceived_bytes = 4 * lat.size * lat.channels
    if perceived_bytes <= MAX_PERCEIVED_BYTES:
        write_exr(work / "views" / "perceived.exr", perceived_lightfield(result),
                  {"views_y": lat.views_y, "views_x": lat.views_x})
    else:
        warnings.warn(f"views/perceived.exr not written: the perceived light field is "
                      f"{perceived_bytes / 2**30:.1f} GiB of float32, more than {MAX_PERCEIVED_BYTES >> 20} MiB "
                      "(the previews are written)", stacklevel=3)
    if lat.height == 1:  # a 2D slice: show the epipolar image, views × pixels
        vx, x = np.mgrid[0 : lat.views_x, 0 : lat.width]
        index = lat.index(0, 0, vx.ravel(), 0, x.ravel())
        for label, fn in (("perceived", display.forward), ("target", target)):
            write_png(work / "views" / f"{label}_epi.png", _image((lat.views_x, lat.width), index, fn),
                      bits=8, srgb=True)
    else:
        for vy, vx in preview_views(result):
            index = lat.view_indices(0, vy, vx)
            for label, fn in (("perceived", display.forward), ("target", target)):
                write_png(work / "views" / f"{label}_{vy:02d}_{vx:02d}.png",
                          _image((lat.height, lat.width), index, fn), bits=8, srgb=True)
    _, _, svx, sy, sx = lat.coords(result.sample_index)
    every_ray = result.options.method == "full"
    if lat.height == 1:  # the epipolar image, views × pixels, under the samples per (view, x)
        density = np.bincount(svx * lat.width + sx, minlength=lat.views_x * lat.width)
        vx, x = np.mgrid[0 : lat.views_x, 0 : lat.width]
        background = _image((lat.views_x, lat.width), lat.index(0, 0, vx.ravel(), 0, x.ravel()), target)
        density_plot(work / "density.png", density.reshape(lat.views_x, lat.width), _grey(background),
                     "x (pixel)", "view", f"samples used by the solver ({result.sample_index.size} rays)",
                     every_ray)
    else:  # the centre view under the samples per pixel, all views pooled
        density = np.bincount(sy * lat.width + sx, minlength=lat.height * lat.width)
        centre = lat.view_indices(0, (lat.views_y - 1) // 2, (lat.views_x - 1) // 2)
        density_plot(work / "density.png", density.reshape(lat.height, lat.width),
                     _grey(_image((lat.height, lat.width), centre, target)), "x (pixel)", "y (pixel)",
                     f"samples per pixel, all views ({result.sample_index.size} rays)", every_ray)
    convergence_plot(work / "convergence.png", [(result.options.method, result.summary()["history"])],
                     lat.size, f"{display.name} on {result.scene.name}",
                     {"target (target_psnr)": result.options.target_psnr})


def write_animation(animation: Animation, out: str | Path, scene: str, *,
                    command_line: Sequence[str] | None = None) -> Path:
    """Write an animation: ``frames/NNN/`` (one result directory per frame, see :func:`write_result`),
    ``perceived.png`` (perceived PSNR at every subframe time) and ``result.json`` (kind ``animation``: the
    per-frame and per-transition metrics and each frame's record), atomically. ``command_line`` is recorded
    in every ``result.json`` (the animation's and its frames') as the command that made it."""
    out = Path(out)
    first = animation.frames[0]
    with atomic_directory(out) as work:
        (work / "frames").mkdir()
        for record in animation.frames:
            write_result(record.result, work / "frames" / f"{record.frame:03d}", command_line=command_line)
        m = animation.metrics
        perceived_timeline_plot(work / "perceived.png", m["subframe_psnr_db"], first.display.rank,
                                f"{animation.temporal}, filter {animation.filter.spec}: worst transition "
                                f"{m['worst_transition_psnr_db'] or float('nan'):.2f} dB", DEFAULT_SUBFRAME_HZ,
                                m["still_frame_psnr_db"], first.result.options.target_psnr)
        summary = {
            "display": first.display.name, "scene": scene, "frames": len(animation.frames),
            "temporal": animation.temporal, "filter": animation.filter.spec,
            "filter_taps": [float(g) for g in animation.filter.taps], "target_scale": animation.scale,
            "display_config": first.display.config(), "metrics": m,
            "frame_results": [{k: v for k, v in r.result.summary().items() if k not in ("history", "options")}
                              for r in animation.frames],
        }
        write_record(work, "animation", json_ready(summary), command_line)
    return out
