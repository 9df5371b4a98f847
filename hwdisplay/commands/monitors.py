"""The ``hwdisplay monitors`` command: what a prototype can be connected to."""

from __future__ import annotations

import argparse


def add_parser(sub) -> None:
    """Add ``monitors`` to the subcommands ``sub``."""
    sub.add_parser("monitors", help="list monitors and their modes, serial ports and USB devices",
                       description="List the connected monitors with their modes (names and indices for the "
                                   "prototype file's `monitor`), and the serial ports and USB devices a "
                                   "backlight could use.")


def run(args: argparse.Namespace) -> int:
    """``hwdisplay monitors``: what a prototype can be connected to."""
    from hwdisplay.drivers.devices import report

    print(report())
    return 0
