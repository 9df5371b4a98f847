"""Solver speed: ray-updates per second of each display family's update on the numpy reference path, on
the fused numba kernels and (dual-layer) on the GL compute shader (``--kernels``), at three lattice sizes,
side by side in one run; a memory-bandwidth floor measured in the same run; memory per ray; the re-solve
rate of a panel-sized frame; ``full``'s over-relaxed, safeguarded update against a plain one and against the
tests' numpy check after every update (``--safeguard``: only that table); the time of ``full`` on planes4d
(dual-layer and 4-layer stack) and of the dual-layer ``adaptive`` to the same PSNR on the default path.

``python -m benchmarks.solver_speed [FAMILY …]`` (``--quick``: the two smaller sizes and no frame or synthesis runs). A
ray-update is one ray's share of one solver iteration: for the dual-layer display one multiplicative update
of both layers (Eq. 9), for the multilayer stack one SART sweep over all subsets (Eq. 7), for pixel sharing
one update of both panels (Eq. 13). Every ray of the lattice is in the sample set but in one row. The floor is one
in-order ``np.take`` of the values of one layer that each ray reads (rank 3 × RGB float32 for dual-layer,
RGB float64 otherwise), in the lattice's order; "gathers" is an update's time in such gathers. "B/ray" is
the design's arrays (the sample set's geometry and back-projection structure) per ray, in bytes. The
dual-layer kernels sum over the rays' distinct (front, back) pixel pairs ("rays/pair": how many rays share
one); a 10 % random sample set (what adaptive solves on) shows the kernels where few rays share one. The
GL path (dual-layer only) runs on whatever the headless context offers, named in the tables (llvmpipe on the
CPU cores: "no GPU available"). Then a 5 × 5-view 840 × 525 frame re-solved from a warm start, one update per
new frame, frames per second (on the GL path also solved on the virtual panel's own context and shown from
there: :mod:`hwdisplay.gl_show`).
"""

from __future__ import annotations

import argparse
import dataclasses
import functools
import sys
import time

import numpy as np
import scipy.sparse as sp
from hwdisplay.drivers.panels import VirtualOutput
from hwdisplay.drivers.prototype import Prototype
from hwdisplay.drivers.timing import VblankClock

from benchmarks.common import description, machine, table
from benchmarks.compare import DENSE, DUAL_FULL, DUAL_SAMPLED, STACK_FULL
from hwdisplay.displays.dual_layer import DualLayerDisplay
from hwdisplay.displays.gl_kernels import device
from hwdisplay.displays.multilayer import MultilayerDisplay
from hwdisplay.displays.pixel_sharing import PixelSharingDisplay
from hwdisplay.gl_show import PanelSolve
from hwdisplay.scenes import open_scene
from hwdisplay.solvers.relaxation import FULL_RELAXATION, safeguarded
from hwdisplay.synthesis import SynthesisOptions, synthesize
from tests.reference_safeguard import checked_each

#: Light-field sizes (views per axis) of the planes scene at 48 × 32 pixels; 41 × 41 (2.58 M rays) is the
#: paper's angular density (planes4d) and the largest that fits the solve of every path here in minutes.
VIEWS = (11, 21, 41)
#: Image sizes (height, width) of pixel sharing (one view).
IMAGES = ((192, 256), (384, 512), (768, 1024))
#: The re-solved frame of the GPU claim: 5 × 5 views of 840 × 525 pixels.
FRAME = "builtin:planes?views_y=5&views_x=5&height=525&width=840"


def nbytes(value) -> int:
    """Bytes of the arrays in a design (dataclasses, lists and tuples of arrays and sparse matrices)."""
    if isinstance(value, np.ndarray):
        return value.nbytes
    if sp.issparse(value):
        return value.data.nbytes + value.indices.nbytes + value.indptr.nbytes
    if dataclasses.is_dataclass(value):
        return sum(nbytes(getattr(value, f.name)) for f in dataclasses.fields(value))
    if isinstance(value, (list, tuple)):
        return sum(nbytes(v) for v in value)
    return 0


def seconds(call, repeat: int = 3) -> float:
    """The best of ``repeat`` timings of ``call()``."""
    best = np.inf
    for _ in range(repeat):
        start = time.perf_counter()
        call()
        best = min(best, time.perf_counter() - start)
    return best


