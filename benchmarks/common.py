"""Shared helpers of the benchmarks: run one configuration, print a table."""

from __future__ import annotations

import argparse
import os
import platform
from collections.abc import Sequence
from pathlib import Path

from hwdisplay.displays.dual_layer import DualLayerDisplay
from hwdisplay.displays.multilayer import MultilayerDisplay
from hwdisplay.scenes import open_scene
from hwdisplay.synthesis import SynthesisOptions, SynthesisResult, synthesize

OUT = Path(__file__).resolve().parent / "out"


def description(doc: str) -> str:
    """A module docstring's first paragraph on one line: the ``--help`` description of a benchmark."""
    return " ".join(doc.split("\n\n")[0].split())


def parse_cases(doc: str, cases: Sequence[str], seeds: int, seeds_help: str,
                extra: Sequence[tuple[str, dict]] = ()) -> argparse.Namespace:
    """The command line of a benchmark over named ``cases`` (default all of them, checked), with ``--seeds``
    (default ``seeds``) and any ``extra`` ``(flag, add_argument keywords)``; ``doc`` is its module docstring."""
    parser = argparse.ArgumentParser(description=description(doc))
    parser.add_argument("cases", nargs="*", default=list(cases), help=f"any of {', '.join(cases)}")
    for flag, keywords in extra:
        parser.add_argument(flag, **keywords)
    parser.add_argument("--seeds", type=int, default=seeds, help=f"{seeds_help} (default {seeds})")
    args = parser.parse_args()
    unknown = set(args.cases) - set(cases)
    if unknown:
        parser.error(f"unknown cases {sorted(unknown)}; known: {', '.join(cases)}")
    return args


def machine() -> str:
    """One line describing the machine the numbers come from."""
    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return f"{cpu}, {os.cpu_count()} cores, Python {platform.python_version()}"


def run(spec: str, rank: int = 3, display: str = "dual-layer", depths: tuple[float, ...] | None = None,
        **options) -> SynthesisResult:
    """One synthesis of ``spec`` (rank-``rank`` dual-layer, or a 4-layer ``multilayer`` stack, with layers
    at ``depths`` or at the scene's depth range) with the given :class:`SynthesisOptions` fields."""
    scene = open_scene(spec)
    if display == "multilayer":
        model = MultilayerDisplay.for_scene(scene, 4, depths)
    else:
        model = DualLayerDisplay.for_scene(scene, depths, rank=rank, seed=options.get("seed", 0))
    return synthesize(scene, model, SynthesisOptions(**options))


def table(header: Sequence[str], rows: Sequence[Sequence[object]]) -> str:
    """A plain-text table with right-aligned columns."""
    cells = [[str(h) for h in header]] + [[f"{c:.2f}" if isinstance(c, float) else str(c) for c in r]
                                          for r in rows]
    widths = [max(len(r[i]) for r in cells) for i in range(len(header))]
    lines = ["  ".join(c.rjust(w) for c, w in zip(r, widths, strict=True)) for r in cells]
    lines.insert(1, "  ".join("-" * w for w in widths))
    return "\n".join(lines)
