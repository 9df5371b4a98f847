"""The paper's claim on content the project did not make: rendered light fields, rendered HDR frames with the
light source in view and an HDR photograph with a lossy file's small negatives, for every display family.

``python -m benchmarks.real_content`` (``--quick``: a small version; ``--seeds N``) prints two tables:

- Light fields rendered by Mitsuba 3 through the scene protocol (:mod:`hwdisplay.scenes.rendered`):
  ``builtin:cornell`` at 9 × 9 views of 128² pixels, 16 spp, and the ``checkers`` scene file of
  :mod:`benchmarks.rendered` (three textured planes at three depths) at 17 × 17 views of 64², 16 spp. On the
  rank-3 dual-layer display ``full``, then ``uniform`` and ``adaptive`` at
  5, 10 and 25 % of the rays; on the 4-layer multilayer stack at 5, 10 and 15 %. PSNR against the rendered
  target, rays rendered, wall seconds; every method averaged over the seeds (mean ± standard error). ``vs full``
  and ``adaptive − uniform`` are paired by seed (:func:`paired`: the mean of the per-seed differences ± their
  standard error): at one seed every method draws the same early rays and so, at the same placement
  iterations, chooses the same layer placement as ``full`` (at a budget whose early rays are capped,
  :data:`~hwdisplay.selection.EARLY_BUDGET_SHARE`, from fewer of them, which may choose another).
- HDR frames (Sec. 5.4) on 16 × 16 LEDs, 8-bit LCD: the Cornell box rendered as one 256² view with its ceiling
  light in view (lossless EXR), and a "photograph": the same box at 384², 64 spp, written as a half-float EXR
  with OpenEXR's lossy DWAA compression, so it carries the small negative values real files carry (clamped on
  reading, with one warning). ``full``, ``uniform`` and ``adaptive`` at 5, 10 and 25 % of the pixels,
  log-luminance PSNR, the options of ``hwdisplay hdr synth``; greedy and full once (seed 0), the sampled methods
  over the seeds.

Every target is rendered once and cached under ``benchmarks/out/real_content/`` (a tiled EXR of the views with
the renderer's depth range and peak in its header; the HDR frames as EXR files), so later runs and every solve
read the file instead of rendering again. Every method runs with ``hwdisplay synth``'s defaults (the layer
placement chosen on early samples, whose rays count; sampler, batch, stopping rules) but for the method, the
budget and the seed.
"""

from __future__ import annotations

import argparse
import time
import warnings
from pathlib import Path

import numpy as np
import OpenEXR

from benchmarks.common import OUT, STACK_LAYERS, description, machine, make_display, table
from benchmarks.rendered import checkers_xml
from hwdisplay import registry
from hwdisplay.hdr import make_backlight, open_hdr_target, run_hdr
from hwdisplay.io.images import write_exr
from hwdisplay.metrics import chunked_psnr
from hwdisplay.scenes import open_scene
from hwdisplay.scenes.lightfield import LightFieldScene, load_exr_tiled
from hwdisplay.selection import choose_display
from hwdisplay.stops import placement_iterations
from hwdisplay.synthesis import SynthesisOptions, SynthesisResult, synthesize, validation_size

CACHE = OUT / "real_content"
#: Light fields: name → (scene, views_y, views_x, height, width, spp), full and quick.
FIELDS = {"cornell": ("builtin:cornell", 9, 9, 128, 128, 16), "checkers": ("checkers", 17, 17, 64, 64, 16)}
QUICK_FIELDS = {"cornell": ("builtin:cornell", 5, 5, 32, 32, 8), "checkers": ("checkers", 9, 9, 32, 32, 4)}
#: HDR frames: name → (size, spp, lossy), full and quick.
FRAMES = {"cornell-light": (256, 16, False), "photo-dwaa": (384, 64, True)}
QUICK_FRAMES = {"cornell-light": (96, 8, False), "photo-dwaa": (128, 16, True)}
BUDGETS = {"dual-layer": (0.05, 0.10, 0.25), "multilayer": (0.05, 0.10, 0.15)}
HDR_BUDGETS = (0.05, 0.10, 0.25)
LEDS = (16, 16)
#: The checkers scene's views: 1 cm apart (as in benchmarks.rendered).
CHECKERS_OPTIONS = "baseline=0.01"


class CachedRender(LightFieldScene):
    """A rendered light field read back from its cache: the views, and the depth range and peak (the 99.9th
    percentile, so a light in view does not set the scale of the rest) the renderer gave for them. Each solve
    gets its own (a scene counts the rays it rendered and caches them)."""

    def __init__(self, views: np.ndarray, name: str, header: dict) -> None:
        super().__init__(views, name, disparity=(float(header["near"]), float(header["far"])))
        self._peak = float(header["peak"])

    def peak(self) -> float:
        """The renderer's 99.9th percentile of the radiance."""
        return self._peak