def per_update(solver) -> float:
    """Seconds per solver iteration: one warm-up call (compiles the kernels), then enough iterations in one
    call for about 2 s (at least 1, at most 30), the best of 3 such calls where one takes under 1 s (as the
    floor is the best of 3: on cores shared with other jobs both see their quietest moment)."""
    solver.step()
    first = seconds(solver.step, repeat=1)
    iterations = int(np.clip(round(2.0 / max(first, 1e-6)), 1, 30))
    return seconds(lambda: solver.run(iterations), repeat=3 if iterations * first < 1.0 else 1) / iterations


def wall_and_cpu(call) -> tuple[float, float]:
    """Wall and CPU seconds (the process's, all threads) of one ``call()``."""
    wall, cpu = time.perf_counter(), time.process_time()
    call()
    return time.perf_counter() - wall, time.process_time() - cpu


def floor(values: np.ndarray, of_ray: np.ndarray) -> float:
    """Seconds of one in-order gather of ``values`` rows for every ray (the bandwidth floor)."""
    out = np.empty((of_ray.size, values.shape[1]), dtype=values.dtype)
    return seconds(lambda: np.take(values, of_ray, axis=0, out=out))


def case(family: str, size) -> tuple[object, np.ndarray, np.ndarray]:
    """The scene, every ray and its target for one family and size."""
    if family == "pixel-sharing":
        scene = open_scene(f"builtin:planes?views_y=1&views_x=1&height={size[0]}&width={size[1]}")
    else:
        scene = open_scene(f"builtin:planes?views_y={size}&views_x={size}&height=32&width=48")
    index = np.arange(scene.lattice.size)
    return scene, index, scene.reference(index)


def make(family: str, scene, kernels: str):
    """A display of ``family`` for ``scene`` on the solver path ``kernels``."""
    if family == "dual-layer":
        return DualLayerDisplay.for_scene(scene, rank=3, kernels=kernels)
    if family == "multilayer":
        return MultilayerDisplay.for_scene(scene, 4, kernels=kernels)
    display = PixelSharingDisplay(scene.lattice, kernels=kernels)
    display.default_solver().prepass(scene.lattice.chunks(), scene.reference)
    return display


def gather_floor(family: str, display, design) -> float:
    """:func:`floor` for one layer of ``family``'s design."""
    if family == "dual-layer":
        k = display.rank * display.lattice.channels
        of_ray = np.concatenate([chunk.front_of_ray for chunk in design.chunks])
        return floor(display.front[design.front].reshape(-1, k), of_ray)
    if family == "multilayer":
        return floor(display.attenuation[0, design.touched[0]], design.local[:, 0])
    return floor(display.back, design.back)


#: The display families measured.
FAMILIES = ("dual-layer", "multilayer", "pixel-sharing")


def speed_rows(families, quick: bool) -> list[list[object]]:
    """Ray-updates per second per family, size and path, with the floor of the same run."""
    rows = []
    cases = [("dual-layer", size, 1.0) for size in VIEWS] + [("dual-layer", VIEWS[-1], 0.1)]
    cases += [("multilayer", size, 1.0) for size in VIEWS] + [("pixel-sharing", size, 1.0) for size in IMAGES]
    for family, size, share in cases:
        if family not in families or quick and size in (VIEWS[-1], IMAGES[-1]):
            continue
        scene, index, target = case(family, size)
        if share < 1:  # a sparse sample set, as adaptive solves on: few rays share a pixel pair
            keep = np.sort(np.random.default_rng(0).choice(index.size, int(share * index.size), replace=False))
            index, target = index[keep], target[keep]
        rate, memory = {}, {}
        for kernels in ("numpy", "numba", "gl") if family == "dual-layer" else ("numpy", "numba"):
            display = make(family, scene, kernels)
            solver = display.default_solver().set_samples(index, target)
            design = solver.design
            rate[kernels] = index.size / per_update(solver)
            memory[kernels] = nbytes(design) / index.size
            if kernels == "numba":
                gather = gather_floor(family, display, design)
                pairs = f"{index.size / design.pairs.by_front.weight.size:.1f}" if family == "dual-layer" else "-"
        label = f"{size}x{size} views" if family != "pixel-sharing" else f"{size[1]}x{size[0]} px"
        label += f", {share:.0%} of rays" if share < 1 else ""
        best = max(rate.values())
        rows.append([family, label, index.size, rate["numpy"] / 1e6, rate["numba"] / 1e6,
                     f"{rate['gl'] / 1e6:.2f}" if "gl" in rate else "-", best / rate["numpy"],
                     index.size / gather / 1e6, index.size / gather / best, memory["numpy"], memory["numba"], pairs])
        print(f"  {family} {label}: {best / rate['numpy']:.1f} x", file=sys.stderr, flush=True)
    return rows


