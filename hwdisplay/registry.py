"""The displays by name: one table from a display's name to everything the rest of the tree asks of it.

An entry (:class:`DisplayEntry`) names the display's model (a :class:`~hwdisplay.displays.base.DisplayModel`), its
options (a dataclass of :class:`DisplayOptions` whose fields carry their help text, made with :func:`option`; the
command line builds its ``--OPTIONS`` from them, :func:`command_options`), the writer and reader of its result
directory, the check of its ``display_config`` in a result record, its layers' names, the display rebuilt from a
result's stored layers, and its virtual observer (and the fragment shader that observer runs). The command line
(``--display``), scene opening (:func:`hwdisplay.scenes.open_target`), result reading (:mod:`hwdisplay.io.schema`),
the footprint check (:mod:`hwdisplay.footprint`), export and playback (:mod:`hwdisplay.playback`) look a display up
here (:func:`get`) instead of comparing its name.

Adding a display is one module (its model, its options, its hooks) and one :func:`register` call; the built-in
displays are registered below (their options in :mod:`hwdisplay.displays.options`, their record checks in
:mod:`hwdisplay.io.schema`, their observers in :mod:`hwdisplay.drivers.observer`). References are
``"module:attribute"`` strings resolved on first use (or the objects themselves), so that reading the table imports
no display and no GL.
"""

from __future__ import annotations

import dataclasses
import importlib
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from hwdisplay.errors import InputError
from hwdisplay.footprint import PIXEL_SHARING_BYTES

#: A reference to an object: the object itself or ``"package.module:attribute[.attribute]"``.
Ref = Any

#: The kinds of result a display writes: a light field (``synth``, ``play``) or an HDR result (``hdr synth``).
KINDS = ("light-field", "hdr")


def resolve(ref: Ref) -> Any:
    """The object ``ref`` names (``ref`` itself unless it is a ``"module:attribute"`` string; ``None`` stays)."""
    if not isinstance(ref, str):
        return ref
    module, _, path = ref.partition(":")
    obj: Any = importlib.import_module(module)
    for name in path.split(".") if path else ():
        obj = getattr(obj, name)
    return obj


def option(default: Any, help: str, *, metavar: str | None = None, parse: Ref = None,
           choices: Ref = None) -> Any:
    """A field of a display's options: its default and what the command line says of it.

    Parameters
    ----------
    default
        The value when the option is not given (also the dataclass default).
    help
        The option's help text, as ``--help`` shows it.
    metavar
        The value's name in ``--help``.
    parse
        ``str -> value``, raising ``ValueError`` with a message for a malformed value (a reference); by default
        the type of ``default`` (``int``, ``float``; ``str`` as given).
    choices
        The values allowed (a tuple, or a reference to one, resolved when the parser is built).
    """
    return field(default=default, metadata={"help": help, "metavar": metavar, "parse": parse, "choices": choices})


class DisplayOptions:
    """The options of a display, a dataclass of :func:`option` fields; :meth:`make` builds the display.

    A field's name is its command-line option with ``-`` for ``_`` (``layer_scale`` is ``--layer-scale``); two
    displays that share a field (the layer geometry) declare it alike and the command line shows it once.
    """

    def make(self, scene, seed: int = 0):
        """The display these options describe for ``scene`` (its lattice, its depth range); ``seed`` seeds the
        display's random start where it has one.

        Raises
        ------
        InputError
            Naming the option and its value where the options disagree with each other or with the scene.
        """
        raise NotImplementedError

    @classmethod
    def from_namespace(cls, values: Any, **overrides: Any) -> DisplayOptions:
        """The options from an object with one attribute per field (parsed command-line arguments), with
        ``overrides``; a field the object lacks keeps its default."""
        given = {f.name: getattr(values, f.name) for f in dataclasses.fields(cls) if hasattr(values, f.name)}
        return cls(**{**given, **overrides})


@dataclass(frozen=True)
class CommandOption:
    """A display option as the command line adds it: ``parser.add_argument(flag, dest=dest, ...)``."""

    flag: str
    dest: str
    default: Any
    help: str
    metavar: str | None
    parse: Callable[[str], Any] | None
    choices: tuple | None


@dataclass(frozen=True)
class Count:
    """What a display's size is counted in, where the command line may leave it to a choice on the content
    (:func:`hwdisplay.selection.choose_display`, ``--rank auto`` / ``--layers auto``).

    Attributes
    ----------
    field
        The options field holding the count (``rank``, ``layers``).
    phrase
        How a message says it, ``{}`` the count (``of rank {}``, ``of {} layers``).
    layers
        Whether the count is the number of layers (a stack placed at that many depths); else the subframes of
        a stack of two.
    """

    field: str
    phrase: str
    layers: bool = False


