"""The ``hwdisplay refine`` command: refine a result on a prototype by what a camera sees (camera in the loop)."""

from __future__ import annotations

import argparse
from pathlib import Path

from hwdisplay.commands.verify import add_camera_options, open_bench_parts


def _position(text: str) -> tuple[float, float, float]:
    try:
        values = tuple(float(v) for v in text.split(","))
    except ValueError:
        values = ()
    if len(values) != 3:
        raise argparse.ArgumentTypeError(f"expected X,Y,Z in mm, got {text!r}")
    return values  # type: ignore[return-value]


def add_parser(sub) -> None:
    """Add ``refine`` to the subcommands ``sub``."""
    p = sub.add_parser("refine", help="refine a result on a prototype by what a camera sees (camera in the loop)",
                       description="Show the result, capture it at each camera position, and update the layers by "
                                   "the display model's adjoint applied to the captured residual (the capture is "
                                   "the forward value; hwdisplay/camera_loop.py), so that defects the model lacks "
                                   "are corrected on the panels the camera sees. Writes a normal result directory "
                                   "whose result.json records the camera PSNR per position and round.")
    p.add_argument("result", type=Path, metavar="RESULT", help="a result directory of synth --prototype")
    add_camera_options(p)
    p.add_argument("--out", type=Path, required=True, metavar="DIR", help="the refined result directory")
    p.add_argument("--rounds", type=int, default=4, metavar="K", help="camera-in-the-loop updates (default 4)")
    p.add_argument("--step", type=float, default=1.0, metavar="S",
                   help="fraction of the linearised exact step each update takes (default 1)")
    p.add_argument("--position", type=_position, action="append", default=None, metavar="X,Y,Z",
                   help="a camera position in mm from the front panel's centre (repeat for several; the camera "
                        "must be movable: virtual:); default: where the camera is")


def run(args: argparse.Namespace) -> int:
    """``hwdisplay refine``."""
    from hwdisplay.refine import refine
    from hwdisplay.verify_hdr import is_hdr_result, refine_hdr_result

    prototype, camera = open_bench_parts(args)
    if is_hdr_result(args.result):  # an HDR result: its LEDs and LCD refined (hwdisplay/verify_hdr.py)
        record = refine_hdr_result(args.result, prototype, camera, args.out, positions=args.position,
                                   rounds=args.rounds, step=args.step, virtual=args.virtual, square_px=args.square_px,
                                   command_line=getattr(args, "command_line", None))["refine"]
        for n, row in enumerate(zip(*record["camera_psnr_db"], strict=True)):
            print(f"  position {n} at {record['positions_mm'][n]} mm: camera PSNR {row[0]:.2f} -> {row[-1]:.2f} dB")
        print(f"refined in {args.rounds} rounds -> {args.out}")
        return 0
    fields = refine(args.result, prototype, camera, args.out, positions=args.position, rounds=args.rounds,
                    step=args.step, virtual=args.virtual, square_px=args.square_px,
                    command_line=getattr(args, "command_line", None))
    before, after = fields["camera_psnr_before_db"], fields["camera_psnr_after_db"]
    for n, (b, a) in enumerate(zip(before, after, strict=True)):
        print(f"  position {n} at {fields['positions_mm'][n]} mm: camera PSNR {b:.2f} -> {a:.2f} dB")
    print(f"refined in {args.rounds} rounds -> {args.out}")
    return 0
