"""The ``hwdisplay hdr`` commands: ``hdr synth`` and ``hdr play`` (HDR dual modulation, Sec. 5.4)."""

from __future__ import annotations

import argparse

from hwdisplay.commands import hdr_play, hdr_synth


def add_parser(sub) -> None:
    """Add ``hdr synth`` and ``hdr play`` to the subcommands ``sub``."""
    hdr = sub.add_parser("hdr", help="HDR dual modulation: optimized LED backlight + LCD (Sec. 5.4)",
                         description="HDR displays: an LCD in front of a blurred LED backlight (Eq. 11-12).")
    commands = hdr.add_subparsers(dest="hdr_command", metavar="HDR_COMMAND", required=True)
    hdr_synth.add_parser(commands)
    hdr_play.add_parser(commands)


def run(args: argparse.Namespace) -> int:
    """``hwdisplay hdr …``: dispatch to the HDR command."""
    return {"synth": hdr_synth.run, "play": hdr_play.run}[args.hdr_command](args)
