"""The ``hwdisplay animate`` command: an animated target solved frame by frame (Eq. 10), one result per frame."""

from __future__ import annotations

import argparse
from typing import TYPE_CHECKING

from hwdisplay.commands import arguments, displays, for_prototype, runs
from hwdisplay.errors import InputError
from hwdisplay.io.outdir import holding_out
from hwdisplay.temporal import DEFAULT_SUBFRAME_HZ

if TYPE_CHECKING:
    from hwdisplay.scenes.base import Scene
    from hwdisplay.scenes.depth import DepthRange


def add_parser(sub) -> None:
    """Add ``animate`` to the subcommands ``sub``."""
    p = sub.add_parser("animate", help="solve an animated light field frame by frame (Eq. 10)",
                       description="Solve every frame of an animated target on the dual-layer display, each "
                                   "warm-started from the previous one, either as independent stills or with "
                                   "the eye's temporal filter (backward-only smoothing, Sec. 5.3), and write "
                                   "one result per frame (DIR/frames/NNN/), the perceived PSNR at every "
                                   "subframe time (DIR/perceived.png) and DIR/result.json with per-frame and "
                                   "per-transition PSNR. Play it with hwdisplay play DIR.")
    arguments.add_target_options(p, "SEQUENCE", "builtin:moving[?frames=N&speed=S&…] or a folder of numbered "
                                                "light-field folders (frame_00/, frame_01/, …)")
    p.add_argument("--temporal", choices=("filtered", "independent"), default="filtered",
                   help="filtered: Eq. 10 with backward-only smoothing; independent: every frame as a still "
                        "(the baseline); default filtered")
    p.add_argument("--filter", default="box", metavar="box:K|exp:TAU",
                   help="the eye's temporal low-pass over the subframe sequence: a box over the last K "
                        "subframes (box alone: K = M) or an exponential with time constant TAU seconds at "
                        f"{DEFAULT_SUBFRAME_HZ:g} subframes/s (exp alone: 1/50 s); default box")
    p.add_argument("--still-weight", type=float, default=3.0, metavar="MU",
                   help="filtered: weight of the frame's own subframe average against its target, beside the "
                        "M perceived subframe times (keeps the backward-only recursion stable; default 3)")
    p.add_argument("--warm-prior", type=float, default=2.0, metavar="K",
                   help="frames after the first start from the previous frame's layers and stay near them until "
                        "about K rays through a layer pixel say otherwise (0: a plain warm start; default 2)")
    displays.add_display_options(p, ("dual-layer",))  # the frames' temporal model is the dual-layer one's
    arguments.add_synthesis_options(p, still=False)  # the frames' PSNRs are always measured; their own prior
    for_prototype.add_option(p)


def first_frame_range(frame: Scene) -> DepthRange:
    """The layers' depths of an animation without ``--layer-depths``: the content's depth range (what the scene
    or its ``parameters.cfg`` knows, else estimated from the first frame's views, else the default with a
    warning; :func:`hwdisplay.scenes.depth.content_range`), the layers at its nearest and farthest disparity as a
    built-in scene's are (the placement ``synth`` chooses is not searched frame by frame)."""
    from hwdisplay.scenes.depth import DepthRange, content_range

    found = content_range(frame)
    if found.source == "scene" and getattr(frame, "base", None) is not None:  # a frame of a folder: its source
        found = DepthRange(found.near, found.far, getattr(frame.base, "depth_range_source", "scene"))
    return found


@holding_out
def run(args: argparse.Namespace) -> int:
    """``hwdisplay animate``: an animation solved frame by frame, one result per frame."""
    from hwdisplay.animation import animate
    from hwdisplay.io.results import write_animation
    from hwdisplay.temporal import TemporalFilter

    # no --smoothness (the frames solve with their own proximal prior): 0, off, not the still frame's auto
    options = runs.synthesis_options(args, evaluate="none", smoothness=0.0)
    if args.rank == "auto":
        raise InputError("--rank auto and --layers auto apply to synth and dryrun; animate takes --rank M")
    if args.rank < 1:
        raise InputError(f"--rank must be at least 1, got {args.rank}")
    filt = TemporalFilter.parse(args.filter, args.rank)
    frames, geometry = for_prototype.open_frames(args)
    runs.check_footprint(args, options.method, frames[0].lattice, len(frames), choosing=False)
    found = None if args.layer_depths is not None or geometry is not None else first_frame_range(frames[0])
    given = {} if found is None else {"layer_depths": (found.near, found.far)}
    animation = animate(frames, options, args.temporal, filt,
                        lambda scene: displays.make_display(args, scene, **given),
                        still_weight=args.still_weight, warm_prior=args.warm_prior, progress=not args.quiet)
    for record in animation.frames:  # each frame's result.json, and the animation's frame_results
        record.result.choices.update(for_prototype.record(geometry))
        record.result.choices.update({} if found is None else found.record())
    write_animation(animation, args.out, args.scene, command_line=getattr(args, "command_line", None))
    m = animation.metrics
    print(f"{args.temporal} ({filt.spec}), {len(frames)} frames -> {args.out}")
    print(f"{'frame':>5}{'% rendered':>12}{'perceived dB':>14}{'still dB':>10}{'transition dB':>15}")
    for n in range(len(frames)):
        transition = f"{m['transition_psnr_db'][n - 1]:.2f}" if n else "-"
        print(f"{n:>5}{100 * m['rays_rendered_fraction'][n]:>12.2f}{m['per_frame_psnr_db'][n]:>14.2f}"
              f"{m['still_frame_psnr_db'][n]:>10.2f}{transition:>15}")
    worst = m["worst_transition_psnr_db"]
    print(f"worst transition {'-' if worst is None else f'{worst:.2f} dB'}, worst subframe time "
          f"{m['worst_subframe_psnr_db']:.2f} dB, all subframe times {m['mean_frame_psnr_db']:.2f} dB")
    return 0
