"""Shared helpers of the benchmarks: run one configuration, print a table."""

from __future__ import annotations

import argparse
import os
import platform
from collections.abc import Sequence
from pathlib import Path

from hwdisplay import registry
from hwdisplay.displays.base import DisplayModel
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


#: The layers of a benchmark's stack, for a display counted in layers (:class:`hwdisplay.registry.Count`).
STACK_LAYERS = 4


def make_display(scene, display: str, count: int, depths: tuple[float, ...] | None = None,
                 seed: int = 0) -> DisplayModel:
    """``display`` (a name of :mod:`hwdisplay.registry`) for ``scene``, its options the defaults but its count
    (the rank, the layers: the entry's :class:`~hwdisplay.registry.Count`) ``count`` and its layers at ``depths``
    (``None``: at the scene's depth range), as ``hwdisplay synth --display`` makes it."""
    entry = registry.get(display)
    overrides = {} if entry.count is None else {entry.count.field: count}
    if depths is not None:
        overrides["layer_depths"] = tuple(depths)
    return entry.make(scene, entry.get("options")(), seed, **overrides)


def run(spec: str, rank: int = 3, display: str = "dual-layer", depths: tuple[float, ...] | None = None,
        **options) -> SynthesisResult:
    """One synthesis of ``spec`` on ``display`` (rank ``rank``; a display counted in layers, ``multilayer``, a
    stack of :data:`STACK_LAYERS`), with layers at ``depths`` or at the scene's depth range, with the given
    :class:`SynthesisOptions` fields."""
    scene = open_scene(spec)
    counted = registry.get(display).count
    count = STACK_LAYERS if counted is not None and counted.layers else rank
    model = make_display(scene, display, count, depths, options.get("seed", 0))
    return synthesize(scene, model, SynthesisOptions(**options))


def table(header: Sequence[str], rows: Sequence[Sequence[object]]) -> str:
    """A plain-text table with right-aligned columns."""
    cells = [[str(h) for h in header]] + [[f"{c:.2f}" if isinstance(c, float) else str(c) for c in r]
                                          for r in rows]
    widths = [max(len(r[i]) for r in cells) for i in range(len(header))]
    lines = ["  ".join(c.rjust(w) for c, w in zip(r, widths, strict=True)) for r in cells]
    lines.insert(1, "  ".join("-" * w for w in widths))
    return "\n".join(lines)
