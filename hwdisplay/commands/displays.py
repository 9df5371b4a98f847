"""The display families on the command line, looked up in :mod:`hwdisplay.registry`: each display's options (the
fields of its options dataclass, as option groups), the display its options make (looked up by ``--display``), and
the choice of the layers' placement, rank or count that the options leave open (:func:`choose_display`)."""

from __future__ import annotations

import argparse
import functools
from collections.abc import Callable
from typing import Any

from hwdisplay import registry
from hwdisplay.errors import InputError


def _argument_type(parse: Callable[[str], Any] | None) -> Callable[[str], Any] | None:
    """``parse`` as an argparse ``type``: a library parser's ``ValueError`` becomes argparse's one-line message
    (``int`` and ``float`` stay themselves, so argparse names them as before)."""
    if parse is None or parse in (int, float):
        return parse

    @functools.wraps(parse)
    def parsed(text: str) -> Any:
        try:
            return parse(text)
        except ValueError as error:
            raise argparse.ArgumentTypeError(str(error)) from None

    return parsed


def add_display_options(p: argparse.ArgumentParser, displays: tuple[str, ...]) -> None:
    """The option groups of ``displays`` (the dual-layer one always: its layer geometry is shared), built from
    each display's options dataclass (:func:`hwdisplay.registry.command_options`)."""
    for title, options in registry.command_options(tuple(dict.fromkeys(("dual-layer", *displays)))):
        g = p.add_argument_group(title)
        for o in options:
            extra = {"choices": o.choices} if o.choices is not None else {}
            g.add_argument(o.flag, type=_argument_type(o.parse), default=o.default, metavar=o.metavar, help=o.help,
                           **extra)


def make_display(args: argparse.Namespace, scene, **overrides: Any):
    """The display that ``args.display`` (dual-layer without it) and its options make for ``scene``, with
    ``overrides`` of its options (its registry entry's :meth:`~hwdisplay.registry.DisplayEntry.make`)."""
    entry = registry.get(getattr(args, "display", "dual-layer"))
    return entry.make(scene, args, getattr(args, "seed", 0), **overrides)


def choose_display(args: argparse.Namespace, scene, options):
    """The display of ``synth`` and ``dryrun``, with the layer depths, the rank or the layer count that the
    options leave open chosen on the target (:func:`hwdisplay.selection.choose_display`; a display whose registry
    entry counts nothing is made as given); prints what was chosen. Returns the display and the ``result.json``
    fields of the choice."""
    from hwdisplay import selection
    from hwdisplay.stops import placement_iterations
    from hwdisplay.synthesis import validation_size

    entry = registry.get(getattr(args, "display", "dual-layer"))
    counted = entry.count
    if counted is None:
        return make_display(args, scene), {}
    count = getattr(args, counted.field)
    stacked = count if counted.layers else None
    if stacked == "auto":
        if args.layer_depths is not None:
            raise InputError(f"--{counted.field} auto chooses the number of layers: give --{counted.field} N with "
                             "--layer-depths, or leave --layer-depths out")
        stacked = entry.default(counted.field)

    def make(depths, n):
        return make_display(args, scene, layer_depths=tuple(depths), **{counted.field: n})

    reserved = 0 if options.ray_budget is None else validation_size(options, scene.lattice.size)
    chosen = selection.choose_display(scene, make, stacked, args.layer_depths, count, placement_iterations(options),
                                      options.seed, options.samples_per_iteration, options.ray_budget, reserved)
    print(f"hwdisplay {args.command}: {chosen.text}")
    return chosen.display, chosen.record
