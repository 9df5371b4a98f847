"""Adaptive vs uniform vs full (Algorithms 1 and 2) on the 2D slice and the built-in 4D scene (dual-layer),
and on the 4D scene with a 4-layer tomographic stack (SART).

``python -m benchmarks.compare`` prints, per scene, the PSNR against the whole target, the rays rendered
and used, and where the time went, and writes a convergence plot of the three methods to
``benchmarks/out/``. ``full`` runs first; ``adaptive`` stops at 0.5 dB below full's PSNR (estimated on
its validation rays) or at the ray budget; ``uniform`` gets exactly adaptive's ray budget.
"""

from __future__ import annotations

import argparse

from benchmarks.common import OUT, machine, run, table
from hwdisplay.plots import convergence_plot

#: name -> (scene, options shared by the methods, full's options, the sampled methods' options, budget)
CASES = {
    "slice2d": ("builtin:slice2d", {}, {"solver_iterations": 30, "max_iterations": 20},
                {"samples_per_iteration": 500, "solver_iterations": 30, "sigma": 8.0, "max_iterations": 200}, 0.20),
    "planes4d": ("builtin:planes?height=32&width=48", {}, {"solver_iterations": 30, "max_iterations": 10},
                 {"samples_per_iteration": 10_000, "solver_iterations": 30, "max_iterations": 200}, 0.10),
    "multilayer4d": ("builtin:planes?height=32&width=48", {"display": "multilayer"},
                     {"solver_iterations": 10, "max_iterations": 3},
                     {"samples_per_iteration": 10_000, "solver_iterations": 10, "max_iterations": 200}, 0.15),
}

def compare(name: str) -> list[list[object]]:
    """Run the three methods on one case; return the table rows."""
    spec, shared, full_opts, sampled_opts, budget = CASES[name]
    full = run(spec, method="full", evaluate="every", **shared, **full_opts)
    goal = full.psnr_db - 0.5
    adaptive = run(spec, method="adaptive", evaluate="every", target_psnr=goal, ray_budget=budget, **shared,
                   **sampled_opts)
    same_budget = adaptive.scene.rays_rendered / adaptive.rays_total
    uniform = run(spec, method="uniform", evaluate="every", ray_budget=same_budget, **shared, **sampled_opts)
    OUT.mkdir(exist_ok=True)
    runs = [(r.options.method, r.summary()["history"]) for r in (full, adaptive, uniform)]
    convergence_plot(OUT / f"compare_{name}.png", runs, full.rays_total, f"{full.display.name} on {spec}")
    rows = []
    for r in (full, adaptive, uniform):
        s = r.summary()
        # wall time without the evaluation against the whole target (which is not part of the method)
        rows.append([name, s["method"], s["psnr_db"], s["psnr_db"] - full.psnr_db,
                     100 * s["rays_rendered_fraction"], 100 * s["rays_used"] / s["rays_total"], s["iterations"],
                     s["render_s"] + s["sample_s"] + s["optimize_s"], s["render_s"], s["sample_s"],
                     s["optimize_s"]])
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("cases", nargs="*", default=list(CASES), help=f"any of {', '.join(CASES)}")
    args = parser.parse_args()
    unknown = set(args.cases) - set(CASES)
    if unknown:
        parser.error(f"unknown cases {sorted(unknown)}; known: {', '.join(CASES)}")
    rows = [row for name in args.cases for row in compare(name)]
    print(f"machine: {machine()}")
    print(table(["case", "method", "PSNR dB", "vs full", "% rendered", "% used", "iters", "time s", "render s",
                 "sample s", "solve s"], rows))
    print(f"plots: {OUT}/compare_*.png")


if __name__ == "__main__":
    main()
