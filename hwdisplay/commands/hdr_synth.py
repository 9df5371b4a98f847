"""The ``hwdisplay hdr synth`` command: LED levels and LCD images for HDR targets (Eq. 11-12)."""

from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path

from hwdisplay.drivers.backlight.protocol import MAX_LEDS
from hwdisplay.errors import InputError
from hwdisplay.io.outdir import holding_out


def _leds(text: str) -> tuple[int, int]:
    try:
        cols, rows = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected COLUMNSxROWS, e.g. 32x18, got {text!r}") from None
    if cols < 1 or rows < 1:
        raise argparse.ArgumentTypeError(f"the LED grid needs at least 1x1 LEDs, got {text!r}")
    if cols * rows > MAX_LEDS:
        raise argparse.ArgumentTypeError(f"{text}: {cols * rows} LEDs, more than the {MAX_LEDS} a backlight "
                                         "protocol carries")
    return cols, rows


TARGETS_HELP = ("a linear HDR EXR, several EXRs (the frames of an animation, in order), a folder of numbered EXR "
                "frames, or builtin:hdr / builtin:comet[?frames=N&height=H&width=W]; a PNG too (an 8-bit one is "
                "warned about: no high dynamic range to reproduce); negatives within 1e-2 x the median of the "
                "positive values (compression noise) are clamped to 0 with a warning")


@dataclasses.dataclass
class Settings:
    """What ``hdr synth`` solves and how: its options' values, each default the option's (``hdr play`` solves
    frames with these defaults, on its prototype's grid)."""

    targets: list[str] = dataclasses.field(default_factory=list)
    out: Path | None = None
    method: str = "adaptive"
    seed: int = 0
    prototype: Path | None = None
    leds: tuple[int, int] | None = None
    psf_sigma: float | None = None
    leakage: float | None = None
    lcd_bits: int | None = None
    exposure: float | None = None
    pixel_budget: float = 0.25
    iterations: int = 30
    power: float = 0.0
    smooth: float = 0.0
    temporal: str = "smoothed"
    temporal_weight: float | None = None
    sequence_iterations: int = 1500
    quiet: bool = False

    @classmethod
    def from_args(cls, args: argparse.Namespace) -> Settings:
        """The settings that ``hdr synth``'s parsed options give."""
        return cls(**{f.name: getattr(args, f.name) for f in dataclasses.fields(cls)})


def add_parser(commands) -> None:
    """Add ``synth`` to the ``hdr`` subcommands ``commands``."""
    d = Settings()
    p = commands.add_parser("synth", help="LED levels and LCD images for HDR targets",
                            description="Compute LED levels and LCD images for an HDR image or animation and "
                                        "write a result directory (lcd/lcd_FFF.png 16-bit LCD, leds.csv, views/, "
                                        "result.json with the log-luminance PSNR, relative error and backlight "
                                        "power of the solution and of the greedy baseline).")
    p.add_argument("targets", nargs="+", metavar="IMAGE.exr",
                   help=TARGETS_HELP)
    p.add_argument("--out", type=Path, required=True, metavar="DIR", help="the result directory")
    p.add_argument("--method", choices=("greedy", "adaptive", "full"), default=d.method,
                   help="greedy: Seetzen et al. 2004 (the baseline); adaptive: Eq. 12 on a fraction of the pixels "
                        "chosen by the Metropolis-Hastings chains; full: Eq. 12 on every pixel (default adaptive)")
    p.add_argument("--seed", type=int, default=d.seed, help=f"seed of every random process (default {d.seed})")
    p.add_argument("--prototype", type=Path, metavar="FILE",
                   help="take the LED grid, PSF, leakage and LCD bit depth from this prototype's [backlight]")
    p.add_argument("--leds", type=_leds, default=None, metavar="COLSxROWS", help="LED grid (default 32x18)")
    p.add_argument("--psf-sigma", type=float, default=None, metavar="S",
                   help="Gaussian PSF sigma in LED pitches (default 1)")
    p.add_argument("--leakage", type=float, default=None, help="LCD transmittance when closed (default 0.001)")
    p.add_argument("--lcd-bits", type=int, default=None, help="LCD bit depth (default: the prototype's, else 10)")
    p.add_argument("--exposure", type=float, default=None,
                   help="factor from file values to full white (default: the 99th percentile luminance of the "
                        "first frame maps to full white)")
    p.add_argument("--pixel-budget", type=float, default=d.pixel_budget, metavar="F",
                   help=f"adaptive: fraction of the pixels in the LED subproblem (default {d.pixel_budget})")
    p.add_argument("--iterations", type=int, default=d.iterations,
                   help=f"adaptive/full: iterations of Algorithm 2 (default {d.iterations}; full uses 10)")
    p.add_argument("--power", type=float, default=d.power,
                   help=f"weight of the power-saving term of Γ (default {d.power:g})")
    p.add_argument("--smooth", type=float, default=d.smooth,
                   help=f"weight of the LED smoothness term of Γ (default {d.smooth:g})")
    p.add_argument("--temporal", choices=("smoothed", "filtered", "independent"), default=d.temporal,
                   help="animations: smoothed solves all frames' LED levels jointly with the spatio-temporal PSF of "
                        "Eq. 12 (non-causal; the default); filtered ties each frame to the previous one only (for "
                        "frames that arrive one at a time); independent solves every frame alone")
    p.add_argument("--temporal-weight", type=float, default=None, metavar="W",
                   help="weight of the temporal term (default 0.014 smoothed, 0.01 filtered; benchmarks/hdr.py "
                        "measures the trade-off)")
    p.add_argument("--sequence-iterations", type=int, default=d.sequence_iterations, metavar="N",
                   help=f"smoothed: L-BFGS-B iterations of the joint solve (default {d.sequence_iterations})")
    p.add_argument("--quiet", action="store_true", help="no progress bar")


