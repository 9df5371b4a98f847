"""The ``hwdisplay play`` command: a result on live panels or on the virtual panel."""

from __future__ import annotations

import argparse
from pathlib import Path

from hwdisplay.commands import arguments, runs
from hwdisplay.errors import InputError


def add_parser(sub) -> None:
    """Add ``play`` to the subcommands ``sub``."""
    p = sub.add_parser("play", help="play a result on the panels of a prototype, or on the virtual panel",
                       description="Stream a result's time-multiplexed subframes to stacked panels in lock-step "
                                   "(subframe m on every panel at once, M subframes per perceived frame at the "
                                   "panels' refresh rate). Live keys: Esc or Q quits (always), Space pauses on "
                                   "the current subframe, Right or N steps one subframe while paused. Writes the "
                                   "timing record as timing.json.")
    p.add_argument("result", type=Path, metavar="RESULT_DIR", help="a result directory of hwdisplay synth")
    arguments.add_playback_options(p)
    p.add_argument("--observe", action="store_true",
                   help="with --virtual: reopen the result's scene and report the perceived PSNR of every view "
                        "(virtual observer on the read-back panels), written to RESULT_DIR/observer.json and "
                        "RESULT_DIR/view_psnr.png")


def run(args: argparse.Namespace) -> int:
    """``hwdisplay play``: a result on live panels or on the virtual panel."""
    from hwdisplay.drivers.loop import check_frames
    from hwdisplay.drivers.prototype import Prototype, load_prototype
    from hwdisplay.drivers.sequence import read_result_layers
    from hwdisplay.drivers.timing import TimingRecord
    from hwdisplay.io.outdir import check_overwritable, record_written
    from hwdisplay.playback import check_record_dir, play_live, play_virtual, virtual_report

    if args.prototype is None and not args.virtual:
        raise InputError("give --prototype FILE to drive live panels, or --virtual for the virtual panel")
    if not args.virtual and (args.record or args.observe or args.clock != "realtime"):
        raise InputError("--record, --observe and --clock need --virtual")
    check_frames(args.frames)
    if args.record is not None:
        check_record_dir(args.record)
    sequence = read_result_layers(args.result)
    prototype = load_prototype(args.prototype) if args.prototype else Prototype.virtual(sequence.shapes)
    prototype.check_layers(sequence.shapes)
    if args.prototype:  # a result made for a prototype's geometry plays on that geometry only
        from hwdisplay.geometry import check_result_geometry

        check_result_geometry(prototype, args.result)
    timing_path = args.timing or args.result / "timing.json"
    TimingRecord.check_path(timing_path)  # before playing
    if args.observe:
        check_overwritable("--observe", args.result / "observer.json", args.result / "view_psnr.png")
    if args.virtual:
        if args.observe:
            report, quality, numpy_psnr = virtual_report(args.result, sequence, prototype, args.frames or 10,
                                                         args.clock, args.record)
            record_written(args.result / "observer.json", args.result / "view_psnr.png")  # part of the result now
            runs.print_playback(report, quality, numpy_psnr)
        else:
            report = play_virtual(sequence, prototype, args.frames or 10, args.clock, args.record)
            runs.print_playback(report, None, None)
        report.timing.write(timing_path)
    else:
        record = play_live(sequence, prototype, args.frames, notify=runs.operator_lines("play"))
        record.write(timing_path)
        print(f"{prototype.name}: {record.text()}")
    record_written(timing_path)  # a later run into the result may replace it
    print(f"timing record -> {timing_path}")
    return 0
