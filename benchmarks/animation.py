"""Animations on the dual-layer display: ``independent`` vs ``filtered`` (Eq. 10) under each eye filter.

``python -m benchmarks.animation`` solves ``builtin:moving`` (8 frames, 9 × 9 views of 48 × 32 px, the
occluder moving 1 px per frame) frame by frame with adaptive sampling to a 25 dB estimate per frame,
both ways, under the box filter over the M = 3 subframes and under the default exponential (τ = 1/50 s
at 180 subframes/s), and prints the perceived PSNR at the frame transitions (worst and mean), over all
subframe times, of the frames' own averages (stills), the rays rendered per frame and the time.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from benchmarks.common import description, machine, table
from hwdisplay.animation import animate
from hwdisplay.displays.dual_layer import DualLayerDisplay
from hwdisplay.scenes.sequence import open_sequence
from hwdisplay.synthesis import SynthesisOptions
from hwdisplay.temporal import TemporalFilter

SCENE = "builtin:moving?frames=8"


def main() -> None:
    parser = argparse.ArgumentParser(description=description(__doc__))
    parser.add_argument("--scene", default=SCENE, help=f"animated scene (default {SCENE})")
    parser.add_argument("--filters", nargs="*", default=["box", "exp"], help="eye filters (default box exp)")
    args = parser.parse_args()
    options = SynthesisOptions(method="adaptive", samples_per_iteration=2000, solver_iterations=20,
                               max_iterations=40, target_psnr=25.0, seed=0)
    rows = []
    for spec in args.filters:
        for temporal in ("independent", "filtered"):
            start = time.perf_counter()
            frames = open_sequence(args.scene)
            m = animate(frames, options, temporal, TemporalFilter.parse(spec, 3),
                        lambda s: DualLayerDisplay.for_scene(s, seed=0)).metrics
            rows.append([spec, temporal, m["worst_transition_psnr_db"], float(np.mean(m["transition_psnr_db"])),
                         m["mean_frame_psnr_db"], float(np.mean(m["still_frame_psnr_db"])),
                         " ".join(f"{100 * f:.0f}" for f in m["rays_rendered_fraction"]),
                         time.perf_counter() - start])
    print(f"machine: {machine()}")
    print(f"{args.scene}, rank 3, adaptive to a 25 dB estimate per frame, warm prior 2, still weight 3 (filtered)")
    print(table(["filter", "method", "worst transition dB", "mean transition dB", "all subframe times dB",
                 "stills dB", "% rays rendered per frame", "time s"], rows))


if __name__ == "__main__":
    main()
