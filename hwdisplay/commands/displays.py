"""The display families on the command line: each one's options (a function adding its option group) and the
display its options make (a function each), looked up by ``--display``; and the choice of the layers' placement,
rank or count that the options leave open (:func:`choose_display`)."""

from __future__ import annotations

import argparse
from collections.abc import Callable

import numpy as np

from hwdisplay.commands import arguments as types
from hwdisplay.errors import InputError


def add_dual_layer_options(p: argparse.ArgumentParser) -> None:
    """The dual-layer display's options (Eq. 8), with the layer geometry and solver path the other families share."""
    g = p.add_argument_group("display (dual-layer, Eq. 8; the layer geometry also for multilayer)")
    g.add_argument("--rank", type=types.count, default=3, metavar="M",
                   help="time-multiplexed subframes M, or auto: the smallest of 1-6 whose PSNR estimate on the "
                        "early samples is within 0.25 dB of the next larger rank's (synth, dryrun; default 3)")
    g.add_argument("--layer-depths", type=types.depths, default=None, metavar="D1,D2",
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


def add_multilayer_options(p: argparse.ArgumentParser) -> None:
    """The multilayer display's options (Eq. 6-7)."""
    g = p.add_argument_group("display (multilayer, Eq. 6–7)")
    g.add_argument("--layers", type=types.count, default=4, metavar="N",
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


def add_pixel_sharing_options(p: argparse.ArgumentParser) -> None:
    """The optical pixel-sharing display's options (Eq. 13)."""
    from hwdisplay.displays.pixel_sharing import JUMBLES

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


#: The option groups of each display family, by its ``--display`` name.
OPTIONS: dict[str, Callable[[argparse.ArgumentParser], None]] = {
    "dual-layer": add_dual_layer_options, "multilayer": add_multilayer_options,
    "pixel-sharing": add_pixel_sharing_options}


def add_display_options(p: argparse.ArgumentParser, displays: tuple[str, ...]) -> None:
    """The option groups of ``displays`` (the dual-layer one always: its layer geometry is shared)."""
    for name in dict.fromkeys(("dual-layer", *displays)):
        OPTIONS[name](p)


def dual_layer(args: argparse.Namespace, scene):
    """The dual-layer display of ``args`` for ``scene``."""
    from hwdisplay.displays.dual_layer import DualLayerDisplay

    return DualLayerDisplay.for_scene(scene, args.layer_depths, rank=args.rank, layer_scale=args.layer_scale,
                                      regularization=args.regularization, dtype=np.dtype(args.dtype), seed=args.seed,
                                      kernels=args.kernels)


def multilayer(args: argparse.Namespace, scene):
    """The multilayer display of ``args`` for ``scene``, its transparencies' print checked before any work."""
    from hwdisplay.displays.multilayer import MultilayerDisplay
    from hwdisplay.io.transparencies import check_print

    if args.layer_depths is not None and len(args.layer_depths) != args.layers:
        raise InputError(f"--layer-depths gives {len(args.layer_depths)} depths for --layers {args.layers}")
    if not 2 <= args.layers <= 8:
        raise InputError(f"--layers must be 2-8, got {args.layers}")
    display = MultilayerDisplay.for_scene(scene, args.layers, args.layer_depths, layer_scale=args.layer_scale,
                                          min_transmittance=args.min_transmittance, relaxation=args.relaxation,
                                          subsets=args.sart_subsets, kernels=args.kernels)
    check_print(args.print_dpi, args.print_dots, display.stack.shape)  # before any work
    return display


def pixel_sharing(args: argparse.Namespace, scene):
    """The optical pixel-sharing display of ``args`` for ``scene``."""
    from hwdisplay.displays.pixel_sharing import PixelSharingDisplay

    return PixelSharingDisplay(scene.lattice, args.factor, args.jumble, low_resolution=args.low_resolution,
                               sparsity=args.sparsity, kernels=args.kernels)


#: The function making each display family's display from the options, by its ``--display`` name.
MAKERS = {"dual-layer": dual_layer, "multilayer": multilayer, "pixel-sharing": pixel_sharing}


def make_display(args: argparse.Namespace, scene):
    """The display that ``args.display`` (dual-layer without it) and its options make for ``scene``."""
    return MAKERS[getattr(args, "display", "dual-layer")](args, scene)


def choose_display(args: argparse.Namespace, scene, options):
    """The display of ``synth`` and ``dryrun``, with the layer depths, the rank or the layer count that the
    options leave open chosen on the target (:func:`hwdisplay.selection.choose_display`); prints what was
    chosen. Returns the display and the ``result.json`` fields of the choice."""
    from hwdisplay import selection

    kind = getattr(args, "display", "dual-layer")
    if kind == "pixel-sharing":
        return make_display(args, scene), {}
    stacked = None if kind == "dual-layer" else args.layers
    if stacked == "auto":
        if args.layer_depths is not None:
            raise InputError("--layers auto chooses the number of layers: give --layers N with --layer-depths, or "
                             "leave --layer-depths out")
        stacked = 4
    count = args.rank if kind == "dual-layer" else args.layers

    def make(depths, n):
        field = "rank" if kind == "dual-layer" else "layers"
        return make_display(argparse.Namespace(**{**vars(args), "layer_depths": tuple(depths), field: n}), scene)

    chosen = selection.choose_display(scene, make, stacked, args.layer_depths, count, options.solver_iterations,
                                      options.seed, options.samples_per_iteration)
    print(f"hwdisplay {args.command}: {chosen.text}")
    return chosen.display, chosen.record