HEADER = ["display", "lattice", "rays", "numpy M/s", "numba M/s", "gl M/s", "best / numpy", "floor M/s",
          "gathers", "B/ray numpy", "B/ray numba", "rays/pair"]


#: The lattices of the safeguard table: builtin:cornell's as ``benchmarks.rendered`` solves it (9 × 9 views of
#: 128 × 128, on the planes scene: no rendering) and planes4d.
SAFEGUARD_CASES = (("cornell-sized, 9x9 views 128x128", "builtin:planes?views_y=9&views_x=9&height=128&width=128"),
                   ("planes4d, 41x41 views 48x32", DENSE))
#: The updates of the safeguard table: (label, w, the check of the over-relaxed updates).
SAFEGUARD_UPDATES = (("plain (Eq. 9, w = 1)", 1.0, safeguarded),
                     ("over-relaxed, safeguarded", FULL_RELAXATION, safeguarded),
                     ("over-relaxed, numpy check after each", FULL_RELAXATION, checked_each))


def safeguard_rows(rounds: int = 7) -> list[list[object]]:
    """``full``'s update on every ray of each :data:`SAFEGUARD_CASES` lattice (rank-3 dual-layer, numba, float32,
    seed 0): ms per update of the plain update, of the over-relaxed one safeguarded on the update's own pass
    (:func:`~hwdisplay.solvers.relaxation.safeguarded`) and checked by the tests' numpy reference (the objective
    in numpy on its own after every update, the power in the kernel: ``tests.reference_safeguard.checked_each``),
    with the updates taken back. Each from the same start, compiled first; then ``rounds`` rounds of a run of each
    in turn (about 0.3 s each; interleaved, so that all see the same load), the best round of each, in wall
    and in CPU time (all threads: steadier on cores other jobs share)."""
    rows = []
    for label, spec in SAFEGUARD_CASES:
        scene = open_scene(spec)
        index = np.arange(scene.lattice.size)
        target = scene.reference(index)
        solvers = []
        for _, relaxation, check in SAFEGUARD_UPDATES:
            solver = DualLayerDisplay.for_scene(scene, rank=3, seed=0).default_solver().set_samples(index, target)
            solver.relaxation, solver.safeguard = relaxation, check
            solver.run(1)
            solvers.append(solver)
        per_run = int(np.clip(round(0.3 / seconds(solvers[0].step, repeat=1)), 1, 30))
        wall, cpu = np.array([[wall_and_cpu(functools.partial(solver.run, per_run)) for solver in solvers]
                              for _ in range(rounds)]).min(axis=0).T / per_run
        made = 1 + rounds * per_run  # the over-relaxed solvers' updates: the compiling one, then the rounds'
        for (name, relaxation, _), solver, each, used in zip(SAFEGUARD_UPDATES, solvers, wall, cpu, strict=True):
            rows.append([label, name, index.size, 1e3 * each, each / wall[0], 1e3 * used, used / cpu[0],
                         f"{solver.rejected} / {made}" if relaxation != 1.0 else "-"])
            label = ""
        print(f"  safeguard {spec}: done", file=sys.stderr, flush=True)
    return rows


def gl_device() -> str:
    """What the GL path ran on, for the tables: the renderer, and ``no GPU available`` where it is a software
    rasteriser (llvmpipe: the CPU cores; :func:`~hwdisplay.displays.gl_kernels.device`)."""
    renderer, gpu = device()
    return renderer if gpu else f"{renderer.split(' ')[0]}, no GPU available"


def frame_rows() -> list[list[object]]:
    """A 5 × 5-view 840 × 525 rank-3 dual-layer frame re-solved from a warm start (its own solve's layers):
    one update of both layers on every ray per frame, on the numba and the GL path."""
    scene = open_scene(FRAME)
    index = np.arange(scene.lattice.size)
    target = scene.reference(index)
    rows = []
    for kernels in ("numba", "gl"):
        display = DualLayerDisplay.for_scene(scene, rank=3, kernels=kernels)
        solver = display.default_solver().set_samples(index, target)
        solver.run(5)
        frame = seconds(functools.partial(new_frame, solver, target))
        rows.append([kernels if kernels == "numba" else f"gl ({gl_device()})", index.size, 1.0 / frame, 1e3 * frame])
    rows.append(panel_row(scene, index, target))
    return rows


def new_frame(solver, target: np.ndarray) -> None:
    """One update on ``target`` as a new frame's: a new array object (a view), so the solver sums the
    target over its ray pairs again, as a live re-solve of new content must (its cache holds the last)."""
    solver.target = target[:]
    solver.step()