def _prototype_backlight(path: Path | None):
    """The prototype's ``[backlight]`` table and its LCD panel, or ``(None, None)`` without a prototype."""
    if path is None:
        return None, None
    from hwdisplay.drivers.prototype import load_prototype

    prototype = load_prototype(path)
    if prototype.backlight is None:
        raise InputError(f"--prototype {path}: has no [backlight] table")
    return prototype.backlight, prototype.panel(prototype.backlight.lcd)


def _backlight_settings(args: Settings, spec, panel, height: int, width: int):
    """The backlight and display options from the prototype's [backlight] table and the options."""
    from hwdisplay.hdr import make_backlight

    leds = args.leds or (tuple(spec.leds) if spec else (32, 18))
    sigma = args.psf_sigma if args.psf_sigma is not None else (spec.psf_sigma if spec else 1.0)
    psf = spec.psf_kernel() if spec is not None and args.psf_sigma is None else None
    leakage = args.leakage if args.leakage is not None else (spec.leakage if spec else 1e-3)
    bits = args.lcd_bits if args.lcd_bits is not None else (panel.bit_depth if panel else 10)
    positions = spec.positions if spec is not None and args.leds is None else None
    gains = spec.gains if spec is not None and args.leds is None else None
    return make_backlight(height, width, leds, sigma, psf, positions, gains), {"leakage": leakage, "lcd_bits": bits}


#: ``--lcd-bits``: 1 … 16 (the LCD frames are 16-bit PNGs; 0, no quantisation, is the library's model only).
LCD_BITS = (1, 16)


def check_synth_options(args: Settings) -> None:
    """Refuse ``hdr synth``'s out-of-range options before anything is read or solved.

    Raises
    ------
    InputError
        Naming the option: ``--pixel-budget`` outside (0, 1], ``--iterations`` or ``--sequence-iterations``
        below 1, ``--lcd-bits`` outside :data:`LCD_BITS`, ``--psf-sigma`` not finite > 0, ``--leakage``
        outside [0, 1), ``--power``, ``--smooth`` or ``--temporal-weight`` not finite >= 0.
    """
    import math

    if not 0 < args.pixel_budget <= 1:
        raise InputError(f"--pixel-budget is a fraction of the pixels in (0, 1], got {args.pixel_budget}")
    for option, value in (("--iterations", args.iterations), ("--sequence-iterations", args.sequence_iterations)):
        if value < 1:
            raise InputError(f"{option} must be a positive integer, got {value}")
    low, high = LCD_BITS
    if args.lcd_bits is not None and not low <= args.lcd_bits <= high:
        raise InputError(f"--lcd-bits must be {low}-{high}, got {args.lcd_bits}")
    if args.psf_sigma is not None and not (math.isfinite(args.psf_sigma) and args.psf_sigma > 0):
        raise InputError(f"--psf-sigma must be a finite number > 0 of LED pitches, got {args.psf_sigma}")
    if args.leakage is not None and not 0 <= args.leakage < 1:
        raise InputError(f"--leakage must be in [0, 1), got {args.leakage}")
    for option, value in (("--power", args.power), ("--smooth", args.smooth),
                          ("--temporal-weight", args.temporal_weight)):
        if value is not None and not (math.isfinite(value) and value >= 0):
            raise InputError(f"{option} must be a finite number >= 0, got {value}")


