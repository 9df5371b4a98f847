"""What the synthesis and playback subcommands share: the loop's options from the command line, the still
target opened and checked against the memory budget, the render workers' life, and the playback lines."""

from __future__ import annotations

import argparse
import functools
import warnings
from collections.abc import Callable

import numpy as np

from hwdisplay.errors import InputError


def attach_render_pool(args: argparse.Namespace, scene) -> None:
    """The workers of ``--render-workers``/``--ray-address`` render ``scene``'s rays until the command returns."""
    from hwdisplay.scenes.workers import open_pool

    if args.render_workers is not None and args.render_workers < 1:
        raise InputError(f"--render-workers must be at least 1, got {args.render_workers}")
    args.render_pool = open_pool(scene, args.display, args.render_workers, args.ray_address)


def closes_render_pool(command: Callable[[argparse.Namespace], int]) -> Callable[[argparse.Namespace], int]:
    """``command``, closing the render workers that :func:`attach_render_pool` started, however it ends."""
    @functools.wraps(command)
    def run(args: argparse.Namespace) -> int:
        try:
            return command(args)
        finally:
            if getattr(args, "render_pool", None) is not None:
                args.render_pool.close()

    return run


def synthesis_options(args: argparse.Namespace, **overrides):
    """The synthesis loop's options from the command line (with ``overrides``), checked."""
    from hwdisplay.synthesis import SynthesisOptions

    fields = ("method", "sampler", "samples_per_iteration", "chain_length", "solver_iterations", "max_iterations",
              "tolerance", "target_psnr", "ray_budget", "sample_budget", "time_budget", "epsilon", "sigma",
              "restart_below", "temper", "strata", "uniform_share", "coverage", "smoothness", "record_rejected",
              "validation_rays", "evaluate", "seed")
    values = {name: getattr(args, name) for name in fields if name not in overrides}  # animate has no --evaluate
    values.update(overrides)
    options = SynthesisOptions(**values)
    options.check()
    return options


def check_footprint(args: argparse.Namespace, method: str, lattice, frames: int = 1, choosing: bool = True) -> None:
    """The least memory a run of ``args`` and ``method`` on ``lattice`` (``frames`` of it for an animation) holds
    against the budget, before any work (:func:`hwdisplay.footprint.check_run`): its display, or where the layers'
    placement or count is chosen (``choosing``, :func:`hwdisplay.commands.displays.choose_display`) the most
    displays the choice holds at once (every placement, every candidate count and the chosen placement's display)."""
    from hwdisplay import registry
    from hwdisplay.footprint import check_run
    from hwdisplay.selection import AUTO_LAYERS, AUTO_RANKS, CENTRES, HALF_GAPS

    kind = getattr(args, "display", "dual-layer")
    counted = registry.get(kind).count  # what the display's size is counted in (None: nothing is chosen)
    count = getattr(args, counted.field) if counted else 1
    auto = count == "auto"
    default = registry.get(kind).default(counted.field) if auto else int(count)
    phases = [((default,), "")]
    placing = choosing and counted is not None and args.layer_depths is None
    if placing:
        phases.append(((default,) * (len(HALF_GAPS) * len(CENTRES)), "the layer placements tried without "
                       "--layer-depths"))
    if auto and choosing:
        option, candidates = f"--{counted.field}", AUTO_LAYERS if counted.layers else AUTO_RANKS
        phases.append(((*candidates, *((default,) if placing else ())), f"the counts tried for {option} auto"))
    counts, why = max(phases, key=lambda phase: sum(phase[0]))
    check_run(args.scene, lattice, kind, method, counts, np.dtype(getattr(args, "dtype", "float32")).itemsize,
              getattr(args, "layer_scale", 1.0), frames, why)


def open_still(args: argparse.Namespace, method: str):
    """The still target of ``synth``/``dryrun`` (``args.scene`` on ``args.display``): an animation is pointed to
    ``animate``, a run on it that needs more memory than the budget is refused (:func:`check_footprint`), and a
    light field whose views are all the same is warned about (a 2D display would show it)."""
    from hwdisplay.content import views_identical
    from hwdisplay.scenes import open_target
    from hwdisplay.scenes.sequence import sequence_frames

    spec = args.scene
    try:
        scene = open_target(spec, args.display)
    except InputError:
        frames = sequence_frames(spec)
        if frames:
            raise InputError(f"--scene {spec}: a sequence of {frames} light-field folders; solve it with "
                             "hwdisplay animate") from None
        raise
    if scene.lattice.frames > 1:
        raise InputError(f"--scene {spec}: an animation of {scene.lattice.frames} frames; solve it with "
                         "hwdisplay animate (synth solves one still)")
    check_footprint(args, method, scene.lattice)
    if views_identical(scene):
        warnings.warn(f"--scene {spec}: all {scene.lattice.views} views are the same image, no parallax to "
                      "reproduce: a 2D display would show it", stacklevel=2)
    return scene


def stop_text(args: argparse.Namespace, result) -> str:
    """Why ``result`` (a :class:`~hwdisplay.synthesis.SynthesisResult`) stopped, for the summary line, each
    field its words name (:data:`hwdisplay.stops.STOP_FIELDS`) written as the option that sets it
    (``args.in_options``, set by :func:`hwdisplay.cli.main`; as fields without it)."""
    from hwdisplay.errors import FieldsNamed
    from hwdisplay.stops import STOP_FIELDS

    text = result.stop_text()
    fields = STOP_FIELDS.get(result.stop_reason, ()) if result.target_reached is False else ()
    return getattr(args, "in_options", str)(FieldsNamed(text, field=fields))


def print_playback(report, quality, numpy_psnr: float | None) -> None:
    """A virtual playback's lines: the timing record's summary, and the observer's PSNRs where it watched."""
    print(f"virtual panel ({report.backend}): {report.timing.text()}")
    if quality is not None:
        v = quality.view_psnr_db
        centre = v[(v.shape[0] - 1) // 2, (v.shape[1] - 1) // 2]
        against = "" if numpy_psnr is None else f" (numpy forward model on the float layers: {numpy_psnr:.2f} dB)"
        print(f"virtual observer on the 8-bit panels: PSNR {quality.psnr_db:.2f} dB over all views{against}; "
              f"views {v.min():.2f}-{v.max():.2f} dB, centre {centre:.2f} dB")


def operator_lines(command: str) -> Callable[[str], None]:
    """What a live playback tells its operator (the key hint, pauses, steps): one flushed line each on
    standard output, ``hwdisplay COMMAND: …``."""
    def say(line: str) -> None:
        print(f"hwdisplay {command}: {line}", flush=True)

    return say