def render_field(name: str, spec: str, views_y: int, views_x: int, height: int, width: int, spp: int) -> Path:
    """Render every ray of one light field through the scene protocol once into ``CACHE`` (or find it there)."""
    path = CACHE / f"{name}_{views_y}x{views_x}_{height}x{width}_{spp}spp.exr"
    if path.exists():
        return path
    CACHE.mkdir(parents=True, exist_ok=True)
    query = f"views_y={views_y}&views_x={views_x}&height={height}&width={width}&spp={spp}"
    if spec == "checkers":
        xml = CACHE / f"checkers_{width}x{height}.xml"
        xml.write_text(checkers_xml(width, height))
        spec = f"{xml}?{query}&{CHECKERS_OPTIONS}"
    else:
        spec = f"{spec}?{query}"
    scene = open_scene(spec)
    lat = scene.lattice
    values = np.concatenate([scene.render(i) for i in lat.chunks()])
    views = values.reshape(views_y, views_x, height, width, 3)
    near, far = scene.depth_range()
    tiled = views.transpose(0, 2, 1, 3, 4).reshape(views_y * height, views_x * width, 3)
    write_exr(path, tiled, {"views_y": str(views_y), "views_x": str(views_x), "near": repr(near), "far": repr(far),
                            "peak": repr(scene.peak())})
    return path


def render_frame(name: str, size: int, spp: int, lossy: bool) -> Path:
    """Render the Cornell box's own view (its light in view) at ``size``² once into ``CACHE``: a float EXR, or
    with ``lossy`` a half-float EXR with DWAA compression (the small negatives of a real file)."""
    path = CACHE / f"{name}_{size}_{spp}spp.exr"
    if path.exists():
        return path
    CACHE.mkdir(parents=True, exist_ok=True)
    scene = open_scene(f"builtin:cornell?views_y=1&views_x=1&height={size}&width={size}&spp={spp}")
    image = np.concatenate([scene.render(i) for i in scene.lattice.chunks()]).reshape(size, size, 3)
    if lossy:
        header = {"compression": OpenEXR.DWAA_COMPRESSION, "type": OpenEXR.scanlineimage}
        OpenEXR.File(header, {"RGB": image.astype(np.float16)}).write(str(path))
    else:
        write_exr(path, image)
    return path


def mean_se(values: list[float]) -> tuple[float, float]:
    """Mean and standard error of the mean (0 for one value)."""
    a = np.asarray(values, dtype=np.float64)
    return float(a.mean()), float(a.std(ddof=1) / np.sqrt(a.size)) if a.size > 1 else 0.0


def paired(values: list[float], against: list[float]) -> str:
    """``values − against`` seed by seed: the mean of the per-seed differences ± their standard error, signed.

    Two methods at the same seed are paired: they share the seed's layer placement (chosen on the same early
    rays, :func:`~hwdisplay.selection.choose_display`) and its validation rays, so most of what moves one seed's
    PSNR moves the other's too. The standard error of the differences measures the methods' gap against the
    noise of that gap; combining the two means' errors as if independent (``hypot``) counts the seeds' common
    spread (the placement's, mostly) twice over and hides a lead the seeds all agree on.
    """
    mean, se = mean_se(list(np.subtract(values, against)))
    return f"{mean:+.2f} ± {se:.2f}"


def solve(views: LightFieldScene, header: dict, display: str, seed: int, **options) -> tuple[float, SynthesisResult]:
    """One synthesis on a fresh scene of the cached light field, its layers placed as ``hwdisplay synth`` places
    them by default (:func:`~hwdisplay.selection.choose_display` on early samples that count as the run's rays; a
    display whose registry entry counts nothing, pixel sharing, made as given, as ``synth`` makes it), and its
    PSNR against all of the light field."""
    scene = CachedRender(views.views, views.name, header)
    synthesis = SynthesisOptions(evaluate="none", seed=seed, **options)
    counted = registry.get(display).count
    if counted is None:
        model = make_display(scene, display, 0, None, seed)  # no count, no placement: the count is not applied
    else:
        stacked = STACK_LAYERS if counted.layers else None  # a stack of layers, or of two
        reserved = 0 if synthesis.ray_budget is None else validation_size(synthesis, scene.lattice.size)
        model = choose_display(scene, lambda depths, count: make_display(scene, display, count, depths, seed),
                               stacked, None, stacked or 3, placement_iterations(synthesis), seed,
                               ray_budget=synthesis.ray_budget, reserved=reserved).display
    result = synthesize(scene, model, synthesis)
    d = result.display
    psnr = chunked_psnr(scene.lattice.chunks(), d.forward, lambda i: scene.reference(i) * result.scale, d.psnr_peak,
                        d.squared_error)
    return psnr, result


