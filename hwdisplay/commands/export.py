"""The ``hwdisplay export`` command: a result's views as a Looking Glass quilt."""

from __future__ import annotations

import argparse
from pathlib import Path


def add_parser(sub) -> None:
    """Add ``export`` to the subcommands ``sub``."""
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


def run(args: argparse.Namespace) -> int:
    """``hwdisplay export``: a result's views as a Looking Glass quilt."""
    from hwdisplay.export import export_quilt

    path, layout, row = export_quilt(args.result, args.source, args.out, args.row)
    print(f"{args.source} views of row {row} as a {layout.columns} x {layout.rows} quilt -> {path}")
    return 0