@dataclass(frozen=True)
class DisplayEntry:
    """One row of the table: a display and what the tree asks of it (references resolved by :meth:`get`).

    Attributes
    ----------
    name
        The display's name: ``--display NAME``, ``display`` in ``result.json``, ``DisplayModel.name``.
    model
        Its :class:`~hwdisplay.displays.base.DisplayModel` class.
    options
        Its :class:`DisplayOptions` dataclass (``None``: none on the command line of ``synth``).
    summary
        A few words for ``--display``'s help (``low rank, Eq. 8``).
    title
        The heading of its options in ``--help``.
    label
        What messages call it (default: its name).
    kind
        The kind of result it writes, one of :data:`KINDS`.
    construct
        ``(scene, **keyword options) -> display``: the Python API's :func:`hwdisplay.api.make_display`.
    writer, reader
        Write its result directory (light field: :func:`~hwdisplay.io.results.write_result`); read one back for
        playback, its record checked (light field: :func:`~hwdisplay.drivers.sequence.read_result_layers`).
    files
        ``(display, folder, **options)``: the files of its own a result directory holds beyond the layers
        (multilayer: print-ready transparencies), or ``None``.
    geometry
        ``(config, lattice, path) -> expected``: check its ``display_config`` in a record; the ``layer_shape``
        (and ``margin``) the lattice gives, which the record must hold.
    rank
        The ``display_config.rank`` (subframes per frame) every such result has, ``None`` if any.
    layer_names
        ``config -> names``: its layers, front first, as the result directory names their files.
    restore
        ``(lattice, config, layer) -> display`` with the stored layers as ξ, ``layer(name, subframes, shape)``
        reading one, ``(subframes, pixels, channels)``; ``None`` where a result cannot be turned back into one.
    observer
        ``(lattice, config, layers) -> observer``: the virtual observer of its panels' read-back transmittance
        ``layers`` (by name, each ``(M, h, w, 3)``), a context manager with ``views()``
        (:mod:`hwdisplay.drivers.observer`); ``None`` if it has none.
    shader
        The fragment shader that observer runs (a file of :mod:`hwdisplay.shaders`).
    count
        What its size is counted in where the options may leave it open (:class:`Count`); ``None``: no layer
        placement or count is chosen for it.
    image_target
        Whether its target may be a plain image (a 2D display: a PNG or EXR for ``--scene``).
    target_bytes
        Bytes per target pixel and channel it holds, checked against the memory budget when the target opens.
    layer_bytes
        ``(pixels, count, channels, itemsize) -> bytes`` of its layers (:mod:`hwdisplay.footprint`), ``None``
        if they are counted elsewhere.
    """

    name: str
    model: Ref
    options: Ref = None
    summary: str = ""
    title: str = ""
    label: str = ""
    kind: str = "light-field"
    construct: Ref = None
    writer: Ref = "hwdisplay.io.results:write_result"
    reader: Ref = "hwdisplay.drivers.sequence:read_result_layers"
    files: Ref = None
    geometry: Ref = None
    rank: int | None = None
    layer_names: Ref = None
    restore: Ref = None
    observer: Ref = None
    shader: str | None = None
    count: Count | None = None
    image_target: bool = False
    target_bytes: int = 0
    layer_bytes: Ref = None

    def __post_init__(self) -> None:
        if self.kind not in KINDS:
            raise ValueError(f"display {self.name!r}: kind must be one of {', '.join(KINDS)}, got {self.kind!r}")
        if not self.label:
            object.__setattr__(self, "label", self.name)

    def get(self, attribute: str) -> Any:
        """The object an attribute refers to (a ``"module:attribute"`` string resolved)."""
        return resolve(getattr(self, attribute))

    def make(self, scene, values: Any, seed: int = 0, **overrides: Any):
        """The display for ``scene`` from ``values`` (its options, or an object with one attribute per option:
        parsed command-line arguments) with ``overrides`` (:meth:`DisplayOptions.make`)."""
        options = self.get("options")
        if not isinstance(values, options):
            values = options.from_namespace(values, **overrides)
        elif overrides:
            values = dataclasses.replace(values, **overrides)
        return values.make(scene, seed)

    def default(self, name: str) -> Any:
        """The default of option ``name``."""
        return next(f.default for f in dataclasses.fields(self.get("options")) if f.name == name)


_TABLE: dict[str, DisplayEntry] = {}


def register(entry: DisplayEntry) -> DisplayEntry:
    """Add ``entry`` to the table (replacing none: a name is registered once); return it."""
    if entry.name in _TABLE:
        raise ValueError(f"a display named {entry.name!r} is registered already")
    _TABLE[entry.name] = entry
    return entry


def unregister(name: str) -> None:
    """Remove the display ``name`` from the table (a display a test registered)."""
    _TABLE.pop(name, None)


def names(kind: str | None = "light-field") -> tuple[str, ...]:
    """The registered displays writing results of ``kind`` (``None``: every display), in registration order."""
    return tuple(name for name, entry in _TABLE.items() if kind is None or entry.kind == kind)


