"""The ``hwdisplay`` command line.

Every error caused by input (a file, a value, an option) is printed as one line naming what is wrong and
exits with status 2; a device that is missing or fails (no GL, no display, a window failing mid-run) is one
line and status 1, after the device was put back in a safe state. ``--debug`` shows the traceback instead.
"""

from __future__ import annotations

import sys

try:  # a Ctrl-C while the modules load is one line, as later while the parser loads (main)
    import argparse
    import contextlib
    import functools
    import logging
    import os
    import re
    import signal
    import time
    import warnings
    from collections.abc import Callable, Iterator, Sequence
    from pathlib import Path
    from typing import NoReturn

    import numpy as np

    from hwdisplay.cli_hdr import add_hdr_parser, cmd_hdr
    from hwdisplay.errors import DeviceError, InputError
    from hwdisplay.io.outdir import holding_out
    from hwdisplay.temporal import DEFAULT_SUBFRAME_HZ
except KeyboardInterrupt:
    print("hwdisplay: interrupted while starting; nothing was written", file=sys.stderr)
    raise SystemExit(130) from None

DEMO_SCENE = "builtin:planes"
CLOCKS = ("realtime", "simulated")


def _depths(text: str) -> tuple[float, ...]:
    try:
        values = tuple(float(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated numbers D1,D2,…, got {text!r}") from None
    if not all(np.isfinite(values)):
        raise argparse.ArgumentTypeError(f"expected finite numbers D1,D2,…, got {text!r}")
    return values


def _count(text: str) -> int | str:
    """A positive count (``--rank``, ``--layers``) or ``auto`` (chosen by :mod:`hwdisplay.selection`)."""
    if text == "auto":
        return text
    try:
        return int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer or auto, got {text!r}") from None


def _sigma(text: str) -> float | tuple[float, ...]:
    try:
        values = tuple(float(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number or 5 comma-separated numbers, got {text!r}") from None
    if len(values) not in (1, 5):
        raise argparse.ArgumentTypeError(f"expected 1 or 5 values (frame,view_y,view_x,y,x), got {text!r}")
    return values[0] if len(values) == 1 else values


def _strata(text: str) -> tuple[int, ...]:
    try:
        values = tuple(int(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected 4 comma-separated integers VY,VX,Y,X, got {text!r}") from None
    if len(values) != 4 or min(values) < 1:
        raise argparse.ArgumentTypeError(f"expected 4 positive integers VY,VX,Y,X, got {text!r}")
    return values


def _add_synthesis_options(p: argparse.ArgumentParser) -> None:
    from hwdisplay import synthesis as loop
    from hwdisplay.displays.pixel_sharing import JUMBLES

    d = loop.SynthesisOptions()
    g = p.add_argument_group("display (dual-layer, Eq. 8; the layer geometry also for multilayer)")
    g.add_argument("--rank", type=_count, default=3, metavar="M",
                   help="time-multiplexed subframes M, or auto: the smallest of 1-6 whose PSNR estimate on the "
                        "early samples is within 0.25 dB of the next larger rank's (synth, dryrun; default 3)")
    g.add_argument("--layer-depths", type=_depths, default=None, metavar="D1,D2",
                   help="layer disparities, front first, in target pixels per view step: two for dual-layer, "
                        "--layers for multilayer (default: chosen among 9 placements around the content's depth "
                        "range, which the scene or its parameters.cfg gives or the views show, by their PSNR "
                        "estimates on the early samples; a negative D1 may be written --layer-depths -1,1)")
    g.add_argument("--layer-scale", type=float, default=1.0, metavar="S",
                   help="layer pixels per target pixel: the layers' resolution relative to the target "
                        "(default 1)")
    g.add_argument("--regularization", type=float, default=1e-4, metavar="LAMBDA",
                   help="Tikhonov weight λ of Γ = λM(‖F‖² + ‖G‖²) over the layer pixels the samples touch, "
                        "M the rank (default 1e-4)")
    g.add_argument("--dtype", choices=("float32", "float64"), default="float32",
                   help="floating type of the solver (default float32)")
    g.add_argument("--kernels", default=None, metavar="{numba,numpy,gl}",
                   help="the solver's path: numba, fused CPU kernels on every core; numpy, the reference; or gl, "
                        "the dual-layer update as a GL 4.3 compute shader (float32, no animations' prior) "
                        "(default numba where it is installed)")
    g = p.add_argument_group("display (multilayer, Eq. 6–7)")
    g.add_argument("--layers", type=_count, default=4, metavar="N",
                   help="attenuation layers N, 2-8, or auto: the smallest of 2-6 whose PSNR estimate on the early "
                        "samples is within 0.25 dB of the next larger count's (synth, dryrun; default 4)")
    g.add_argument("--min-transmittance", type=float, default=1e-3, metavar="T",
                   help="the darkest a layer gets and the floor of the target, so -log stays finite (default 1e-3)")
    g.add_argument("--relaxation", type=float, default=1.0, metavar="LAMBDA",
                   help="SART relaxation λ in (0, 2) (default 1)")
    g.add_argument("--sart-subsets", type=int, default=16, metavar="S",
                   help="SART ordered subsets: views dealt round-robin into S groups (default 16)")
    g.add_argument("--print-dpi", type=float, default=600.0, metavar="DPI",
                   help="DPI of the print-ready transparencies (default 600)")
    g.add_argument("--print-dots", type=int, default=4, metavar="K",
                   help="printer dots per layer pixel on the transparencies (default 4)")
    g = p.add_argument_group("display (optical pixel sharing, Eq. 13)")
    g.add_argument("--factor", type=int, default=2, metavar="K",
                   help="super-resolution per axis: K x K target pixels per panel pixel (default 2)")
    g.add_argument("--low-resolution", choices=("min", "mean"), default="min",
                   help="step 1's low-resolution image, subtracted before the edge image is fitted: min is each "
                        "K x K block's minimum where the edge image is fitted (its mean elsewhere), leaving a "
                        "remainder >= 0 the edge image can add; mean is the block mean everywhere (default min)")
    g.add_argument("--jumble", choices=tuple(JUMBLES), default="tile",
                   help="the jumbling function h that images the back panel over the front: tile (side by side "
                        "K x K times) or mirror (every other tile flipped, as folding optics image it); diagrams in "
                        "hwdisplay/displays/pixel_sharing.py (default tile)")
    g.add_argument("--sparsity", type=float, default=0.0, metavar="LAMBDA",
                   help="L1 weight per sampled pixel on the edge image's front panel (default 0)")
    g = p.add_argument_group("synthesis loop (Algorithms 1–3)")
    g.add_argument("--method", choices=("adaptive", "uniform", "full"), default=d.method,
                   help="adaptive: Algorithm 2 with a sampler that follows the residual (--sampler); uniform: "
                        "the same loop with uniform samples; full: Algorithm 1, every ray (default adaptive)")
    g.add_argument("--sampler", choices=loop.SAMPLERS, default=d.sampler,
                   help="adaptive's sampler: metropolis, the Metropolis–Hastings chains of Algorithm 3; stratified, "
                        "rays shared out over strata of the lattice by their residual and weighted by N_s/n_s in "
                        "the solve (dual-layer, multilayer) (default: stratified where the display weights its "
                        "samples, dual-layer and multilayer; metropolis elsewhere and for animate, whose "
                        "warm-started frames the chains follow to what moved)")
    g.add_argument("--samples-per-iteration", type=int, default=d.samples_per_iteration, metavar="N",
                   help=f"rays proposed and rendered per iteration (default {100 * loop.BATCH_SHARE:g}%% of the "
                        f"rays, at least {loop.BATCH_MIN} and at most {loop.BATCH_MAX}; chains = N / I)")
    g.add_argument("--strata", type=_strata, default=d.strata, metavar="VY,VX,Y,X",
                   help="--sampler stratified: stratum size in views and pixels (default "
                        f"{','.join(map(str, loop.STRATUM))}, the pixel sides doubled while the lattice would "
                        f"hold more than {loop.MAX_STRATA} strata)")
    g.add_argument("--uniform-share", type=float, default=d.uniform_share, metavar="ALPHA",
                   help="--sampler stratified: share of each iteration's rays given to the strata by size alone, "
                        f"the rest by their RMS residual (default {d.uniform_share})")
    g.add_argument("--chain-length", type=int, default=d.chain_length, metavar="I",
                   help=f"proposals per Markov chain per iteration, I of Algorithm 3 (default {d.chain_length}); "
                        "chains = samples-per-iteration / I")
    g.add_argument("--solver-iterations", type=int, default=d.solver_iterations, metavar="N",
                   help="solver iterations per step of Algorithm 2 (line 8): multiplicative updates (dual-layer, "
                        f"pixel sharing) or SART sweeps over all subsets (multilayer) (default {d.solver_iterations})")
    g.add_argument("--max-iterations", type=int, default=d.max_iterations, metavar="K",
                   help=f"iterations K of Algorithm 2, an upper bound (default {d.max_iterations}): full stops "
                        "when an iteration lowers the objective of Eq. 5 by less than --tolerance of itself; "
                        "adaptive and uniform with no budget and no "
                        "--target-psnr when the PSNR estimate rose by less than its standard error or "
                        f"{loop.MIN_RISE_DB:g} dB over {loop.PATIENCE} iterations (stop: converged)")
    g.add_argument("--tolerance", type=float, default=d.tolerance, metavar="REL",
                   help="--method full: stop when an iteration lowers the objective of Eq. 5 by less than this "
                        f"fraction of it; 0 runs every --max-iterations (default {d.tolerance:g})")
    g.add_argument("--target-psnr", type=float, default=None, metavar="DB",
                   help="stop when the PSNR estimated on the validation rays reaches DB")
    g.add_argument("--ray-budget", type=float, default=None, metavar="FRACTION",
                   help="stop when this fraction of all rays has been rendered, e.g. 0.1")
    g.add_argument("--sample-budget", type=float, default=None, metavar="FRACTION",
                   help="stop when the solver's sample set holds this fraction of all rays (pixel sharing, whose "
                        "pre-pass reads the whole image: there the samples cost solve time, not rendering)")
    g.add_argument("--time-budget", type=float, default=None, metavar="SECONDS",
                   help="stop after this many seconds")
    g.add_argument("--epsilon", type=float, default=d.epsilon, metavar="EPS",
                   help="residual threshold ε of Algorithm 3, line 8: a chain does not move onto a proposal whose "
                        "residual is at or below it, and with --accepted-only such a proposal is not solved on "
                        f"either (default {d.epsilon})")
    g.add_argument("--sigma", type=_sigma, default=d.sigma, metavar="S",
                   help="σ of the Gaussian proposal in lattice units, one value or frame,view_y,view_x,y,x "
                        f"(default {d.sigma})")
    g.add_argument("--restart-below", type=float, default=d.restart_below, metavar="RATE",
                   help="a chain whose acceptance over an iteration falls below RATE is re-seeded uniformly "
                        f"(Sec. 4.2; default {d.restart_below})")
    g.add_argument("--temper", type=float, default=d.temper, metavar="BETA",
                   help=f"chains target residual^BETA; 1 is the paper's Eq. 4 (default {d.temper})")
    record = g.add_mutually_exclusive_group()
    record.add_argument("--accepted-only", dest="record_rejected", action="store_const", const=False, default=None,
                        help="solve only on accepted chain moves (Algorithm 3, line 10; the default for pixel sharing)")
    record.add_argument("--all-proposals", dest="record_rejected", action="store_const", const=True,
                        help="solve on every rendered ray, rejected proposals included (the default otherwise)")
    g.add_argument("--validation-rays", type=int, default=None, metavar="N",
                   help="uniform rays held out to estimate PSNR (default 1%% of the rays, 256–16384, at most a "
                        "quarter of them)")
    g.add_argument("--seed", type=int, default=0, help="seed of every random process (default 0)")
    g.add_argument("--evaluate", nargs="?", const="every", default="none", choices=("none", "final", "every"),
                   help="also measure PSNR against the whole target (rendered in chunks, not counted): at "
                        "every iteration (the flag alone) or only at the end (--evaluate final)")
    g.add_argument("--quiet", action="store_true", help="no progress bar")


def _add_render_options(p: argparse.ArgumentParser) -> None:
    """Where the target's rays are rendered: ``--render-workers``, ``--ray-address``
    (:mod:`hwdisplay.scenes.workers`)."""
    g = p.add_argument_group("rendering")
    g.add_argument("--render-workers", type=int, default=None, metavar="N",
                   help="render the rays in N local worker processes, each holding the scene rebuilt from --scene "
                        "(with --ray-address: N Ray actors; default: in this process)")
    g.add_argument("--ray-address", default=None, metavar="ADDRESS",
                   help="render the rays as tasks on Ray actors holding the scene, on the cluster at ADDRESS "
                        "(HOST:PORT of `ray start --head`, auto, or local for one started here; default: the "
                        "RAY_ADDRESS environment variable; needs pip install 'hwdisplay[cluster]')")


def _attach_render_pool(args: argparse.Namespace, scene) -> None:
    """The workers of ``--render-workers``/``--ray-address`` render ``scene``'s rays until the command returns."""
    from hwdisplay.scenes.workers import open_pool

    if args.render_workers is not None and args.render_workers < 1:
        raise InputError(f"--render-workers must be at least 1, got {args.render_workers}")
    args.render_pool = open_pool(scene, args.display, args.render_workers, args.ray_address)


def _closes_render_pool(command: Callable[[argparse.Namespace], int]) -> Callable[[argparse.Namespace], int]:
    """``command``, closing the render workers that :func:`_attach_render_pool` started, however it ends."""
    @functools.wraps(command)
    def run(args: argparse.Namespace) -> int:
        try:
            return command(args)
        finally:
            if getattr(args, "render_pool", None) is not None:
                args.render_pool.close()

    return run


def _add_target_options(p: argparse.ArgumentParser, metavar: str, scene_help: str,
                        displays: tuple[str, ...] = ("dual-layer",)) -> None:
    p.add_argument("--display", choices=displays, default="dual-layer",
                   help="display family: dual-layer (low rank, Eq. 8), multilayer (tomographic, Eq. 6), "
                        "pixel-sharing (super-resolution projector, Eq. 13) (default dual-layer)")
    p.add_argument("--scene", required=True, metavar=metavar, help=scene_help)
    p.add_argument("--out", required=True, type=Path, metavar="DIR", help="result directory (replaced)")


def _add_virtual_options(g, prefix: str = "") -> None:
    g.add_argument("--record", type=Path, metavar="DIR",
                   help=f"{prefix}write every presented subframe of every panel as 8-bit PNGs (PANEL_FLIP.png) "
                        "and index.json")
    g.add_argument("--clock", choices=CLOCKS, default="realtime",
                   help=f"{prefix}the virtual vblank clock: realtime (follows the wall clock, slow work drops "
                        "frames) or simulated (reproducible, as fast as possible); default realtime")


def _add_playback_options(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("output")
    g.add_argument("--prototype", type=Path, metavar="FILE",
                   help="the prototype description (TOML, see calibration/example-prototype.toml); live "
                        "panels unless --virtual")
    g.add_argument("--virtual", action="store_true",
                   help="play on the headless virtual panel (the prototype's panels, or one 60 Hz 8-bit panel "
                        "per layer without --prototype)")
    g.add_argument("--frames", type=int, default=None, metavar="N",
                   help="perceived frames to show (N × M flips); default: until quit when live, 10 virtual")
    _add_virtual_options(g, "with --virtual: ")
    g.add_argument("--timing", type=Path, metavar="FILE",
                   help="where to write the timing record (default RESULT_DIR/timing.json); a new file or an "
                        "earlier timing.json, never another existing file")


class _Parser(argparse.ArgumentParser):
    """An argument parser whose errors are one line and exit 2, like every other input error (the usage
    stays in ``--help``)."""

    def error(self, message: str) -> NoReturn:
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def _version() -> str:
    """The installed package's version (its metadata, as pip knows it)."""
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("hwdisplay")
    except PackageNotFoundError:
        return "(not installed: pip install -e . in the repository)"


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of every subcommand."""
    parser = _Parser(
        prog="hwdisplay",
        description="Adaptive image synthesis for compressive displays (Heide et al. 2013) and their drivers.")
    parser.add_argument("--version", action="version", version=f"hwdisplay {_version()}",
                        help="print the installed version (hwdisplay X.Y.Z) and exit")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)

    p = sub.add_parser("synth", help="compute display parameters for a target (light field)",
                       description="Synthesize display parameters for a target and write a result directory "
                                   "(layers as 16-bit PNG and EXR, perceived views, sample density, "
                                   "convergence plot, result.json).")
    _add_target_options(p, "SPEC", "builtin:NAME[?key=value&...] (builtin:planes, builtin:slice2d) or a path: an "
                                   "HCI light-field folder, a Stanford archive folder, an image pattern with {y} and "
                                   "{x} (and * or named fields such as {v}), a tiled EXR (path?views_y=N&views_x=N, "
                                   "&layer=NAME of a multi-layer EXR) or a Looking Glass quilt (NAME_qsCxRaA.png, "
                                   "or ?columns=C&rows=R); for pixel-sharing an image: builtin:edges, a PNG or "
                                   "an EXR", ("dual-layer", "multilayer", "pixel-sharing"))
    _add_synthesis_options(p)
    _add_render_options(p)

    p = sub.add_parser("animate", help="solve an animated light field frame by frame (Eq. 10)",
                       description="Solve every frame of an animated target on the dual-layer display, each "
                                   "warm-started from the previous one, either as independent stills or with "
                                   "the eye's temporal filter (backward-only smoothing, Sec. 5.3), and write "
                                   "one result per frame (DIR/frames/NNN/), the perceived PSNR at every "
                                   "subframe time (DIR/perceived.png) and DIR/result.json with per-frame and "
                                   "per-transition PSNR. Play it with hwdisplay play DIR.")
    _add_target_options(p, "SEQUENCE", "builtin:moving[?frames=N&speed=S&…] or a folder of numbered light-field "
                                       "folders (frame_00/, frame_01/, …)")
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
    _add_synthesis_options(p)

    p = sub.add_parser("play", help="play a result on the panels of a prototype, or on the virtual panel",
                       description="Stream a result's time-multiplexed subframes to stacked panels in lock-step "
                                   "(subframe m on every panel at once, M subframes per perceived frame at the "
                                   "panels' refresh rate). Live keys: Esc or Q quits (always), Space pauses on "
                                   "the current subframe, Right or N steps one subframe while paused. Writes the "
                                   "timing record as timing.json.")
    p.add_argument("result", type=Path, metavar="RESULT_DIR", help="a result directory of hwdisplay synth")
    _add_playback_options(p)
    p.add_argument("--observe", action="store_true",
                   help="with --virtual: reopen the result's scene and report the perceived PSNR of every view "
                        "(virtual observer on the read-back panels), written to RESULT_DIR/observer.json and "
                        "RESULT_DIR/view_psnr.png")

    p = sub.add_parser("dryrun", help="synthesis, then virtual playback, then a report",
                       description="Synthesize display parameters (as hwdisplay synth), play them on the virtual "
                                   "panel (the live code path on a headless GL context), and report the perceived "
                                   "PSNR of every view as the virtual observer sees the read-back 8-bit panels "
                                   "(DIR/observer.json, DIR/view_psnr.png) and the timing record "
                                   "(DIR/timing.json).")
    _add_target_options(p, "SPEC", "as for synth", ("dual-layer", "multilayer", "pixel-sharing"))
    p.add_argument("--prototype", type=Path, metavar="FILE",
                   help="simulate these panels (default: one 60 Hz 8-bit panel per layer)")
    p.add_argument("--frames", type=int, default=10, metavar="N", help="perceived frames to play (default 10)")
    _add_virtual_options(p)
    _add_synthesis_options(p)
    _add_render_options(p)

    p = sub.add_parser("monitors", help="list monitors and their modes, serial ports and USB devices",
                       description="List the connected monitors with their modes (names and indices for the "
                                   "prototype file's `monitor`), and the serial ports and USB devices a "
                                   "backlight could use.")

    p = sub.add_parser("demo", help="dual-layer synthesis on the built-in 4D scene, adaptive vs uniform",
                       description="Run adaptive synthesis on the built-in 4D scene with each sampler "
                                   "(Metropolis chains, stratified), then uniform sampling at the same ray budget, "
                                   "print a summary table, and play the adaptive result briefly on the virtual "
                                   "panel.")
    p.add_argument("--out", type=Path, default=Path("hwdisplay-demo"), metavar="DIR",
                   help="where the three result directories go, DIR/adaptive, DIR/adaptive-stratified and "
                        "DIR/uniform, with the table in DIR/demo.json and the three runs' convergence in "
                        "DIR/convergence.png; written atomically (default ./hwdisplay-demo)")
    p.add_argument("--scene", default=DEMO_SCENE, metavar="SPEC", help=f"scene (default {DEMO_SCENE})")
    p.add_argument("--seed", type=int, default=0, help="seed (default 0)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")

    p = sub.add_parser("export", help="a result's views as a Looking Glass quilt",
                       description="Write one row of a light-field result's views (the central row unless "
                                   "--row) as a Looking Glass quilt named by its convention, NAME_qsCxRaA.png "
                                   "(8-bit sRGB) or .exr (float): tile 0 at the bottom-left is the leftmost view, "
                                   "tiles run left to right, then upwards.")
    p.add_argument("result", type=Path, metavar="RESULT_DIR", help="a result directory of hwdisplay synth")
    p.add_argument("--quilt", action="store_true", required=True, help="export a quilt (the one format so far)")
    p.add_argument("--source", choices=("perceived", "target"), default="perceived",
                   help="perceived: what the display shows (views/perceived.exr, else the stored layers through "
                        "the display's forward model); target: the result's scene reopened (default perceived)")
    p.add_argument("--out", type=Path, metavar="FILE",
                   help="the quilt: a .png or .exr file (its name gains _qsCxRaA unless it has it) or a folder "
                        "(default RESULT_DIR/SOURCE_qsCxRaA.png)")
    p.add_argument("--row", type=int, metavar="VY", help="the row of views (default the central one)")
    add_hdr_parser(sub)
    from hwdisplay.memory import ENV_VAR

    _add_at_every_level(parser, "--debug", action="store_true", default=False,
                        help="show tracebacks instead of one-line errors")
    _add_at_every_level(parser, "--max-memory", type=_max_memory, default=None, metavar="SIZE",
                        help="the most memory one allocation sized by the input may take, e.g. 4G "
                             f"(default: ${ENV_VAR}, else half of the physical memory or of ulimit -v, "
                             "whichever is less)")
    return parser


def _max_memory(text: str) -> int:
    from hwdisplay.memory import parse_size

    try:
        return parse_size(text)
    except ValueError as error:
        raise argparse.ArgumentTypeError(str(error)) from None


def _add_at_every_level(parser: argparse.ArgumentParser, flag: str, top: bool = True, **kwargs) -> None:
    """``flag`` on ``parser`` and on every subcommand below it, so that it may come before or after any
    subcommand (``hwdisplay --debug hdr play …`` and ``hwdisplay hdr play … --debug`` alike); below the top
    the option has no default of its own, so a value given earlier on the line stands."""
    parser.add_argument(flag, **(kwargs if top else {**kwargs, "default": argparse.SUPPRESS}))
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for child in action.choices.values():
                _add_at_every_level(child, flag, top=False, **kwargs)


def _make_display(args: argparse.Namespace, scene):
    from hwdisplay.displays.dual_layer import DualLayerDisplay
    from hwdisplay.displays.multilayer import MultilayerDisplay
    from hwdisplay.io.transparencies import check_print

    if getattr(args, "display", "dual-layer") == "pixel-sharing":
        from hwdisplay.displays.pixel_sharing import PixelSharingDisplay

        return PixelSharingDisplay(scene.lattice, args.factor, args.jumble, low_resolution=args.low_resolution,
                                   sparsity=args.sparsity, kernels=args.kernels)
    if getattr(args, "display", "dual-layer") == "multilayer":
        if args.layer_depths is not None and len(args.layer_depths) != args.layers:
            raise InputError(f"--layer-depths gives {len(args.layer_depths)} depths for --layers {args.layers}")
        if not 2 <= args.layers <= 8:
            raise InputError(f"--layers must be 2-8, got {args.layers}")
        display = MultilayerDisplay.for_scene(scene, args.layers, args.layer_depths, layer_scale=args.layer_scale,
                                              min_transmittance=args.min_transmittance, relaxation=args.relaxation,
                                              subsets=args.sart_subsets, kernels=args.kernels)
        check_print(args.print_dpi, args.print_dots, display.stack.shape)  # before any work
        return display
    return DualLayerDisplay.for_scene(scene, args.layer_depths, rank=args.rank, layer_scale=args.layer_scale,
                            regularization=args.regularization, dtype=np.dtype(args.dtype), seed=args.seed,
                            kernels=args.kernels)


def _choose_display(args: argparse.Namespace, scene, options):
    """The display of ``synth`` and ``dryrun``, with the layer depths, the rank or the layer count that the
    options leave open chosen on the target (:func:`hwdisplay.selection.choose_display`); prints what was
    chosen. Returns the display and the ``result.json`` fields of the choice."""
    from hwdisplay.selection import choose_display

    kind = getattr(args, "display", "dual-layer")
    if kind == "pixel-sharing":
        return _make_display(args, scene), {}
    stacked = None if kind == "dual-layer" else args.layers
    if stacked == "auto":
        if args.layer_depths is not None:
            raise InputError("--layers auto chooses the number of layers: give --layers N with --layer-depths, or "
                             "leave --layer-depths out")
        stacked = 4
    count = args.rank if kind == "dual-layer" else args.layers

    def make(depths, n):
        field = "rank" if kind == "dual-layer" else "layers"
        return _make_display(argparse.Namespace(**{**vars(args), "layer_depths": tuple(depths), field: n}), scene)

    chosen = choose_display(scene, make, stacked, args.layer_depths, count, options.solver_iterations, options.seed,
                            options.samples_per_iteration)
    print(f"hwdisplay {args.command}: {chosen.text}")
    return chosen.display, chosen.record


def _options(args: argparse.Namespace, **overrides):
    from hwdisplay.synthesis import SynthesisOptions

    fields = ("method", "sampler", "samples_per_iteration", "chain_length", "solver_iterations", "max_iterations",
              "tolerance", "target_psnr", "ray_budget", "sample_budget", "time_budget", "epsilon", "sigma",
              "restart_below", "temper", "strata", "uniform_share", "record_rejected", "validation_rays", "evaluate",
              "seed")
    values = {name: getattr(args, name) for name in fields}
    values.update(overrides)
    options = SynthesisOptions(**values)
    options.check()
    return options


def _check_footprint(args: argparse.Namespace, method: str, lattice, frames: int = 1, choosing: bool = True) -> None:
    """The least memory a run of ``args`` and ``method`` on ``lattice`` (``frames`` of it for an animation) holds
    against the budget, before any work (:func:`hwdisplay.footprint.check_run`): its display, or where the layers'
    placement or count is chosen (``choosing``, :func:`_choose_display`) the most displays the choice holds at
    once (every placement, every candidate count and the chosen placement's display)."""
    from hwdisplay.footprint import check_run
    from hwdisplay.selection import AUTO_LAYERS, AUTO_RANKS, CENTRES, HALF_GAPS

    kind = getattr(args, "display", "dual-layer")
    count = args.rank if kind == "dual-layer" else getattr(args, "layers", 1)
    auto = count == "auto"
    default = (3 if kind == "dual-layer" else 4) if auto else int(count)
    phases = [((default,), "")]
    placing = choosing and kind != "pixel-sharing" and args.layer_depths is None
    if placing:
        phases.append(((default,) * (len(HALF_GAPS) * len(CENTRES)), "the layer placements tried without "
                       "--layer-depths"))
    if auto and choosing:
        option, candidates = ("--rank", AUTO_RANKS) if kind == "dual-layer" else ("--layers", AUTO_LAYERS)
        phases.append(((*candidates, *((default,) if placing else ())), f"the counts tried for {option} auto"))
    counts, why = max(phases, key=lambda phase: sum(phase[0]))
    check_run(args.scene, lattice, kind, method, counts, np.dtype(getattr(args, "dtype", "float32")).itemsize,
              getattr(args, "layer_scale", 1.0), frames, why)


def _open_still(args: argparse.Namespace, method: str):
    """The still target of ``synth``/``dryrun`` (``args.scene`` on ``args.display``): an animation is pointed to
    ``animate``, a run on it that needs more memory than the budget is refused (:func:`_check_footprint`), and a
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
    _check_footprint(args, method, scene.lattice)
    if views_identical(scene):
        warnings.warn(f"--scene {spec}: all {scene.lattice.views} views are the same image, no parallax to "
                      "reproduce: a 2D display would show it", stacklevel=2)
    return scene


@holding_out
@_closes_render_pool
def cmd_synth(args: argparse.Namespace) -> int:
    """``hwdisplay synth``: one synthesis run, one result directory."""
    from hwdisplay.io.results import write_result
    from hwdisplay.synthesis import synthesize

    options = _options(args)
    scene = _open_still(args, options.method)
    _attach_render_pool(args, scene)
    display, choices = _choose_display(args, scene, options)
    result = synthesize(scene, display, options, progress=not args.quiet)
    result.choices = choices
    write_result(result, args.out, args.print_dpi, args.print_dots)
    s = result.summary()
    psnr = "not evaluated" if result.psnr_db is None else f"{result.psnr_db:.2f} dB"
    se = result.history[-1].psnr_estimate_se_db if result.history else float("nan")
    spread = f" ± {se:.2f}" if np.isfinite(se) else ""
    estimate = "no estimate" if np.isnan(result.psnr_estimate_db) else \
        f"estimate {result.psnr_estimate_db:.2f}{spread} dB"
    print(f"{s['method']}: PSNR {psnr} ({estimate}), "
          f"{100 * s['rays_rendered_fraction']:.2f}% of {s['rays_total']} rays rendered, "
          f"{s['rays_used']} used, {s['iterations']} iterations, {s['wall_s']:.1f} s "
          f"({result.stop_text()}) -> {args.out}")
    return 0


def _print_playback(report, quality, numpy_psnr: float | None) -> None:
    print(f"virtual panel ({report.backend}): {report.timing.text()}")
    if quality is not None:
        v = quality.view_psnr_db
        centre = v[(v.shape[0] - 1) // 2, (v.shape[1] - 1) // 2]
        against = "" if numpy_psnr is None else f" (numpy forward model on the float layers: {numpy_psnr:.2f} dB)"
        print(f"virtual observer on the 8-bit panels: PSNR {quality.psnr_db:.2f} dB over all views{against}; "
              f"views {v.min():.2f}-{v.max():.2f} dB, centre {centre:.2f} dB")


@holding_out
def cmd_animate(args: argparse.Namespace) -> int:
    """``hwdisplay animate``: an animation solved frame by frame, one result per frame."""
    from hwdisplay.animation import animate
    from hwdisplay.io.results import write_animation
    from hwdisplay.scenes.sequence import open_sequence
    from hwdisplay.temporal import TemporalFilter

    options = _options(args, evaluate="none")
    if "auto" in (args.rank, args.layers):
        raise InputError("--rank auto and --layers auto apply to synth and dryrun; animate takes --rank M")
    if args.rank < 1:
        raise InputError(f"--rank must be at least 1, got {args.rank}")
    filt = TemporalFilter.parse(args.filter, args.rank)
    for name in ("still_weight", "warm_prior"):
        if not (np.isfinite(getattr(args, name)) and getattr(args, name) >= 0):
            raise InputError(f"--{name.replace('_', '-')} must be finite and >= 0, got {getattr(args, name)}")
    frames = open_sequence(args.scene)
    _check_footprint(args, options.method, frames[0].lattice, len(frames), choosing=False)
    animation = animate(frames, options, args.temporal, filt, lambda scene: _make_display(args, scene),
                        still_weight=args.still_weight, warm_prior=args.warm_prior, progress=not args.quiet)
    write_animation(animation, args.out, args.scene)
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


def cmd_play(args: argparse.Namespace) -> int:
    """``hwdisplay play``: a result on live panels or on the virtual panel."""
    from hwdisplay.drivers.prototype import Prototype, load_prototype
    from hwdisplay.drivers.sequence import read_result_layers
    from hwdisplay.drivers.timing import TimingRecord
    from hwdisplay.io.outdir import check_overwritable, record_written
    from hwdisplay.playback import check_record_dir, play_live, play_virtual, virtual_report

    if args.prototype is None and not args.virtual:
        raise InputError("give --prototype FILE to drive live panels, or --virtual for the virtual panel")
    if not args.virtual and (args.record or args.observe or args.clock != "realtime"):
        raise InputError("--record, --observe and --clock need --virtual")
    if args.frames is not None and args.frames < 1:
        raise InputError(f"--frames must be at least 1, got {args.frames}")
    if args.record is not None:
        check_record_dir(args.record)
    sequence = read_result_layers(args.result)
    prototype = load_prototype(args.prototype) if args.prototype else Prototype.virtual(sequence.shapes)
    prototype.check_layers(sequence.shapes)
    timing_path = args.timing or args.result / "timing.json"
    TimingRecord.check_path(timing_path)  # before playing
    if args.observe:
        check_overwritable("--observe", args.result / "observer.json", args.result / "view_psnr.png")
    if args.virtual:
        if args.observe:
            report, quality, numpy_psnr = virtual_report(args.result, sequence, prototype, args.frames or 10,
                                                         args.clock, args.record)
            record_written(args.result / "observer.json", args.result / "view_psnr.png")  # part of the result now
            _print_playback(report, quality, numpy_psnr)
        else:
            report = play_virtual(sequence, prototype, args.frames or 10, args.clock, args.record)
            _print_playback(report, None, None)
        report.timing.write(timing_path)
    else:
        record = play_live(sequence, prototype, args.frames, notify=operator_lines("play"))
        record.write(timing_path)
        print(f"{prototype.name}: {record.text()}")
    record_written(timing_path)  # a later run into the result may replace it
    print(f"timing record -> {timing_path}")
    return 0


def operator_lines(command: str) -> Callable[[str], None]:
    """What a live playback tells its operator (the key hint, pauses, steps): one flushed line each on
    standard output, ``hwdisplay COMMAND: …``."""
    def say(line: str) -> None:
        print(f"hwdisplay {command}: {line}", flush=True)

    return say


@holding_out
@_closes_render_pool
def cmd_dryrun(args: argparse.Namespace) -> int:
    """``hwdisplay dryrun``: synthesis, virtual playback of the written result, observer report."""
    from hwdisplay.drivers.prototype import Prototype, load_prototype
    from hwdisplay.drivers.sequence import read_result_layers
    from hwdisplay.io.outdir import atomic_directory
    from hwdisplay.io.results import write_result
    from hwdisplay.playback import check_record_dir, virtual_report
    from hwdisplay.synthesis import synthesize

    if args.frames < 1:
        raise InputError(f"--frames must be at least 1, got {args.frames}")
    if args.record is not None:
        check_record_dir(args.record)
        if args.record.resolve() == args.out.resolve() or args.out.resolve() in args.record.resolve().parents:
            raise InputError(f"--record {args.record}: lies in --out {args.out}, which the result replaces")
    options = _options(args, evaluate="final" if args.evaluate == "none" else args.evaluate)
    prototype = load_prototype(args.prototype) if args.prototype else None
    scene = _open_still(args, options.method)
    _attach_render_pool(args, scene)
    display, choices = _choose_display(args, scene, options)
    shapes = {name: layers.shape[1:3] for name, layers in display.parameters().items()}
    if prototype is not None:
        prototype.check_layers(shapes)  # before any work
    result = synthesize(scene, display, options, progress=not args.quiet)
    result.choices = choices
    with atomic_directory(args.out) as work:  # the result and its playback report, all or nothing
        write_result(result, work, args.print_dpi, args.print_dots)
        sequence = read_result_layers(work)  # play exactly what was written
        prototype = prototype or Prototype.virtual(sequence.shapes)
        report, quality, numpy_psnr = virtual_report(work, sequence, prototype, args.frames, args.clock,
                                                     args.record, scene=scene)
        report.timing.write(work / "timing.json")
    s = result.summary()
    print(f"{s['method']}: {100 * s['rays_rendered_fraction']:.2f}% of {s['rays_total']} rays rendered, "
          f"{s['iterations']} iterations, {s['wall_s']:.1f} s ({result.stop_text()}) -> {args.out}")
    _print_playback(report, quality, numpy_psnr)
    print(f"report: {args.out}/observer.json, {args.out}/view_psnr.png, {args.out}/timing.json")
    return 0


def cmd_export(args: argparse.Namespace) -> int:
    """``hwdisplay export``: a result's views as a Looking Glass quilt."""
    from hwdisplay.export import export_quilt

    path, layout, row = export_quilt(args.result, args.source, args.out, args.row)
    print(f"{args.source} views of row {row} as a {layout.columns} x {layout.rows} quilt -> {path}")
    return 0


def cmd_monitors(args: argparse.Namespace) -> int:
    """``hwdisplay monitors``: what a prototype can be connected to."""
    from hwdisplay.drivers.devices import report

    print(report())
    return 0


#: The demo's runs: name (its result directory), method and sampler.
DEMO_RUNS = (("adaptive", "adaptive", "metropolis"), ("adaptive-stratified", "adaptive", "stratified"),
             ("uniform", "uniform", "metropolis"))


@holding_out
def cmd_demo(args: argparse.Namespace) -> int:
    """``hwdisplay demo``: adaptive with each sampler, then uniform at the same ray budget (in the stratified
    run's batches, so as many solves), on the built-in 4D scene, then the adaptive result on the virtual
    panel; all of it written atomically to ``--out``."""
    import json

    from hwdisplay.displays.dual_layer import DualLayerDisplay
    from hwdisplay.drivers.prototype import Prototype
    from hwdisplay.drivers.sequence import read_result_layers
    from hwdisplay.io.outdir import atomic_directory
    from hwdisplay.io.results import write_result
    from hwdisplay.playback import virtual_report
    from hwdisplay.plots import convergence_plot
    from hwdisplay.scenes import open_scene
    from hwdisplay.synthesis import SynthesisOptions, json_ready, synthesize

    scene = open_scene(args.scene)  # a bad scene fails before anything is written
    rows = []
    budget = None
    with atomic_directory(args.out) as work:
        for name, method, sampler in DEMO_RUNS:
            if rows:
                scene = open_scene(args.scene)  # fresh render counters
            display = DualLayerDisplay.for_scene(scene, seed=args.seed)
            options = SynthesisOptions(method=method, sampler=sampler,
                                       samples_per_iteration=max(1000, scene.lattice.size // 140),
                                       solver_iterations=30, max_iterations=200, ray_budget=budget or 0.1,
                                       evaluate="final", seed=args.seed)
            result = synthesize(scene, display, options, progress=not args.quiet)
            write_result(result, work / name)
            s = result.summary()
            budget = s["rays_rendered_fraction"]
            rows.append({"run": name, "method": method, "sampler": sampler if method == "adaptive" else None,
                         "psnr_db": result.psnr_db, "psnr_estimate_db": result.psnr_estimate_db,
                         "rays_rendered_percent": 100 * budget,
                         "rays_used_percent": 100 * s["rays_used"] / s["rays_total"], "iterations": s["iterations"],
                         "wall_s": s["wall_s"]})
        print(f"\ndual-layer rank-3 display, scene {args.scene} ({scene.lattice.size} rays)")
        print(f"{'run':<21}{'PSNR dB':>9}{'estimate':>10}{'% rendered':>12}{'% used':>8}{'solves':>8}{'time s':>8}")
        for r in rows:
            print(f"{r['run']:<21}{r['psnr_db']:>9.2f}{r['psnr_estimate_db']:>10.2f}{r['rays_rendered_percent']:>12.2f}"
                  f"{r['rays_used_percent']:>8.2f}{r['iterations']:>8}{r['wall_s']:>8.1f}")
        uniform = rows[-1]["psnr_db"]
        print("against uniform at the same ray budget: "
              + ", ".join(f"{r['run']} {r['psnr_db'] - uniform:+.2f} dB" for r in rows[:-1])
              + f"; results in {args.out}/" + ", ".join(r["run"] for r in rows))
        convergence_plot(work / "convergence.png",
                         [(r["run"], json.loads((work / r["run"] / "result.json").read_text())["history"])
                          for r in rows], scene.lattice.size, f"dual-layer on {args.scene}: the demo's runs",
                         {"uniform at the same budget": uniform})
        sequence = read_result_layers(work / "adaptive")
        print(f"\nplaying {args.out}/adaptive on the virtual panel (2 panels, 60 Hz, 8 bit):")
        report, quality, numpy_psnr = virtual_report(work / "adaptive", sequence, Prototype.virtual(sequence.shapes),
                                                     frames=10, clock="realtime")
        report.timing.write(work / "adaptive" / "timing.json")
        _print_playback(report, quality, numpy_psnr)
        (work / "demo.json").write_text(json.dumps(json_ready({"scene": args.scene, "seed": args.seed,
                                                                "runs": rows}), indent=1) + "\n")
    return 0


COMMANDS = {"synth": cmd_synth, "animate": cmd_animate, "play": cmd_play, "dryrun": cmd_dryrun,
            "monitors": cmd_monitors, "demo": cmd_demo, "export": cmd_export, "hdr": cmd_hdr}


def _interrupt(signum: int, frame) -> None:
    raise KeyboardInterrupt


@contextlib.contextmanager
def _one_line_warnings(own_process: bool) -> Iterator[None]:
    """This run's warnings on standard error as ``hwdisplay: warning: …``, one line each, like the errors: each
    distinct warning (message and place) once per run, whatever ran before in the process (the filters are
    copied and the once-per-place registries start afresh, so ``-W`` and a caller's filters still apply).

    In-process (``own_process`` false: :func:`main` called with its ``argv``) the caller gets the warnings too,
    issued again on leaving, to its own filters and recorders (``pytest.warns``, ``catch_warnings``)."""
    shown: list[warnings.WarningMessage] = []

    def show(message, category, filename, lineno, file=None, line=None) -> None:
        print(f"hwdisplay: warning: {message}", file=sys.stderr)  # the stream of now (a caller may capture it)
        shown.append(warnings.WarningMessage(message, category, filename, lineno))

    try:
        with warnings.catch_warnings():
            warnings.simplefilter("default", append=True)  # below the caller's filters; resets the registries
            warnings.showwarning = show
            yield
    finally:
        if not own_process:
            for w in shown:
                warnings.warn_explicit(w.message, w.category, w.filename, w.lineno)


def _log_as_one_line_warnings(debug: bool) -> None:
    """The drivers' log records (a backlight lost and re-opened, a sender thread stopped) on standard error
    as ``hwdisplay: warning: …`` lines, like :func:`warnings.warn`'s; with ``--debug`` also the debug ones."""
    for name in ("drivers", "hwdisplay"):
        logger = logging.getLogger(name)
        handler = logging.StreamHandler(sys.stderr)  # this run's standard error
        handler.setFormatter(logging.Formatter("hwdisplay: warning: %(message)s"))
        logger.handlers[:] = [handler]
        logger.setLevel(logging.DEBUG if debug else logging.WARNING)


#: The options and arguments that name files or folders, by their ``args`` name; those in ``_SPECS`` may carry
#: ``?key=value`` options after the path.
_PATH_OPTIONS = {"scene": "--scene", "out": "--out", "result": "RESULT_DIR", "prototype": "--prototype",
                 "record": "--record", "timing": "--timing", "targets": "IMAGE.exr", "frames_in": "FRAMES"}
_SPECS = ("scene", "targets", "frames_in")
#: The longest file name (path component) and path the file system takes, in bytes (Linux: NAME_MAX, PATH_MAX).
NAME_MAX, PATH_MAX = 255, 4096


def _check_path_lengths(args: argparse.Namespace) -> None:
    """Refuse a path that no file system call would take, naming its option: a file name longer than
    :data:`NAME_MAX` or a path longer than :data:`PATH_MAX` bytes (the system's ``File name too long`` names
    neither the option nor which part).

    Raises
    ------
    InputError
        Naming the option, the start of the path and its length.
    """
    for dest, option in _PATH_OPTIONS.items():
        values = getattr(args, dest, None)
        for value in values if isinstance(values, list) else [values]:
            if value is None:
                continue
            path = str(value).partition("?")[0] if dest in _SPECS else str(value)
            longest = max((os.fsencode(part) for part in path.split("/")), key=len)
            start = f"{path[:40]}…" if len(path) > 40 else path
            if len(longest) > NAME_MAX:
                raise InputError(f"{option} {start}: a file name of {len(longest)} bytes, longer than the {NAME_MAX} "
                                 "a file system takes")
            if len(os.fsencode(path)) >= PATH_MAX:
                raise InputError(f"{option} {start}: a path of {len(os.fsencode(path))} bytes, longer than the "
                                 f"{PATH_MAX - 1} a file system takes")


#: A value that argparse would take for an option of its own: a negative number, or a list of numbers that
#: starts with one (``-1,1``, ``-.5,0.5``, ``-1e-3``).
_NEGATIVE_VALUE = re.compile(r"-\.?\d[\d.eE+,-]*")


def _value_options(parser: argparse.ArgumentParser) -> set[str]:
    """The option strings, of ``parser`` and every subcommand below it, that take exactly one value."""
    options = set()
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for child in action.choices.values():
                options |= _value_options(child)
        elif action.option_strings and action.nargs is None:
            options.update(action.option_strings)
    return options


def join_negative_values(parser: argparse.ArgumentParser, argv: Sequence[str]) -> list[str]:
    """``argv`` with each negative-number value written as its option's own (``--layer-depths -1,1`` becomes
    ``--layer-depths=-1,1``), so values beginning with '-' parse as users type them: argparse takes a token
    such as ``-1,1`` for an option, not a value. Only tokens after an option that takes one value and before
    ``--`` are joined."""
    takes_value, out = _value_options(parser), []
    tokens = iter(argv)
    for token in tokens:
        if token == "--":
            out.extend([token, *tokens])
            break
        if token in takes_value:
            value = next(tokens, None)
            if value is not None and _NEGATIVE_VALUE.fullmatch(value):
                out.append(f"{token}={value}")
                continue
            out.append(token)
            if value is not None:
                out.append(value)
            continue
        out.append(token)
    return out


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``hwdisplay`` console script; returns the exit status."""
    from hwdisplay.memory import set_budget

    try:
        parser = build_parser()  # loads the displays' modules (scipy): a Ctrl-C may come meanwhile
        args = parser.parse_args(join_negative_values(parser, sys.argv[1:] if argv is None else argv))
    except KeyboardInterrupt:
        print("hwdisplay: interrupted while starting; nothing was written", file=sys.stderr)
        return 130
    set_budget(args.max_memory)
    command = " ".join(filter(None, (args.command, getattr(args, "hdr_command", None))))  # as typed: hdr synth
    started = time.perf_counter()
    _log_as_one_line_warnings(args.debug)
    # SIGTERM as Ctrl-C: playback restores the desktop and blanks the LEDs, and no partial result is left
    signal.signal(signal.SIGTERM, _interrupt)
    try:
        _check_path_lengths(args)
        with _one_line_warnings(own_process=argv is None):
            return COMMANDS[args.command](args)
    except InputError as error:
        if args.debug:
            raise
        print(f"hwdisplay {command}: error: {error}", file=sys.stderr)
        return 2
    except DeviceError as error:
        if args.debug:
            raise
        print(f"hwdisplay {command}: device error: {error}", file=sys.stderr)
        return 1
    except OSError as error:  # a file system or system error mid-run (disk full, permissions)
        if args.debug:
            raise
        print(f"hwdisplay {command}: error: {error}", file=sys.stderr)
        return 1
    except KeyboardInterrupt as interrupt:  # what lies at --out now: hwdisplay.io.outdir.Interrupted's outcome
        outcome = getattr(interrupt, "outcome", None)
        print(f"hwdisplay {command}: interrupted after {time.perf_counter() - started:.1f} s"
              + (f"; {outcome}" if outcome else ""), file=sys.stderr)
        return 130
    finally:
        if argv is None:  # this process's own command, done: a signal now would only kill its exit, unannounced
            for signum in (signal.SIGINT, signal.SIGTERM):
                signal.signal(signum, signal.SIG_IGN)


if __name__ == "__main__":
    sys.exit(main())
