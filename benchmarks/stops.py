"""The stopping rules of the synthesis loop: adaptive with no budget and no target, and full with its
convergence stop, against full run for a fixed 30 iterations.

``python -m benchmarks.stops`` runs per case, with every default of the loop (the batch sized to the lattice,
the sampler the display calls for): ``--method adaptive`` (it stops when the validation estimate stops
rising), ``--method full`` (it stops when an iteration lowers the objective of Eq. 5 by less than
``--tolerance``) and ``--method full --tolerance 0 --max-iterations 30``. The PSNR is measured against the
whole target at the end. The kernels are compiled first (:func:`compile_kernels`), and ``full`` and its 30 fixed
iterations run ``--repeats`` times, alternating, their times the medians (:func:`measured`). It prints each run's
PSNR, rays rendered, iterations, stop, wall time and CPU seconds, then adaptive − full (the claim: at most 25 % of
the rays, within 0.5 dB) and full's stop against 30 iterations (within 0.05 dB, in at most a third of the time),
with the range of the pairs' time ratios.

The cases: the dual-layer display (rank 3) on the built-in 2D slice and 4D scene, the 4-layer stack on the
4D scene, and the dual-layer display on a 7 × 7-view HCI folder of 8-bit sRGB PNGs written from the 4D
scene (its layers at the scene's depths, which the folder does not carry). ``hci-0.3``, ``hci-0.8`` and
``hci-1.6`` are :mod:`benchmarks.placement`'s folders (9 × 9 views of 64 × 48 px at ±0.3, ±0.8 with its
range in ``parameters.cfg``, ±1.6 px per view step), their displays made as ``hwdisplay synth`` makes them
without ``--layer-depths`` (:func:`chosen`: the range and the placement are the program's choice).
"""

from __future__ import annotations

import tempfile
import time
from pathlib import Path

import numpy as np

from benchmarks.common import machine, parse_cases, run, table
from hwdisplay.io.images import write_png
from hwdisplay.scenes import open_scene

PLANES = "builtin:planes"
SMALL = "builtin:planes?views_y=7&views_x=7&height=24&width=32"
#: name -> (scene, display, layer depths or None for the scene's own)
CASES = {
    "slice2d": ("builtin:slice2d", "dual-layer", None),
    "planes4d": (PLANES, "dual-layer", None),
    "multilayer4d": (PLANES, "multilayer", None),
    "hci-folder": ("FOLDER", "dual-layer", "SMALL"),
    "hci-0.3": ("PLACEMENT", "dual-layer", (0.3, False)),
    "hci-0.8": ("PLACEMENT", "dual-layer", (0.8, True)),
    "hci-1.6": ("PLACEMENT", "dual-layer", (1.6, False)),
}
HEADER = ["case", "run", "PSNR dB", "% rendered", "iterations", "stop", "s", "CPU s"]
#: The runs of each case: label -> options.
RUNS = (("adaptive", {"method": "adaptive"}), ("full", {"method": "full"}),
        ("full, 30 fixed", {"method": "full", "tolerance": 0.0, "max_iterations": 30}))


def chosen(folder: str, options: dict) -> tuple:
    """``folder``'s scene and its display as ``hwdisplay synth`` makes them without ``--layer-depths``: rank 3,
    the range and the placement chosen on early samples (:func:`~hwdisplay.selection.choose_display`, whose
    rays count as the run's)."""
    from hwdisplay.displays.dual_layer import DualLayerDisplay
    from hwdisplay.selection import choose_display
    from hwdisplay.stops import placement_iterations
    from hwdisplay.synthesis import SynthesisOptions

    scene = open_scene(folder)
    iterations = placement_iterations(SynthesisOptions(**options))
    made = choose_display(scene, lambda depths, rank: DualLayerDisplay(scene.lattice, rank, tuple(depths), seed=0),
                          None, None, 3, iterations, 0)
    return scene, made.display


def in_process(spec: str, display: str, depths, options: dict) -> dict:
    """One run (:func:`benchmarks.common.run`, or on a :func:`chosen` display where ``display`` is ``chosen``),
    its figures: ``s`` its wall time, ``cpu`` the process's CPU seconds over the synthesis (all threads; on a
    machine others load, the steadier measure of the work)."""
    from hwdisplay.synthesis import SynthesisOptions, synthesize

    made = chosen(spec, options) if display == "chosen" else None
    tick = time.process_time()
    if made is None:
        result = run(spec, display=display, depths=depths, evaluate="final", **options)
    else:
        result = synthesize(made[0], made[1], SynthesisOptions(evaluate="final", **options))
    cpu = time.process_time() - tick
    s = result.summary()
    return {"psnr_db": result.psnr_db, "fraction": s["rays_rendered_fraction"], "iterations": s["iterations"],
            "stop": s["stop_reason"], "s": result.wall_s, "cpu": cpu}


