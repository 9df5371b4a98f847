"""Adaptive with the stratified sampler against uniform sampling at the same ray budget and number of solves.

``python -m benchmarks.stratified`` runs, per case and seed, ``--method adaptive --sampler stratified`` and
``--method uniform`` with the same batch of new rays per iteration and the same solver iterations, so that
at every budget both have rendered as many rays and solved as often; the PSNR against the whole target is
measured after every iteration. It prints, per budget, the means over the seeds, the per-seed difference
(mean ± standard error, and on how many seeds stratified is ahead) and the mean wall time of each run.

The cases are those of ``benchmarks.compare``: the dual-layer display on the 2D slice and on the dense 4D
scene, and the 4-layer stack (SART) on the dense 4D scene and on the same light field read back from a
folder in the HCI layout (16-bit sRGB PNGs).
"""

from __future__ import annotations

import tempfile
from pathlib import Path

import numpy as np

from benchmarks.common import machine, parse_cases, run, table
from benchmarks.compare import DENSE, FILE_DEPTHS, case_specs, spread

STACK = {"display": "multilayer", "samples_per_iteration": 12_900, "solver_iterations": 10}

#: name -> (scene, options of both methods, budgets at which they are compared)
CASES = {
    "slice2d": ("builtin:slice2d", {"samples_per_iteration": 500, "solver_iterations": 30}, (0.05, 0.10, 0.20)),
    "planes4d": (DENSE, {"samples_per_iteration": 12_900, "solver_iterations": 30}, (0.02, 0.04, 0.07, 0.10)),
    "multilayer4d": (DENSE, STACK, (0.03, 0.06, 0.10, 0.15)),
    "multilayer-folder": ("FOLDER", {**STACK, "depths": FILE_DEPTHS}, (0.03, 0.06, 0.10, 0.15)),
}


def psnr_at(history: list[dict], rays: int) -> float:
    """PSNR after the last iteration that had rendered at most ``rays`` rays."""
    within = [h for h in history if h["rays_rendered"] <= rays]
    return within[-1]["psnr_db"]


def compare(name: str, spec: str, seeds: int) -> list[list[object]]:
    """Stratified against uniform on one case (its scene ``spec``) over ``seeds`` seeds; the table rows, one
    per budget."""
    _, options, budgets = CASES[name]
    common = {**options, "evaluate": "every", "ray_budget": max(budgets), "max_iterations": 1000}
    psnr: dict[str, list[list[float]]] = {"stratified": [], "uniform": []}
    wall: dict[str, list[float]] = {"stratified": [], "uniform": []}
    solves = []
    for seed in range(seeds):
        for key, method in (("stratified", {"method": "adaptive", "sampler": "stratified"}),
                            ("uniform", {"method": "uniform"})):
            result = run(spec, seed=seed, **method, **common)
            summary = result.summary()
            total = summary["rays_total"]
            psnr[key].append([psnr_at(summary["history"], int(np.floor(b * total))) for b in budgets])
            wall[key].append(summary["render_s"] + summary["sample_s"] + summary["optimize_s"])
            if key == "uniform" and seed == 0:
                solves = [sum(h["rays_rendered"] <= b * total for h in summary["history"]) for b in budgets]
    s, u = np.asarray(psnr["stratified"]), np.asarray(psnr["uniform"])
    return [[name, 100 * b, solves[i], s[:, i].mean(), u[:, i].mean(), spread(s[:, i] - u[:, i], 3),
             float(np.mean(wall["stratified"])) if i == len(budgets) - 1 else "",
             float(np.mean(wall["uniform"])) if i == len(budgets) - 1 else ""] for i, b in enumerate(budgets)]


def main() -> None:
    args = parse_cases(__doc__, list(CASES), 10, "seeds per case")
    with tempfile.TemporaryDirectory() as tmp:
        specs = case_specs(args.cases, CASES, Path(tmp))
        rows = [row for name in args.cases for row in compare(name, specs[name], args.seeds)]
    print(f"machine: {machine()}")
    print(f"stratified (adaptive --sampler stratified) against uniform in the same batches; means over {args.seeds} "
          "seeds; time: mean seconds of a run to the largest budget")
    print(table(["case", "% rendered", "solves", "stratified dB", "uniform dB", "stratified - uniform",
                 "stratified s", "uniform s"], rows))


if __name__ == "__main__":
    main()
