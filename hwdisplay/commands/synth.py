"""The ``hwdisplay synth`` command: one synthesis run, one result directory."""

from __future__ import annotations

import argparse

import numpy as np

from hwdisplay import registry
from hwdisplay.commands import arguments, displays, for_prototype, runs
from hwdisplay.io.outdir import holding_out

SCENE_HELP = ("builtin:NAME[?key=value&...] (builtin:planes, builtin:slice2d) or a path: an HCI light-field folder, a "
              "Stanford archive folder, an image pattern with {y} and {x} (and * or named fields such as {v}), a tiled "
              "EXR (path?views_y=N&views_x=N, &layer=NAME of a multi-layer EXR) or a Looking Glass quilt "
              "(NAME_qsCxRaA.png, or ?columns=C&rows=R); for pixel-sharing an image: builtin:edges, a PNG or an EXR")


def add_parser(sub) -> None:
    """Add ``synth`` to the subcommands ``sub``."""
    p = sub.add_parser("synth", help="compute display parameters for a target (light field)",
                       description="Synthesize display parameters for a target and write a result directory "
                                   "(layers as 16-bit PNG and EXR, perceived views, sample density, "
                                   "convergence plot, result.json).")
    arguments.add_target_options(p, "SPEC", SCENE_HELP, registry.names())  # every light-field display
    displays.add_display_options(p, registry.names())
    arguments.add_synthesis_options(p)
    arguments.add_render_options(p)
    for_prototype.add_option(p)
    p.add_argument("--no-previews", dest="previews", action="store_false",
                   help="write the layers and result.json only: no views/, density.png or convergence.png (at a "
                        "full-HD prototype's resolution they take longer to write than a short solve)")


@holding_out
@runs.closes_render_pool
def run(args: argparse.Namespace) -> int:
    """``hwdisplay synth``: one synthesis run, one result directory."""
    from hwdisplay.io.results import write_result
    from hwdisplay.synthesis import synthesize

    options = runs.synthesis_options(args)
    scene, geometry = for_prototype.open_still(args, options.method)
    runs.attach_render_pool(args, scene)
    display, choices = displays.choose_display(args, scene, options)
    result = synthesize(scene, display, options, progress=not args.quiet)
    for_prototype.check_display(display, geometry)
    result.choices = {**choices, **for_prototype.record(geometry)}
    write_result(result, args.out, args.print_dpi, args.print_dots, command_line=getattr(args, "command_line", None),
                 previews=args.previews)
    s = result.summary()
    psnr = "not evaluated" if result.psnr_db is None else f"{result.psnr_db:.2f} dB"
    se = result.history[-1].psnr_estimate_se_db if result.history else float("nan")
    spread = f" ± {se:.2f}" if np.isfinite(se) else ""
    estimate = "no estimate" if np.isnan(result.psnr_estimate_db) else \
        f"estimate {result.psnr_estimate_db:.2f}{spread} dB"
    print(f"{s['method']}: PSNR {psnr} ({estimate}), "
          f"{100 * s['rays_rendered_fraction']:.2f}% of {s['rays_total']} rays rendered, "
          f"{s['rays_used']} used, {s['iterations']} iterations, {s['wall_s']:.1f} s "
          f"({runs.stop_text(args, result)}) -> {args.out}")
    return 0
