"""Numbered frames on disk: files or folders whose names end in their frame number, in order (by number, not
as strings: ``frame_2`` before ``frame_10``)."""

from __future__ import annotations

import re
from collections.abc import Callable, Iterable
from pathlib import Path

from hwdisplay.errors import InputError


def natural_key(name: str) -> tuple[tuple[int, int | str], ...]:
    """A sort key of ``name`` that orders its runs of digits by number: ``frame_2`` before ``frame_10``."""
    return tuple((0, int(part)) if part.isdigit() else (1, part) for part in re.split(r"(\d+)", name) if part)


def numbered(entries: Iterable[Path], key: Callable[[Path], str], where: str, what: str,
             field: str | None = None) -> list[Path]:
    """``entries`` ordered by the number that ends ``key(entry)`` (``frame_000``, ``shot7``, …); entries
    whose key ends in no number are skipped.

    Parameters
    ----------
    entries
        Candidate files or folders.
    key
        The part of an entry's name that ends in its number (a file's stem, a folder's name).
    where
        What the error messages name first (the folder, or the field that gave it: ``scene PATH``).
    what
        What was looked for, for the message when nothing is numbered (``"numbered EXR frames (…)"``).
    field
        The field that ``where`` names first (``"scene"`` for ``scene PATH``), for the errors' ``field``.

    Raises
    ------
    InputError
        If no entry is numbered, two share a number, or the numbering has a gap.
    """
    found: dict[int, Path] = {}
    for entry in entries:
        match = re.search(r"(\d+)$", key(entry))
        if match:
            number = int(match.group(1))
            if number in found:
                raise InputError(f"{where}: two frames numbered {number}: {found[number].name}, {entry.name}",
                                 field=field)
            found[number] = entry
    if not found:
        raise InputError(f"{where}: no {what}", field=field)
    order = sorted(found)
    gaps = [a for a, b in zip(order, order[1:], strict=False) if b != a + 1]  # not a range: a stray 20240612
    if gaps:
        raise InputError(f"{where}: frame numbering has a gap: no frame {gaps[0] + 1} between "
                         f"{found[order[0]].name} and {found[order[-1]].name}", field=field)
    return [found[n] for n in order]
