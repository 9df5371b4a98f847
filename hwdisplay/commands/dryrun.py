"""The ``hwdisplay dryrun`` command: synthesis, virtual playback of the written result, observer report."""

from __future__ import annotations

import argparse

from hwdisplay import registry
from hwdisplay.commands import arguments, displays, for_prototype, runs
from hwdisplay.errors import InputError
from hwdisplay.io.outdir import holding_out


def add_parser(sub) -> None:
    """Add ``dryrun`` to the subcommands ``sub``."""
    p = sub.add_parser("dryrun", help="synthesis, then virtual playback, then a report",
                       description="Synthesize display parameters (as hwdisplay synth), play them on the virtual "
                                   "panel (the live code path on a headless GL context), and report the perceived "
                                   "PSNR of every view as the virtual observer sees the read-back 8-bit panels "
                                   "(DIR/observer.json, DIR/view_psnr.png) and the timing record "
                                   "(DIR/timing.json).")
    arguments.add_target_options(p, "SPEC", "as for synth", registry.names())
    for_prototype.add_option(p, "simulate these panels (default: one 60 Hz 8-bit panel per layer) and, where they "
                                "give position_mm and pixel_pitch_mm, synthesize for them as synth --prototype does")
    p.add_argument("--frames", type=int, default=10, metavar="N", help="perceived frames to play (default 10)")
    arguments.add_virtual_options(p)
    displays.add_display_options(p, registry.names())
    arguments.add_synthesis_options(p)
    arguments.add_render_options(p)


@holding_out
@runs.closes_render_pool
def run(args: argparse.Namespace) -> int:
    """``hwdisplay dryrun``: synthesis, virtual playback of the written result, observer report."""
    from hwdisplay.drivers.loop import check_frames
    from hwdisplay.drivers.prototype import Prototype, load_prototype
    from hwdisplay.drivers.sequence import read_result_layers
    from hwdisplay.io.outdir import atomic_directory
    from hwdisplay.io.results import write_result
    from hwdisplay.playback import check_record_dir, virtual_report
    from hwdisplay.synthesis import synthesize

    check_frames(args.frames)
    if args.record is not None:
        check_record_dir(args.record)
        if args.record.resolve() == args.out.resolve() or args.out.resolve() in args.record.resolve().parents:
            raise InputError(f"--record {args.record}: lies in --out {args.out}, which the result replaces")
    options = runs.synthesis_options(args, evaluate="final" if args.evaluate == "none" else args.evaluate)
    prototype = load_prototype(args.prototype) if args.prototype else None
    scene, geometry = for_prototype.open_still(args, options.method, optional=True)
    runs.attach_render_pool(args, scene)
    display, choices = displays.choose_display(args, scene, options)
    shapes = {name: layers.shape[1:3] for name, layers in display.parameters().items()}
    if prototype is not None:
        prototype.check_layers(shapes)  # before any work
    result = synthesize(scene, display, options, progress=not args.quiet)
    for_prototype.check_display(display, geometry)
    result.choices = {**choices, **for_prototype.record(geometry)}
    with atomic_directory(args.out) as work:  # the result and its playback report, all or nothing
        write_result(result, work, args.print_dpi, args.print_dots, command_line=getattr(args, "command_line", None))
        sequence = read_result_layers(work)  # play exactly what was written
        prototype = prototype or Prototype.virtual(sequence.shapes)
        report, quality, numpy_psnr = virtual_report(work, sequence, prototype, args.frames, args.clock,
                                                     args.record, scene=scene)
        report.timing.write(work / "timing.json")
    s = result.summary()
    print(f"{s['method']}: {100 * s['rays_rendered_fraction']:.2f}% of {s['rays_total']} rays rendered, "
          f"{s['iterations']} iterations, {s['wall_s']:.1f} s ({runs.stop_text(args, result)}) -> {args.out}")
    runs.print_playback(report, quality, numpy_psnr)
    print(f"report: {args.out}/observer.json, {args.out}/view_psnr.png, {args.out}/timing.json")
    return 0
