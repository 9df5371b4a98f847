"""Optical pixel sharing (Eq. 13) on ``builtin:edges`` (256 × 192, 2 × 2): full vs adaptive vs uniform
against the plain low-resolution display (block means upsampled), in PSNR and in the edge regions.

``python -m benchmarks.pixel_sharing``: ``full`` solves on every pixel; ``adaptive`` and ``uniform`` stop at
30 % of the pixels rendered.
"""

from __future__ import annotations

import time

from benchmarks.common import machine, table
from hwdisplay.displays.pixel_sharing import PixelSharingDisplay
from hwdisplay.scenes import open_scene
from hwdisplay.synthesis import SynthesisOptions, synthesize

SCENE = "builtin:edges"


def main() -> None:
    rows = []
    for method, options in (("full", dict(solver_iterations=20, max_iterations=10)),
                            ("adaptive", dict(samples_per_iteration=1000, solver_iterations=20, max_iterations=400,
                                              ray_budget=0.3)),
                            ("uniform", dict(samples_per_iteration=1000, solver_iterations=20, max_iterations=400,
                                             ray_budget=0.3))):
        scene = open_scene(SCENE)
        start = time.perf_counter()
        result = synthesize(scene, PixelSharingDisplay(scene.lattice),
                            SynthesisOptions(method=method, evaluate="final", seed=0, **options))
        e = result.evaluation
        rows.append([method, result.psnr_db, e["baseline_psnr_db"], e["edge_psnr_db"], e["baseline_edge_psnr_db"],
                     100 * scene.rays_rendered / scene.lattice.size, time.perf_counter() - start])
    print(f"machine: {machine()}")
    print(f"{SCENE}, 2 x 2 pixel sharing, edges = {100 * e['edge_fraction']:.0f} % of the pixels")
    print(table(["method", "PSNR dB", "low-res PSNR dB", "edge PSNR dB", "low-res edge dB", "% pixels", "time s"],
                rows))


if __name__ == "__main__":
    main()
