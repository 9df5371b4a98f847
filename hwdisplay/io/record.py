"""``result.json``, the record every result directory carries: written and read here, for every kind of result.

One writer (:func:`write_record`) and one reader (:func:`read_record`) serve every kind of result
(:data:`KINDS`): a still light field (``synth``, ``dryrun``, one frame of an animation), an animation
(``animate``: one light-field result per ``frames/NNN/``) and an HDR result (``hdr synth``, a still or an
animation). A later kind is one :class:`ResultKind` more (:func:`register_kind`): its name, the schema check of
its record (:mod:`hwdisplay.io.schema`), and its directory's writer and reader.

Every record begins with the same header::

    format_version     the layout of the record, an integer: FORMAT_VERSION when written by this hwdisplay
    kind               which kind of result it is: one of KINDS ("light-field", "animation", "hdr")
    hwdisplay_version  the version of the hwdisplay that wrote it (hwdisplay.__version__)
    command_line       the command line that made it, a list of strings ("hwdisplay", "synth", ...); null when
                       the library was called without one (the Python API writes none unless given one)

then the kind's own fields (:mod:`hwdisplay.io.schema` lists what each kind's reader checks).

Format versions (:data:`FORMAT_VERSION`):

0
    The records written before ``format_version`` existed (hwdisplay 0.1.0 up to this field): no header at
    all. They still read: an HDR one is told by its ``display: "hdr"``, an animation by its ``frames/`` folder,
    any other is a light field.
1
    The header above. The kind is the record's ``kind``.

A record of a newer ``format_version`` than this hwdisplay knows is refused in one line naming the field and
both versions, before any other field is looked at: a newer layout may mean anything by them.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from importlib import import_module
from pathlib import Path
from typing import Any

from hwdisplay import __version__, registry
from hwdisplay.errors import InputError
from hwdisplay.io.schema import check_animation_record, check_hdr_record, check_light_field_record

#: The layout of ``result.json`` this hwdisplay writes, and the newest it reads (see the module docstring).
FORMAT_VERSION = 1
#: What each format version is, in a few words (the module docstring says more).
FORMAT_VERSIONS = {0: "no header (the records written before format_version)",
                   1: "format_version, kind, hwdisplay_version, command_line"}
#: The record's file in a result directory.
RECORD = "result.json"


@dataclass(frozen=True)
class ResultKind:
    """One kind of result directory: what its record is checked by, and what writes and reads it.

    Attributes
    ----------
    name
        The record's ``kind``.
    check
        The schema check of its record, ``check(record, path)`` (:mod:`hwdisplay.io.schema`); raises
        ``InputError`` naming the field.
    writer, reader
        ``"module:function"`` of the function that writes such a directory (its record through
        :func:`write_record`) and of the one that reads it back (its record through :func:`read_record`),
        imported on first use: the registry of displays names them without importing every writer.
    """

    name: str
    check: Callable[[dict, Path], Any]
    writer: str
    reader: str

    def write(self, *args: Any, **kwargs: Any) -> Any:
        """Call the kind's writer."""
        return _function(self.writer)(*args, **kwargs)

    def read(self, result_dir: str | Path, **kwargs: Any) -> Any:
        """Call the kind's reader on ``result_dir``."""
        return _function(self.reader)(result_dir, **kwargs)


def _function(name: str) -> Callable[..., Any]:
    module, _, function = name.partition(":")
    return getattr(import_module(module), function)


#: The kinds of result, by name.
KINDS: dict[str, ResultKind] = {}


def register_kind(kind: ResultKind) -> ResultKind:
    """Add ``kind`` to :data:`KINDS` (a later kind of result); return it.

    Raises
    ------
    ValueError
        If another kind of that name is registered already.
    """
    if KINDS.get(kind.name, kind) != kind:
        raise ValueError(f"a result kind {kind.name!r} is registered already")
    KINDS[kind.name] = kind
    return kind


for _kind in (ResultKind("light-field", check_light_field_record, "hwdisplay.io.results:write_result",
                         "hwdisplay.drivers.sequence:read_result_layers"),
              ResultKind("animation", check_animation_record, "hwdisplay.io.results:write_animation",
                         "hwdisplay.drivers.sequence:read_result_layers"),
              ResultKind("hdr", check_hdr_record, "hwdisplay.io.hdr_results:write_hdr_result",
                         "hwdisplay.io.hdr_results:read_hdr_result")):
    register_kind(_kind)


def result_kind(name: str) -> ResultKind:
    """The kind of result called ``name``.

    Raises
    ------
    InputError
        If there is none of that name.
    """
    if name not in KINDS:
        raise InputError(f"kind must be one of {', '.join(KINDS)}, got {name!r}")
    return KINDS[name]


def record_header(kind: str, command_line: Sequence[str] | None = None) -> dict[str, Any]:
    """The header of a record of ``kind`` written now (see the module docstring)."""
    result_kind(kind)
    return {"format_version": FORMAT_VERSION, "kind": kind, "hwdisplay_version": __version__,
            "command_line": None if command_line is None else [str(arg) for arg in command_line]}


