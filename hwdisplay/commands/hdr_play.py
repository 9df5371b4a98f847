"""The ``hwdisplay hdr play`` command: an HDR result, or HDR frames solved first, on a prototype: the LCD on a
panel, the LEDs over serial, USB or UDP."""

from __future__ import annotations

import argparse
import warnings
from pathlib import Path

from hwdisplay.commands import hdr_synth, runs
from hwdisplay.drivers.backlight.driver import LINK_WAIT_S, MAX_MISSED
from hwdisplay.drivers.backlight.protocol import PROTOCOLS
from hwdisplay.drivers.timing import TimingRecord
from hwdisplay.errors import DeviceError, InputError
from hwdisplay.io.leds import check_record_path, write_led_record
from hwdisplay.io.outdir import record_written


def add_parser(commands) -> None:
    """Add ``play`` to the ``hdr`` subcommands ``commands``."""
    p = commands.add_parser("play", help="play an HDR result or HDR frames: LCD on a panel, LEDs over serial/USB",
                            description="Play an HDR result (of hwdisplay hdr synth), or HDR frames solved first "
                                        "(as hdr synth with its defaults, on the prototype's LED grid and LCD), on a "
                                        "prototype: the LCD on its panel window (or the virtual panel), the LED "
                                        "levels over the backlight's transport, latched with the LCD's frame flip.")
    p.add_argument("frames_in", nargs="+", metavar="FRAMES",
                   help="a result directory of hwdisplay hdr synth, or " + hdr_synth.TARGETS_HELP)
    p.add_argument("--prototype", type=Path, default=None, metavar="FILE",
                   help="the prototype file (required unless --virtual: then one LCD of the result's size at "
                        "60 Hz and a virtual backlight)")
    p.add_argument("--backlight", default=None, metavar="URL",
                   help="serial:///dev/ttyACM0 or a device path (?baudrate=N: its rate), socket://host:port, "
                        "rfc2217://host:port, udp://host:port, usb:VID:PID or virtual (default: the prototype's)")
    p.add_argument("--protocol", choices=PROTOCOLS, default=None,
                   help="LED protocol (default: the prototype's); ddp, drgb, dnrgb, tpm2net and e131 go over udp://")
    p.add_argument("--virtual", action="store_true", help="the LCD on the headless virtual panel")
    p.add_argument("--frames", type=int, default=None, metavar="N",
                   help="frames to show (default: all, once; a still result on live panels: held until Esc/Q)")
    p.add_argument("--loop", action="store_true", help="repeat until Esc/Q")
    p.add_argument("--frame-rate", type=float, default=None, metavar="HZ",
                   help="animation frames per second (default: one frame per refresh)")
    p.add_argument("--timing", type=Path, default=None, metavar="FILE",
                   help="where to write the timing record, as hwdisplay play's (default RESULT_DIR/timing.json "
                        "for a result directory, none for frames solved first); a new file or an earlier "
                        "timing.json, never another existing file")
    p.add_argument("--led-record", type=Path, default=None, metavar="FILE",
                   help="where to write the LED levels submitted at each shown frame, as CSV with a header "
                        "(shown,frame,time_s,led_0,...; default RESULT_DIR/leds_played.csv for a result directory, "
                        "none for frames solved first); a new file or an earlier LED record, never another file")
    p.add_argument("--max-missed", type=float, default=MAX_MISSED, metavar="FRACTION",
                   help="the fraction of frames the backlight may fail to show (lost on the link, or superseded "
                        "because it could not keep up) before hdr play exits 1 (default "
                        f"{MAX_MISSED:g}); with --virtual the loop waits for the link to take each frame (up to "
                        f"{LINK_WAIT_S:g} s), so there only a stalled link supersedes one")


def run(args: argparse.Namespace) -> int:
    """``hwdisplay hdr play``: a result directory, or frames solved into a temporary one first."""
    import tempfile

    from hwdisplay.hdr_play import check_devices, check_play_options

    if args.prototype is None and not args.virtual:
        raise InputError("--prototype FILE is needed to play on the panels (or use --virtual)")
    if not 0.0 <= args.max_missed <= 1.0:  # NaN too
        raise InputError(f"--max-missed must be a fraction in [0, 1], got {args.max_missed:g}")
    # before any solve: the backlight URL and protocol (the prototype's or the options'), --frames, --frame-rate
    check_play_options(args.prototype, backlight_url=args.backlight, protocol=args.protocol, frames=args.frames,
                       frame_rate=args.frame_rate)
    given = Path(args.frames_in[0])
    is_result = len(args.frames_in) == 1 and (given / "result.json").is_file()
    timing = args.timing or (given / "timing.json" if is_result else None)
    if timing is not None:
        TimingRecord.check_path(timing)  # before any solve or playback
    args.led_record = args.led_record or (given / "leds_played.csv" if is_result else None)
    if args.led_record is not None:
        check_record_path(args.led_record)
    if is_result:
        return _play(args, given, timing)
    check_devices(args.prototype, args.backlight, args.protocol, args.virtual)  # a solve is not thrown away
    with tempfile.TemporaryDirectory(prefix="hwdisplay-hdr-") as work:
        solve = hdr_synth.Settings(targets=list(args.frames_in), out=Path(work) / "result", prototype=args.prototype)
        print(f"{hdr_synth.summary(solve.method, hdr_synth.solve(solve))}; playing it")
        return _play(args, Path(work) / "result", timing)


def _play(args: argparse.Namespace, result: Path, timing: Path | None) -> int:
    from hwdisplay.hdr_play import play_result

    report = play_result(result, args.prototype, backlight_url=args.backlight, protocol=args.protocol,
                         virtual=args.virtual, frames=args.frames, loop=args.loop, frame_rate=args.frame_rate,
                         notify=None if args.virtual else runs.operator_lines("hdr play"))
    print(f"hdr play: {report.text()}")
    if timing is not None:
        report.timing.write(timing)
        record_written(timing)  # a later hdr synth may still replace the result it lies in
        print(f"timing record -> {timing}")
    if args.led_record is not None:
        write_led_record(args.led_record, report.frame_index, report.frame_times, report.levels)
        record_written(args.led_record)
        print(f"LED record -> {args.led_record}")
    d = report.driver_stats
    if d is not None and not d.online:
        raise DeviceError(f"the backlight was lost and not back when playback ended ({d.last_error}): "
                          f"{d.offline_s:.1f} s of the LCD were shown without its LEDs")
    if d is not None and d.missed > args.max_missed:
        raise DeviceError(f"the backlight did not show {d.lost + d.superseded} of {d.submitted} frames "
                          f"({d.missed:.1%}, more than --max-missed {args.max_missed:g}): {d.lost} lost on the link, "
                          f"{d.superseded} superseded (last error: {d.last_error})")
    if d is not None and d.disconnects:
        warnings.warn(f"the backlight link was lost {d.disconnects} time(s) during playback: {d.offline_s:.1f} s "
                      "of the LCD were shown without its LEDs", stacklevel=1)
    return 0

