"""The ``hwdisplay calibrate`` command: measure a prototype with a camera, write the profile ``play`` reads."""

from __future__ import annotations

import argparse
from pathlib import Path


def add_parser(sub) -> None:
    """Add ``calibrate`` to the subcommands ``sub``."""
    p = sub.add_parser("calibrate", help="measure a prototype with a camera and write its calibration profile",
                       description="Show calibration patterns on the prototype's panels, capture them with a "
                                   "camera and write the profile that play and hdr play read. geometry: a "
                                   "ChArUco board on each panel in turn (the others open), the camera pose from "
                                   "the front panel, each panel's homography (the front defines the frame); "
                                   "response: a ramp of drive levels on each panel in turn at several exposures "
                                   "(the camera's response removed), each panel's inverse response as a lut CSV; "
                                   "backlight (HDR prototypes): the LEDs lit in sparse groups, the PSF (psf_sigma "
                                   "and a measured kernel EXR), LED positions and gains as the profile's "
                                   "[backlight] table (a linear camera). "
                                   "Writes PROFILE, PROFILE.report.json (pose, reprojection errors, residuals) "
                                   "and, with --keep-captures, the captures under PROFILE-captures/.")
    p.add_argument("--prototype", type=Path, required=True, metavar="FILE",
                   help="the prototype (drivers/prototype.py); every panel needs position_mm and pixel_pitch_mm")
    p.add_argument("--camera", required=True, metavar="SPEC",
                   help="uvc:N (a USB camera), folder:DIR (patterns written to DIR/patterns/, captures read "
                        "from DIR/captures/ under the same names) or virtual:RIG.toml (the virtual rig, "
                        "calibration/rig-example.toml)")
    p.add_argument("--out", type=Path, required=True, metavar="PROFILE.toml", help="the profile to write")
    p.add_argument("--steps", default=None, metavar="STEPS",
                   help="comma-separated steps: geometry, response, backlight (default every step the prototype "
                        "and camera support: geometry; response with a camera that sets its exposure, uvc: or "
                        "virtual:; backlight with a prototype that has a [backlight] table)")
    p.add_argument("--capture-command", default=None, metavar="CMD",
                   help="folder: cameras: run CMD for each capture, {path} replaced by the file it must write "
                        "(e.g. 'gphoto2 --capture-image-and-download --filename {path}')")
    p.add_argument("--capture-timeout", type=float, default=120.0, metavar="S",
                   help="folder: cameras: seconds to wait for each capture (default 120)")
    p.add_argument("--virtual", action="store_true",
                   help="show the patterns on the virtual panel (a virtual: camera always does)")
    p.add_argument("--keep-captures", action="store_true", help="keep the captures under PROFILE-captures/")
    p.add_argument("--square-px", type=int, default=None, metavar="N",
                   help="ChArUco square side in panel pixels (default: a tenth of the panel's shorter side)")


def run(args: argparse.Namespace) -> int:
    """``hwdisplay calibrate``."""
    from hwdisplay.calibrate.profile import calibrate, parse_steps, supported_steps
    from hwdisplay.drivers.cameras import open_camera
    from hwdisplay.drivers.prototype import load_prototype

    given = None if args.steps is None else parse_steps(args.steps)
    prototype = load_prototype(args.prototype)
    camera = open_camera(args.camera, capture_command=args.capture_command, timeout_s=args.capture_timeout)
    steps = supported_steps(prototype, camera) if given is None else given
    print(f"calibrate: steps {', '.join(steps)}")
    geometry = calibrate(prototype, camera, args.out, steps, virtual=args.virtual, keep_captures=args.keep_captures,
                         square_px=args.square_px)
    print(f"camera at {geometry.camera_position_mm.round(1).tolist()} mm, front board reprojection "
          f"{geometry.reprojection_px:.3f} px")
    for name, g in geometry.panels.items():
        print(f"  {name}: {g.corners} corners ({g.markers_seen} of {g.markers} markers), residual "
              f"{g.residual_px:.3f} px")
    print(f"wrote {args.out} and {args.out.with_suffix('.report.json')}")
    return 0