def panel_row(scene, index: np.ndarray, target: np.ndarray) -> list[object]:
    """The GL path on the virtual panel's own context (:class:`~hwdisplay.gl_show.PanelSolve`): per frame one
    update from the last frame's layers, then the subframes quantised and copied into the panels' textures on
    the GPU and drawn, M flips (no read-back; the flip waits for the GL work to finish)."""
    display = DualLayerDisplay.for_scene(scene, rank=3, kernels="gl")
    prototype = Prototype.virtual({name: display.layer_shape for name in ("front", "back")})
    clock = VblankClock(prototype.refresh_hz, realtime=False)
    with VirtualOutput(prototype, 6, clock, readback=False) as output, PanelSolve(display, output) as solve:
        solve.show(target, 5)
        frame = seconds(lambda: solve.show(target))
    return [f"gl on the panels' context, + show ({gl_device()})", index.size, 1.0 / frame, 1e3 * frame]


def timed(scene, display, **options) -> list[object]:
    """``synthesize`` on ``scene`` and ``display`` (seed 0, evaluated at the end): its row's PSNR, % rendered,
    wall seconds, CPU seconds of the process (all threads: what the cores gave it, on cores other jobs
    share) and stop."""
    wall, cpu = time.perf_counter(), time.process_time()
    result = synthesize(scene, display, SynthesisOptions(evaluate="final", seed=0, **options))
    return [result.psnr_db, 100 * scene.rays_rendered / scene.lattice.size, time.perf_counter() - wall,
            time.process_time() - cpu, result.stop_reason]


def synthesis_rows(families) -> list[list[object]]:
    """On planes4d on the default path: the dual-layer display's ``full``, then ``adaptive`` stopping at full's
    PSNR (estimated on the validation rays; at most 60 s); the 4-layer stack's ``full``."""
    rows = []
    if "multilayer" in families:
        scene = open_scene(DENSE)
        options = {k: v for k, v in STACK_FULL.items() if k != "display"}
        rows.append(["multilayer", "full", *timed(scene, MultilayerDisplay.for_scene(scene, 4), method="full",
                                                  **options)])
    if "dual-layer" not in families:
        return rows
    scene = open_scene(DENSE)
    full = timed(scene, DualLayerDisplay.for_scene(scene, rank=3, seed=0), method="full", **DUAL_FULL)
    rows.append(["dual-layer", "full", *full])
    scene = open_scene(DENSE)
    rows.append(["dual-layer", "adaptive", *timed(scene, DualLayerDisplay.for_scene(scene, rank=3, seed=0),
                                                  method="adaptive", target_psnr=full[0], time_budget=60.0,
                                                  **DUAL_SAMPLED)])
    return rows


def print_safeguard() -> None:
    """The table of :func:`safeguard_rows`."""
    print(f"\nfull's update on every ray (rank-3 dual-layer, numba, w = {FULL_RELAXATION} over-relaxed):")
    print(table(["lattice", "update", "rays", "ms/update", "x plain", "CPU ms/update", "x plain CPU", "taken back"],
                safeguard_rows()))


def main() -> None:
    parser = argparse.ArgumentParser(description=description(__doc__))
    parser.add_argument("families", nargs="*", default=list(FAMILIES), help=f"any of {', '.join(FAMILIES)}")
    parser.add_argument("--quick", action="store_true", help="the two smaller sizes, no frame or synthesis runs")
    parser.add_argument("--safeguard", action="store_true", help="only the table of full's safeguarded update")
    args = parser.parse_args()
    unknown = set(args.families) - set(FAMILIES)
    if unknown:
        parser.error(f"unknown display families {sorted(unknown)}; known: {', '.join(FAMILIES)}")
    print(f"machine: {machine()}")
    if args.safeguard:
        print_safeguard()
        return
    rows = speed_rows(args.families, args.quick)
    print()
    header = HEADER
    if "dual-layer" in args.families:
        header = [f"gl M/s ({gl_device()})" if name == "gl M/s" else name for name in HEADER]
    print(table(header, rows))
    if args.quick:
        return
    if "dual-layer" in args.families:
        print_safeguard()
        print(f"\nre-solving a 5 x 5-view 840 x 525 frame from a warm start (GL on {device()[0]}):")
        print(table(["path", "rays", "frames/s", "ms/frame"], frame_rows()))
    print("\nplanes4d (41 x 41 views, 48 x 32 px), default path (rank-3 dual-layer; 4-layer stack):")
    print(table(["display", "method", "PSNR dB", "% rendered", "time s", "CPU s", "stop"],
                synthesis_rows(args.families)))


if __name__ == "__main__":
    main()
