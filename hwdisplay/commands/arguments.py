"""The option groups that several subcommands share (the synthesis loop, rendering, the target, playback) and
their argument types; the display families' own options are in :mod:`hwdisplay.commands.displays` (built from
:mod:`hwdisplay.registry`)."""

from __future__ import annotations

import argparse
from pathlib import Path

from hwdisplay.drivers.timing import CLOCKS


def sigma(text: str) -> float | tuple[float, ...]:
    try:
        values = tuple(float(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number or 5 comma-separated numbers, got {text!r}") from None
    if len(values) not in (1, 5):
        raise argparse.ArgumentTypeError(f"expected 1 or 5 values (frame,view_y,view_x,y,x), got {text!r}")
    return values[0] if len(values) == 1 else values


def strata(text: str) -> tuple[int, ...]:
    try:
        values = tuple(int(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected 4 comma-separated integers VY,VX,Y,X, got {text!r}") from None
    if len(values) != 4 or min(values) < 1:
        raise argparse.ArgumentTypeError(f"expected 4 positive integers VY,VX,Y,X, got {text!r}")
    return values


def smoothness(text: str) -> float | str:
    """``--smoothness``: ``auto`` or a number (its range is ``SynthesisOptions.check``'s, an ``InputError``)."""
    from hwdisplay.priors import SMOOTHNESS_AUTO

    if text.strip().lower() == SMOOTHNESS_AUTO:
        return SMOOTHNESS_AUTO
    try:
        return float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected {SMOOTHNESS_AUTO} or a number BETA >= 0, got {text!r}") from None


def add_synthesis_options(p: argparse.ArgumentParser, still: bool = True) -> None:
    """The synthesis loop's options (Algorithms 1-3, :class:`hwdisplay.synthesis.SynthesisOptions`), with
    ``--evaluate`` and ``--smoothness`` where ``still`` (a still frame's: an animation's frames always measure
    their PSNRs and solve with their own proximal prior)."""
    from hwdisplay import synthesis as loop
    from hwdisplay.solvers.relaxation import FULL_RELAXATION

    d = loop.SynthesisOptions()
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
    g.add_argument("--strata", type=strata, default=d.strata, metavar="VY,VX,Y,X",
                   help="--sampler stratified: stratum size in views and pixels (default "
                        f"{','.join(map(str, loop.STRATUM))}, the pixel sides doubled while the lattice would "
                        f"hold more than {loop.MAX_STRATA} strata)")
    g.add_argument("--uniform-share", type=float, default=d.uniform_share, metavar="ALPHA",
                   help="--sampler stratified: share of each iteration's rays given to the strata by size alone, "
                        f"the rest by their RMS residual (default {d.uniform_share}; with no --ray-budget it "
                        f"holds to {100 * loop.SETTLE_SHARE:g}%% of the rays sampled, then falls as the root of "
                        "that share over the share sampled)")
    g.add_argument("--coverage", type=int, default=d.coverage, metavar="N",
                   help="--sampler stratified: after each iteration's batch, one more ray (not a validation ray, "
                        "within the ray budget, at most half a batch) through every sparsely reached layer pixel "
                        "(reached by some ray, by fewer than half the layer's median) that fewer than N sampled "
                        "rays cross: the layers' margin pixels that only the outer views reach, which the strata "
                        f"miss and leave as garbage (default {d.coverage}; 0: off). "
                        "Measured at 25 %% of "
                        "the rays, dual-layer rank 3, seeds 0-2, on 9 x 9-view HCI folders: +0.22 to +0.38 dB "
                        "at ±0.3 px of disparity, +0.17 to +0.24 at ±0.8, +0.11 to +0.18 at ±1.6 (covering every "
                        "pixel; the sparse ones alone gave the same within 0.04 dB)")
    if still:
        g.add_argument("--smoothness", type=smoothness, default=d.smoothness, metavar="auto|BETA",
                       help="adaptive, dual-layer: the layers' graph-smoothness prior on a sparse sample set "
                            "(GNMF), BETA rays through a layer pixel, fading to nothing as the samples fill the "
                            "lattice. auto (default): half of each round's updates solved from the same layers "
                            "with none and with BETA 1, the one that lowers the validation rays' error beyond its "
                            "standard error kept for the rest (after 3 rounds kept alike, solved alone), the last "
                            "round's updates early-stopped on that error, up to 4x (every round's where the run "
                            "ends on convergence, a target or a time budget: slice2d 28.70 against 28.48 dB, at "
                            "about 2.5x the time) "
                            "(measured at 10 %%, seeds 0-2, "
                            "against 0: rendered 9 x 9-view Cornell box 41.28 against 41.11 dB, full 41.65; "
                            "checkers 17 x 17 views 19.12 against 19.03, full 19.61; demo, seed 0, 27.85 against "
                            "27.83; about 1.4x the time). 0: off, Eq. 9 as the paper has it; BETA > 0: fixed "
                            "(+0.10 dB on that Cornell box, -4 dB on a 5 x 5-view one at 25 %%)")
    g.add_argument("--chain-length", type=int, default=d.chain_length, metavar="I",
                   help=f"proposals per Markov chain per iteration, I of Algorithm 3 (default {d.chain_length}); "
                        "chains = samples-per-iteration / I")
    g.add_argument("--solver-iterations", type=int, default=None, metavar="N",
                   help="solver iterations per step of Algorithm 2 (line 8): multiplicative updates (dual-layer, "
                        "pixel sharing) or SART sweeps over all subsets (multilayer) (default "
                        f"{loop.SOLVER_ITERATIONS}; {loop.FULL_SOLVER_ITERATIONS} for --method full, whose iterations "
                        "are the checks of its convergence stop)")
    g.add_argument("--max-iterations", type=int, default=d.max_iterations, metavar="K",
                   help=f"iterations K of Algorithm 2, an upper bound (default {d.max_iterations}): full stops "
                        "when an iteration lowers the objective of Eq. 5 by less than --tolerance of itself; "
                        "adaptive and uniform with no budget and no --target-psnr when the PSNR estimate rose by "
                        f"less than its standard error over {loop.PATIENCE} iterations, or by less than "
                        f"{loop.MIN_GAIN_DB:g} dB per 1 %% of the rays rendered (its slope "
                        f"over {loop.SLOPE_WINDOW} iterations; stop: converged)")
    g.add_argument("--tolerance", type=float, default=d.tolerance, metavar="REL",
                   help="--method full: stop when an iteration (--solver-iterations updates, "
                        f"{loop.FULL_SOLVER_ITERATIONS} by default; the dual-layer's over-relaxed, w = "
                        f"{FULL_RELAXATION:g}, each one that raised the objective redone as Eq. 9) lowers the "
                        "objective of Eq. 5 by less than this fraction of it; 0 runs every --max-iterations "
                        f"(default {d.tolerance:g})")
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
    g.add_argument("--sigma", type=sigma, default=d.sigma, metavar="S",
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
                        "quarter of them; adaptive and uniform with no budget and no target: at least "
                        f"{loop.STOP_VALIDATION} or {100 * loop.STOP_VALIDATION_SHARE:g}%% of the rays, the fewer, for "
                        "the convergence stop)")
    g.add_argument("--seed", type=int, default=0, help="seed of every random process (default 0)")
    if still:
        g.add_argument("--evaluate", nargs="?", const="every", default="none", choices=("none", "final", "every"),
                       help="also measure PSNR against the whole target (rendered in chunks, not counted): at "
                            "every iteration (the flag alone) or only at the end (--evaluate final)")
    g.add_argument("--quiet", action="store_true", help="no progress bar")


def add_render_options(p: argparse.ArgumentParser) -> None:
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


def add_target_options(p: argparse.ArgumentParser, metavar: str, scene_help: str,
                        displays: tuple[str, ...] = ("dual-layer",)) -> None:
    from hwdisplay import registry

    p.add_argument("--display", choices=displays, default="dual-layer", help=registry.display_help())
    p.add_argument("--scene", required=True, metavar=metavar, help=scene_help)
    p.add_argument("--out", required=True, type=Path, metavar="DIR", help="result directory (replaced)")


def add_virtual_options(g, prefix: str = "") -> None:
    g.add_argument("--record", type=Path, metavar="DIR",
                   help=f"{prefix}write every presented subframe of every panel as 8-bit PNGs (PANEL_FLIP.png) "
                        "and index.json")
    g.add_argument("--clock", choices=CLOCKS, default="realtime",
                   help=f"{prefix}the virtual vblank clock: realtime (follows the wall clock, slow work drops "
                        "frames) or simulated (reproducible, as fast as possible); default realtime")


def add_playback_options(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("output")
    g.add_argument("--prototype", type=Path, metavar="FILE",
                   help="the prototype description (TOML, see calibration/example-prototype.toml); live "
                        "panels unless --virtual")
    g.add_argument("--virtual", action="store_true",
                   help="play on the headless virtual panel (the prototype's panels, or one 60 Hz 8-bit panel "
                        "per layer without --prototype)")
    g.add_argument("--frames", type=int, default=None, metavar="N",
                   help="perceived frames to show (N × M flips); default: until quit when live, 10 virtual")
    add_virtual_options(g, "with --virtual: ")
    g.add_argument("--timing", type=Path, metavar="FILE",
                   help="where to write the timing record (default RESULT_DIR/timing.json); a new file or an "
                        "earlier timing.json, never another existing file")
