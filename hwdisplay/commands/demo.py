"""The ``hwdisplay demo`` command: dual-layer synthesis on the built-in 4D scene, adaptive against uniform."""

from __future__ import annotations

import argparse
from pathlib import Path

from hwdisplay.commands import runs
from hwdisplay.io.outdir import holding_out

DEMO_SCENE = "builtin:planes"

def add_parser(sub) -> None:
    """Add ``demo`` to the subcommands ``sub``."""
    p = sub.add_parser("demo", help="dual-layer synthesis on the built-in 4D scene, adaptive vs uniform",
                       description="Run adaptive synthesis on the built-in 4D scene with each sampler "
                                   "(Metropolis chains, stratified), then uniform sampling at the same ray budget, "
                                   "print a summary table, and play the adaptive result briefly on the virtual "
                                   "panel.")
    p.add_argument("--out", type=Path, default=Path("hwdisplay-demo"), metavar="DIR",
                   help="where the three result directories go, DIR/adaptive, DIR/adaptive-stratified and "
                        "DIR/uniform, with the table in DIR/demo.json and the three runs' convergence in "
                        "DIR/convergence.png; written atomically (default ./hwdisplay-demo)")
    p.add_argument("--scene", default=DEMO_SCENE, metavar="SPEC", help=f"scene (default {DEMO_SCENE})")
    p.add_argument("--seed", type=int, default=0, help="seed (default 0)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")


#: The demo's runs: name (its result directory), method and sampler.
DEMO_RUNS = (("adaptive", "adaptive", "metropolis"), ("adaptive-stratified", "adaptive", "stratified"),
             ("uniform", "uniform", "metropolis"))


@holding_out
def run(args: argparse.Namespace) -> int:
    """``hwdisplay demo``: adaptive with each sampler, then uniform at the same ray budget (in the stratified
    run's batches, so as many solves), on the built-in 4D scene, then the adaptive result on the virtual
    panel; all of it written atomically to ``--out``."""
    import json

    from hwdisplay.displays.dual_layer import DualLayerDisplay
    from hwdisplay.drivers.prototype import Prototype
    from hwdisplay.drivers.sequence import read_result_layers
    from hwdisplay.io.outdir import atomic_directory
    from hwdisplay.io.record import read_record
    from hwdisplay.io.results import write_result
    from hwdisplay.playback import virtual_report
    from hwdisplay.plots import convergence_plot
    from hwdisplay.scenes import open_scene
    from hwdisplay.synthesis import SynthesisOptions, json_ready, synthesize

    scene = open_scene(args.scene)  # a bad scene fails before anything is written
    rows = []
    budget = None
    with atomic_directory(args.out) as work:
        for name, method, sampler in DEMO_RUNS:
            if rows:
                scene = open_scene(args.scene)  # fresh render counters
            display = DualLayerDisplay.for_scene(scene, seed=args.seed)
            options = SynthesisOptions(method=method, sampler=sampler,
                                       samples_per_iteration=max(1000, scene.lattice.size // 140),
                                       solver_iterations=30, max_iterations=200, ray_budget=budget or 0.1,
                                       evaluate="final", seed=args.seed)
            result = synthesize(scene, display, options, progress=not args.quiet)
            write_result(result, work / name, command_line=getattr(args, "command_line", None))
            s = result.summary()
            budget = s["rays_rendered_fraction"]
            rows.append({"run": name, "method": method, "sampler": sampler if method == "adaptive" else None,
                         "psnr_db": result.psnr_db, "psnr_estimate_db": result.psnr_estimate_db,
                         "rays_rendered_percent": 100 * budget,
                         "rays_used_percent": 100 * s["rays_used"] / s["rays_total"], "iterations": s["iterations"],
                         "wall_s": s["wall_s"]})
        print(f"\ndual-layer rank-3 display, scene {args.scene} ({scene.lattice.size} rays)")
        print(f"{'run':<21}{'PSNR dB':>9}{'estimate':>10}{'% rendered':>12}{'% used':>8}{'solves':>8}{'time s':>8}")
        for r in rows:
            print(f"{r['run']:<21}{r['psnr_db']:>9.2f}{r['psnr_estimate_db']:>10.2f}{r['rays_rendered_percent']:>12.2f}"
                  f"{r['rays_used_percent']:>8.2f}{r['iterations']:>8}{r['wall_s']:>8.1f}")
        uniform = rows[-1]["psnr_db"]
        print("against uniform at the same ray budget: "
              + ", ".join(f"{r['run']} {r['psnr_db'] - uniform:+.2f} dB" for r in rows[:-1])
              + f"; results in {args.out}/" + ", ".join(r["run"] for r in rows))
        convergence_plot(work / "convergence.png",
                         [(r["run"], read_record(work / r["run"])["history"])
                          for r in rows], scene.lattice.size, f"dual-layer on {args.scene}: the demo's runs",
                         {"uniform at the same budget": uniform})
        sequence = read_result_layers(work / "adaptive")
        print(f"\nplaying {args.out}/adaptive on the virtual panel (2 panels, 60 Hz, 8 bit):")
        report, quality, numpy_psnr = virtual_report(work / "adaptive", sequence, Prototype.virtual(sequence.shapes),
                                                     frames=10, clock="realtime")
        report.timing.write(work / "adaptive" / "timing.json")
        runs.print_playback(report, quality, numpy_psnr)
        (work / "demo.json").write_text(json.dumps(json_ready({"scene": args.scene, "seed": args.seed,
                                                                "runs": rows}), indent=1) + "\n")
    return 0