def field_rows(name: str, path: Path, seeds: int) -> list[list[object]]:
    """Full, then uniform and adaptive at each budget over ``seeds`` seeds, on both displays."""
    views = load_exr_tiled(path)
    header = OpenEXR.File(str(path)).header()
    lat = views.lattice
    shape = f"{lat.views_y}x{lat.views_x}x{lat.height}²"
    rows = []
    for display, budgets in BUDGETS.items():
        fulls, seconds = [], []
        for seed in range(seeds):  # full too: its display's initial layers and its placement's early rays
            start = time.perf_counter()
            fulls.append(solve(views, header, display, seed, method="full")[0])
            seconds.append(time.perf_counter() - start)
        full_psnr, full_se = mean_se(fulls)
        rows.append([name, shape, display, "full", "100", f"{full_psnr:.2f} ± {full_se:.2f}", "0", "", lat.size,
                     float(np.mean(seconds))])
        for budget in budgets:
            measured: dict[str, list[float]] = {}
            for method in ("uniform", "adaptive"):
                psnrs, rays, seconds = [], [], []
                for seed in range(seeds):
                    start = time.perf_counter()
                    psnr, result = solve(views, header, display, seed, method=method, ray_budget=budget)
                    psnrs.append(psnr)
                    rays.append(result.scene.rays_rendered)
                    seconds.append(time.perf_counter() - start)
                mean, se = mean_se(psnrs)
                measured[method] = psnrs
                lead = "" if method == "uniform" else paired(psnrs, measured["uniform"])
                rows.append([name, shape, display, method, f"{100 * budget:g}", f"{mean:.2f} ± {se:.2f}",
                             paired(psnrs, fulls), lead, int(np.mean(rays)), float(np.mean(seconds))])
    return rows


def frame_rows(name: str, path: Path, seeds: int) -> list[list[object]]:
    """Greedy and full, then uniform and adaptive at each pixel budget over ``seeds`` seeds, on one HDR frame
    read as ``hwdisplay hdr synth`` reads it (negatives of lossy compression clamped, with a warning)."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        target = open_hdr_target([str(path)])
    note = "; ".join(str(w.message) for w in caught)
    if note:
        print(f"{name}: {note}")
    _, height, width, _ = target.frames.shape
    backlight = make_backlight(height, width, LEDS)
    pixels = height * width

    def one(method: str, budget: float | None, seed: int) -> tuple[float, float, float]:
        solver = "adaptive" if method == "uniform" else method
        options = SynthesisOptions(method="full" if method == "greedy" else method,
                                   samples_per_iteration=max(1000, pixels // 32), solver_iterations=20,
                                   max_iterations=30 if budget else 10, ray_budget=budget,
                                   sigma=(0.0, 0.0, 0.0, 3.0, 3.0), seed=seed)
        run = run_hdr(target, backlight, solver, options=options, lcd_bits=8)
        frame = run.frames[0]
        return frame["psnr_db"], 100 * frame["pixels_used_fraction"], run.wall_s

    rows = []
    full_psnr, used, wall = one("full", None, 0)
    greedy_psnr, _, greedy_wall = one("greedy", None, 0)
    size = f"{width}x{height}"
    rows.append([name, size, "greedy", "", f"{greedy_psnr:.2f}", f"{greedy_psnr - full_psnr:+.2f}", "", "",
                 greedy_wall])
    rows.append([name, size, "full", "100", f"{full_psnr:.2f}", "0", "", used, wall])
    for budget in HDR_BUDGETS:
        measured: dict[str, list[float]] = {}
        for method in ("uniform", "adaptive"):
            runs = np.array([one(method, budget, seed) for seed in range(seeds)])
            mean, se = mean_se(list(runs[:, 0]))
            measured[method] = list(runs[:, 0])
            lead = "" if method == "uniform" else paired(measured[method], measured["uniform"])
            rows.append([name, size, method, f"{100 * budget:g}", f"{mean:.2f} ± {se:.2f}",
                         f"{mean - full_psnr:+.2f}", lead, float(runs[:, 1].mean()), float(runs[:, 2].mean())])
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=description(__doc__))
    parser.add_argument("--quick", action="store_true", help="small light fields and frames (a minute or two)")
    parser.add_argument("--seeds", type=int, default=3, help="seeds of each sampled method (default 3)")
    args = parser.parse_args()
    started = time.perf_counter()
    fields = QUICK_FIELDS if args.quick else FIELDS
    frames = QUICK_FRAMES if args.quick else FRAMES
    rendered = {}
    for name, (spec, *lattice) in fields.items():
        start = time.perf_counter()
        rendered[name] = render_field(name, spec, *lattice)
        print(f"{name}: {rendered[name].name} ({time.perf_counter() - start:.1f} s to render or find)")
    light_fields = [row for name, path in rendered.items() for row in field_rows(name, path, args.seeds)]
    hdr_frames = []
    for name, settings in frames.items():
        hdr_frames += frame_rows(name, render_frame(name, *settings), args.seeds)
    print(f"machine: {machine()}; {args.seeds} seeds; the whole run {time.perf_counter() - started:.0f} s")
    print(table(["scene", "views", "display", "method", "% budget", "PSNR dB", "vs full (paired)",
                 "adaptive − uniform (paired)", "rays rendered", "wall s"], light_fields))
    print(f"\nHDR, {LEDS[0]}x{LEDS[1]} LEDs, 8-bit LCD, log-luminance PSNR:")
    print(table(["frame", "size", "method", "% budget", "PSNR dB", "vs full (seed 0)", "adaptive − uniform (paired)",
                 "% pixels", "wall s"], hdr_frames))


if __name__ == "__main__":
    main()