def entries(kind: str | None = "light-field") -> tuple[DisplayEntry, ...]:
    """The entries of :func:`names`."""
    return tuple(_TABLE[name] for name in names(kind))


def get(name: str, kind: str | None = None) -> DisplayEntry:
    """The entry of the display ``name`` (of ``kind`` if given).

    Raises
    ------
    InputError
        If no such display is registered.
    """
    entry = _TABLE.get(name) if isinstance(name, str) else None
    if entry is None or (kind is not None and entry.kind != kind):
        raise InputError(f"display must be one of {', '.join(names(kind))}, got {name!r}")
    return entry


def display_help() -> str:
    """``--display``'s help: every light-field display with its summary."""
    listed = ", ".join(f"{e.name} ({e.summary})" if e.summary else e.name for e in entries())
    return f"display family: {listed} (default dual-layer)"


def command_options(displays: tuple[str, ...]) -> list[tuple[str, list[CommandOption]]]:
    """The command-line options of ``displays``' option fields, grouped under each display's title in order; a
    field two displays share is listed once, under the first.

    Raises
    ------
    ValueError
        If two displays declare one field differently (the command line could not say which is meant).
    """
    seen: dict[str, CommandOption] = {}
    groups = []
    for name in displays:
        entry = get(name)
        listed = []
        for f in dataclasses.fields(entry.get("options")) if entry.options is not None else ():
            meta = f.metadata
            parse = resolve(meta.get("parse")) or (type(f.default) if type(f.default) in (int, float) else None)
            choices = resolve(meta.get("choices"))
            command = CommandOption(f"--{f.name.replace('_', '-')}", f.name, f.default, meta["help"],
                                    meta.get("metavar"), parse, tuple(choices) if choices is not None else None)
            if f.name in seen:
                if seen[f.name] != command:
                    raise ValueError(f"display {name!r} declares option {command.flag} unlike another display")
                continue
            seen[f.name] = command
            listed.append(command)
        if listed:
            groups.append((entry.title or f"display ({name})", listed))
    return groups


_FOOTPRINT = "hwdisplay.footprint"
_SCHEMA = "hwdisplay.io.schema"
_OPTIONS = "hwdisplay.displays.options"
_EXPORT = "hwdisplay.export"
_OBSERVER = "hwdisplay.drivers.observer"

register(DisplayEntry(
    "dual-layer", "hwdisplay.displays.dual_layer:DualLayerDisplay", f"{_OPTIONS}:DualLayerOptions",
    summary="low rank, Eq. 8", title="display (dual-layer, Eq. 8; the layer geometry also for multilayer)",
    construct="hwdisplay.displays.dual_layer:DualLayerDisplay.for_scene", geometry=f"{_SCHEMA}:pair_geometry",
    layer_names=f"{_SCHEMA}:front_back", restore=f"{_EXPORT}:restore_dual_layer",
    observer=f"{_OBSERVER}:stack_observer", shader="observer.frag", count=Count("rank", "of rank {}"),
    layer_bytes=f"{_FOOTPRINT}:dual_layer_bytes"))
register(DisplayEntry(
    "multilayer", "hwdisplay.displays.multilayer:MultilayerDisplay", f"{_OPTIONS}:MultilayerOptions",
    summary="tomographic, Eq. 6", title="display (multilayer, Eq. 6–7)",
    construct="hwdisplay.displays.multilayer:MultilayerDisplay.for_scene",
    files="hwdisplay.io.transparencies:write_transparencies", geometry=f"{_SCHEMA}:stack_geometry", rank=1,
    layer_names=f"{_SCHEMA}:numbered_layers", restore=f"{_EXPORT}:restore_multilayer",
    observer=f"{_OBSERVER}:stack_observer", shader="observer.frag", count=Count("layers", "of {} layers", layers=True),
    layer_bytes=f"{_FOOTPRINT}:multilayer_bytes"))
register(DisplayEntry(
    "pixel-sharing", "hwdisplay.displays.pixel_sharing:PixelSharingDisplay", f"{_OPTIONS}:PixelSharingOptions",
    summary="super-resolution projector, Eq. 13", title="display (optical pixel sharing, Eq. 13)",
    label="pixel sharing", construct=f"{_OPTIONS}:pixel_sharing_for_scene", geometry=f"{_SCHEMA}:sharing_geometry",
    rank=2, layer_names=f"{_SCHEMA}:front_back", restore=f"{_EXPORT}:restore_pixel_sharing",
    observer=f"{_OBSERVER}:sharing_observer", shader="sharing.frag", image_target=True,
    target_bytes=PIXEL_SHARING_BYTES))
register(DisplayEntry(
    "hdr", "hwdisplay.displays.hdr:HDRDisplay", summary="dual modulation, Eq. 11–12", kind="hdr",
    writer="hwdisplay.io.hdr_results:write_hdr_result", reader="hwdisplay.io.hdr_results:read_hdr_result"))