def write_folder(folder: Path, spec: str) -> str:
    """``spec``'s views as an HCI folder (8-bit sRGB PNGs, parameters.cfg without a depth range)."""
    scene = open_scene(spec)
    lat = scene.lattice
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "parameters.cfg").write_text(f"[extrinsics]\nnum_cams_x = {lat.views_x}\nnum_cams_y = {lat.views_y}\n")
    for v in range(lat.views):
        view = scene.reference(lat.view_indices(0, *divmod(v, lat.views_x))).reshape(lat.height, lat.width, 3)
        write_png(folder / f"input_Cam{v:03d}.png", view, bits=8, srgb=True)
    return str(folder)


def compile_kernels() -> None:
    """Every run's numba kernels compiled before any run is timed: each method once on each display, untimed, on a
    small scene (without it the first case's ``full`` paid the over-relaxed kernels' compilation, 2.3 s, and
    slice2d's stop took 3.5 x its 30 fixed iterations)."""
    for display in ("dual-layer", "multilayer"):
        for _, options in RUNS:
            run(SMALL, display=display, evaluate="final", **{**options, "max_iterations": 2})


def case_source(name: str, tmp: Path) -> tuple[str, str, object]:
    """Case ``name``'s scene specification, display and layer depths (its folder written under ``tmp``)."""
    spec, display, depths = CASES[name]
    if spec == "FOLDER":
        return write_folder(tmp / "hci", SMALL), display, open_scene(SMALL).depth_range()
    if spec == "PLACEMENT":
        from benchmarks.placement import FOLDER_SCENE, write_hci

        source = open_scene(FOLDER_SCENE.format(depth=depths[0]))
        return str(write_hci(source, tmp / name, source.depth_range() if depths[1] else None)), "chosen", depths
    return spec, display, depths


def measured(spec: str, display: str, depths, repeats: int) -> dict[str, dict]:
    """Each of :data:`RUNS` on a case: ``adaptive`` once, then ``full`` and ``full, 30 fixed`` ``repeats`` times,
    alternating, which of the two goes first swapped every round (the runs are deterministic; a machine others
    load slows some of them, so each one's ``s`` and ``cpu`` are the medians, and ``full``'s ``ratios`` each
    pair's wall-time ratio)."""
    runs = {RUNS[0][0]: in_process(spec, display, depths, RUNS[0][1])}
    timed: dict[str, list[dict]] = {label: [] for label, _ in RUNS[1:]}
    for repeat in range(repeats):
        for label, options in RUNS[1:][:: 1 if repeat % 2 == 0 else -1]:  # the order swapped every other round
            timed[label].append(in_process(spec, display, depths, options))
    for label, results in timed.items():
        runs[label] = {**results[0], "s": float(np.median([r["s"] for r in results])),
                       "cpu": float(np.median([r["cpu"] for r in results]))}
    full, fixed = timed.values()
    runs["full"]["ratios"] = [f["s"] / x["s"] for f, x in zip(full, fixed, strict=True)]
    return runs


def main() -> None:
    args = parse_cases(__doc__, tuple(CASES), 1, "unused (one seed, 0)",
                       [("--repeats", {"type": int, "default": 3,
                                       "help": "alternating runs of full and of 30 fixed iterations, whose median "
                                               "times are compared (default 3)"})])
    if args.repeats < 1:
        raise SystemExit(f"--repeats must be at least 1, got {args.repeats}")
    print(f"\nstopping rules (every default of the loop, seed 0; full's times the medians of {args.repeats} "
          f"alternating runs) on {machine()}")
    compile_kernels()
    rows, claims = [], []
    with tempfile.TemporaryDirectory() as tmp:
        for name in args.cases:
            runs = measured(*case_source(name, Path(tmp)), args.repeats)
            for label, r in runs.items():
                rows.append([name if label == "adaptive" else "", label, r["psnr_db"], 100 * r["fraction"],
                             r["iterations"], r["stop"], r["s"], r["cpu"]])
            print(table(HEADER, rows[-len(runs):]), flush=True)
            adaptive, full, fixed = runs["adaptive"], runs["full"], runs["full, 30 fixed"]
            claims.append([name, 100 * adaptive["fraction"], adaptive["psnr_db"] - full["psnr_db"],
                           full["psnr_db"] - fixed["psnr_db"], f"{full['s'] / fixed['s']:.2f}",
                           f"{min(full['ratios']):.2f}-{max(full['ratios']):.2f}", f"{full['cpu'] / fixed['cpu']:.2f}"])
    print()
    print(table(HEADER, rows))
    print()
    print(table(["case", "adaptive % rendered", "adaptive - full dB", "full stop - 30 fixed dB",
                 "full stop time / 30 fixed", "pairs", "CPU s / 30 fixed"], claims))


if __name__ == "__main__":
    main()
