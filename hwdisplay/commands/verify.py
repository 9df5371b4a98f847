"""The ``hwdisplay verify`` command: show a result on a prototype, capture it, report the camera PSNR."""

from __future__ import annotations

import argparse
from pathlib import Path

CAMERA_HELP = ("uvc:N (a USB camera), folder:DIR (patterns written to DIR/patterns/, captures read from "
               "DIR/captures/) or virtual:RIG.toml (the virtual rig, calibration/rig-example.toml)")


def add_camera_options(p: argparse.ArgumentParser) -> None:
    """``--prototype``, ``--camera``, ``--profile``, ``--capture-command``, ``--capture-timeout``, ``--virtual``,
    ``--square-px`` (shared by ``verify`` and ``refine``)."""
    p.add_argument("--prototype", type=Path, required=True, metavar="FILE",
                   help="the prototype the result was made for (synth --prototype)")
    p.add_argument("--camera", required=True, metavar="SPEC", help=CAMERA_HELP)
    p.add_argument("--profile", type=Path, default=None, metavar="PROFILE",
                   help="show the result through this calibration profile (hwdisplay calibrate) instead of the "
                        "prototype's own")
    p.add_argument("--capture-command", default=None, metavar="CMD",
                   help="folder: cameras: run CMD for each capture, {path} replaced by the file it must write")
    p.add_argument("--capture-timeout", type=float, default=120.0, metavar="S",
                   help="folder: cameras: seconds to wait for each capture (default 120)")
    p.add_argument("--virtual", action="store_true",
                   help="show on the virtual panel (a virtual: camera always does)")
    p.add_argument("--square-px", type=int, default=None, metavar="N",
                   help="side of the front panel's ChArUco squares that give the camera's pose (default: a tenth "
                        "of the panel's shorter side)")


def open_bench_parts(args: argparse.Namespace):
    """``(prototype, camera)`` from the options of :func:`add_camera_options` (the camera not yet opened)."""
    from hwdisplay.camera_view import apply_profile
    from hwdisplay.drivers.cameras import open_camera
    from hwdisplay.drivers.prototype import load_prototype

    prototype = load_prototype(args.prototype)
    if args.profile is not None:
        prototype = apply_profile(prototype, args.profile)
    camera = open_camera(args.camera, capture_command=args.capture_command, timeout_s=args.capture_timeout)
    return prototype, camera


def add_parser(sub) -> None:
    """Add ``verify`` to the subcommands ``sub``."""
    p = sub.add_parser("verify", help="show a result on a prototype, capture it, report the camera PSNR",
                       description="Find the camera's pose from a ChArUco board on the front panel, show the "
                                   "result's subframes through the panel path play uses (the profile's homography "
                                   "and LUT), capture and average them, undistort and warp the capture into the "
                                   "front layer's frame, and compare it with the target view the camera position "
                                   "sees, after the fitted radiometric scale (hwdisplay/camera_view.py). Writes "
                                   "verify.json (camera_psnr_db), captured.png, seen.png, target.png and error.png.")
    p.add_argument("result", type=Path, metavar="RESULT", help="a result directory of synth --prototype")
    add_camera_options(p)
    p.add_argument("--out", type=Path, default=None, metavar="DIR", help="where to write (default RESULT/verify)")


def run(args: argparse.Namespace) -> int:
    """``hwdisplay verify``."""
    from hwdisplay.verify import verify
    from hwdisplay.verify_hdr import is_hdr_result, verify_hdr_result

    prototype, camera = open_bench_parts(args)
    out = args.out or args.result / "verify"
    if is_hdr_result(args.result):  # an HDR result (hdr synth --prototype): hwdisplay/verify_hdr.py
        record = verify_hdr_result(args.result, prototype, camera, out, virtual=args.virtual, square_px=args.square_px)
        print(f"camera PSNR {record['camera_psnr_db']:.2f} dB (HDR, camera at {record['camera_position_mm']} mm) "
              f"-> {out / 'verify.json'}")
        return 0
    record = verify(args.result, prototype, camera, out, virtual=args.virtual, square_px=args.square_px)
    print(f"camera PSNR {record['camera_psnr_db']:.2f} dB (scale {record['radiometric_scale']:.4g}, camera at "
          f"{record['camera_position_mm']} mm, {100 * record['target_fraction_seen']:.0f} % of the target seen) "
          f"-> {out / 'verify.json'}")
    return 0