def write_record(directory: str | Path, kind: str, fields: dict[str, Any],
                 command_line: Sequence[str] | None = None) -> dict[str, Any]:
    """Write ``directory/result.json``: the header of ``kind`` (with ``command_line``), then ``fields``
    (JSON-ready: finite floats, Python numbers); return the record written.

    Raises
    ------
    InputError
        If ``kind`` is not one of :data:`KINDS`.
    """
    header = record_header(kind, command_line)
    record = {**header, **{k: v for k, v in fields.items() if k not in header}}
    (Path(directory) / RECORD).write_text(json.dumps(record, indent=2) + "\n")
    return record


def read_record(result_dir: str | Path) -> dict[str, Any]:
    """The record ``result_dir/result.json`` as a dict, its format version and header checked (the kind's own
    fields are checked by its reader, :attr:`ResultKind.check`).

    Raises
    ------
    InputError
        If the directory or its ``result.json`` is missing, is not JSON (also nested too deeply to parse), is not
        a JSON object, is of a newer ``format_version`` than :data:`FORMAT_VERSION` (both named), or its header
        is malformed (the field named).
    """
    result_dir = Path(result_dir)
    path = result_dir / RECORD
    if not result_dir.is_dir():
        raise InputError(f"{result_dir}: result directory not found")
    if not path.is_file():
        raise InputError(f"{result_dir}: not a result directory (no {RECORD})")
    try:
        record = json.loads(path.read_bytes())
    except (ValueError, UnicodeDecodeError) as error:
        raise InputError(f"{path}: not valid JSON ({error})") from None
    except RecursionError:
        raise InputError(f"{path}: not a result record (JSON nested too deeply to parse)") from None
    if not isinstance(record, dict):
        raise InputError(f"{path}: not a result record (a JSON {type(record).__name__}, not an object)")
    if format_version(record, path) >= 1:
        check_header(record, path)
    return record


def check_header(record: dict[str, Any], path: Path) -> None:
    """Check the header of a record of format version 1 or later: ``kind`` one of :data:`KINDS`,
    ``hwdisplay_version`` a string, ``command_line`` a list of strings or null.

    Raises
    ------
    InputError
        Naming ``path``, the field and its value.
    """
    line = record.get("command_line")
    for name, good, expected in (
            ("kind", record.get("kind") in KINDS, f"one of {', '.join(KINDS)}"),
            ("hwdisplay_version", isinstance(record.get("hwdisplay_version"), str), "a string"),
            ("command_line", line is None or (isinstance(line, list) and all(isinstance(a, str) for a in line)),
             "a list of strings or null")):
        if not good:
            raise InputError(f"{path}: {name} must be {expected}, got {json.dumps(record.get(name))[:80]}")


def format_version(record: dict[str, Any], path: Path) -> int:
    """The ``format_version`` of a record read from ``path`` (0 where it has none: see the module docstring).

    Raises
    ------
    InputError
        If it is not an integer >= 0, or is newer than :data:`FORMAT_VERSION` (naming both versions).
    """
    version = record.get("format_version", 0)
    if isinstance(version, bool) or not isinstance(version, int) or version < 0:
        raise InputError(f"{path}: format_version must be an integer >= 0, got {json.dumps(version)[:80]}")
    if version > FORMAT_VERSION:
        writer = record.get("hwdisplay_version")
        by = f" (written by hwdisplay {writer[:40]})" if isinstance(writer, str) else ""
        raise InputError(f"{path}: format_version is {version}{by}, but this hwdisplay {__version__} reads "
                         f"format_version up to {FORMAT_VERSION}: upgrade hwdisplay to read it")
    return version


def record_kind(record: dict[str, Any], result_dir: str | Path) -> str:
    """The kind of the record read from ``result_dir`` (:func:`read_record`): its ``kind``, or for a record
    without a header (format version 0) the kind its ``display`` and its directory tell."""
    if format_version(record, Path(result_dir) / RECORD) >= 1:
        return record["kind"]
    if record.get("display") in registry.names("hdr"):  # an HDR display's result
        return "hdr"
    return "animation" if (Path(result_dir) / "frames").is_dir() else "light-field"


def check_kind(record: dict[str, Any], path: Path, kind: str) -> None:
    """Raise unless the record read from ``path`` (its kind's own fields checked) is of ``kind``: a record of
    format version 1 or later says so in its ``kind`` (one of version 0 is what its reader takes it for).

    Raises
    ------
    InputError
        Naming ``path``, its ``kind`` and the kind its fields are.
    """
    if format_version(record, path) >= 1 and record["kind"] != kind:
        raise InputError(f"{path}: kind is {record['kind']!r}, but its fields are a {kind} result's (the record "
                         "was changed?)")


def open_result(result_dir: str | Path, **kwargs: Any) -> Any:
    """Read the result directory ``result_dir`` with its kind's reader (:attr:`ResultKind.reader`).

    Raises
    ------
    InputError
        As :func:`read_record` and the kind's reader.
    """
    record = read_record(result_dir)
    return result_kind(record_kind(record, result_dir)).read(result_dir, **kwargs)