@holding_out
def run(args: argparse.Namespace) -> int:
    """``hwdisplay hdr synth``."""
    made = solve(Settings.from_args(args), command_line=getattr(args, "command_line", None))
    print(f"{summary(args.method, made)} -> {args.out}")
    return 0


def summary(method: str, s: dict) -> str:
    """The one-line summary of a solve: PSNR, relative error and power against greedy, pixels used, time."""
    def db(value: float | None) -> str:  # the record's null: an exact fit (HDR PSNRs are always measured)
        return "inf" if value is None else f"{value:.2f}"

    return (f"hdr {method}: log-luminance PSNR {db(s['psnr_db'])} dB (greedy {db(s['psnr_greedy_db'])} dB), "
            f"relative error {s['relative_error']:.4f} (greedy {s['relative_error_greedy']:.4f}), backlight power "
            f"{100 * s['backlight_power']:.1f}% (greedy {100 * s['backlight_power_greedy']:.1f}%), "
            f"{100 * s['pixels_used_fraction']:.1f}% of the pixels in the LED subproblem, {s['frames']} frame(s)"
            + (f", walking-LED {s['walking_led']:.4f}" if s["frames"] > 1 else "") + f", {s['wall_s']:.1f} s")


@holding_out
def solve(args: Settings, command_line: list[str] | None = None) -> dict:
    """Solve ``hdr synth``'s targets and write the result directory ``args.out`` (held from the start, checked
    before any work; ``command_line`` recorded in its ``result.json``); return its summary."""
    import sys

    from hwdisplay.drivers.prototype import load_prototype
    from hwdisplay.geometry import lcd_geometry
    from hwdisplay.hdr import check_exposure_warning, open_hdr_target, resize_target, run_hdr
    from hwdisplay.io.hdr_results import write_hdr_result
    from hwdisplay.synthesis import SynthesisOptions

    check_synth_options(args)
    spec, panel = _prototype_backlight(args.prototype)
    geometry = None if args.prototype is None else lcd_geometry(load_prototype(args.prototype))
    target = open_hdr_target(args.targets, args.exposure)
    if panel is not None and (target.frames.shape[2], target.frames.shape[1]) != panel.resolution:
        print(f"hdr synth: resampling {target.frames.shape[2]}x{target.frames.shape[1]} to the LCD's "
              f"{panel.width}x{panel.height}", file=sys.stderr)
        target = resize_target(target, panel.resolution)
    _, height, width, _ = target.frames.shape
    backlight, display = _backlight_settings(args, spec, panel, height, width)  # the LED grid refused first
    pixels = height * width
    options = SynthesisOptions(method=args.method,
                               samples_per_iteration=max(1000, pixels // 32), solver_iterations=20,
                               max_iterations=args.iterations if args.method == "adaptive" else 10,
                               ray_budget=args.pixel_budget if args.method == "adaptive" else None,
                               sigma=(0.0, 0.0, 0.0, 3.0, 3.0), seed=args.seed)
    options.check()
    check_exposure_warning(target)  # once every option is known good: a refused run is its error line alone
    run = run_hdr(target, backlight, args.method, args.temporal, options, progress=not args.quiet,
                  power=args.power, smooth=args.smooth, temporal_weight=args.temporal_weight,
                  sequence_iterations=args.sequence_iterations, **display)
    return write_hdr_result(run, args.out, command_line=command_line, geometry=geometry)

