"""The memory budget: the most bytes one allocation that follows a size read from input may take.

Sizes come from input everywhere: an image header, a built-in scene's query, a light field's grid, a panel's
resolution. Before anything of such a size is allocated, :func:`check_allocation` compares the bytes it implies
with the budget, so a size that would exhaust memory is one line naming the input instead of a ``MemoryError``
after a minute (or the machine swapping).

The budget is, in order: what :func:`set_budget` was given (the command line's ``--max-memory SIZE``), the
environment variable ``HWDISPLAY_MAX_MEMORY``, or half of the memory the process may have: the machine's physical
memory or its address-space limit (``RLIMIT_AS``, ``ulimit -v``), whichever is less.
"""

from __future__ import annotations

import os
import re
import resource

from hwdisplay.errors import InputError

#: The environment variable that sets the budget where ``--max-memory`` is not given.
ENV_VAR = "HWDISPLAY_MAX_MEMORY"

_UNITS = {"": 1, "K": 1 << 10, "M": 1 << 20, "G": 1 << 30, "T": 1 << 40}
_SIZE = re.compile(r"\s*(\d+(?:\.\d*)?|\.\d+)\s*([KMGT]?)(?:I?B)?\s*", re.IGNORECASE)

_budget: int | None = None


def parse_size(text: str) -> int:
    """Bytes from a size such as ``4G``, ``512M``, ``1.5GiB`` or ``1000000`` (binary units: K = 1024).

    Raises
    ------
    ValueError
        If ``text`` is not a size of at least one byte.
    """
    match = _SIZE.fullmatch(text)
    if match is None:
        raise ValueError(f"expected a size such as 4G, 512M or 1000000 (bytes), got {text!r}")
    nbytes = int(float(match[1]) * _UNITS[match[2].upper()])
    if nbytes < 1:
        raise ValueError(f"a memory budget must be at least 1 byte, got {text!r}")
    return nbytes


def format_size(nbytes: float) -> str:
    """``nbytes`` for a message: ``112.0 GiB``, ``512.0 MiB``, ``800 B``."""
    for unit, factor in (("TiB", 1 << 40), ("GiB", 1 << 30), ("MiB", 1 << 20), ("KiB", 1 << 10)):
        if nbytes >= factor:
            return f"{nbytes / factor:.1f} {unit}"
    return f"{int(nbytes)} B"


def default_budget() -> int:
    """Half of the physical memory (``os.sysconf``) or of the address-space limit (``RLIMIT_AS``), whichever is
    less; 4 GiB where neither can be read."""
    sizes = []
    try:
        sizes.append(os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES"))
    except (ValueError, OSError, AttributeError):
        pass
    limit = resource.getrlimit(resource.RLIMIT_AS)[0]
    if limit != resource.RLIM_INFINITY:
        sizes.append(limit)
    return min(sizes) // 2 if sizes else 4 << 30


def set_budget(nbytes: int | None) -> None:
    """Set the budget for this process (``None``: back to the environment variable or the default)."""
    global _budget
    _budget = nbytes


def budget() -> int:
    """The budget in bytes (see the module docstring).

    Raises
    ------
    InputError
        If ``HWDISPLAY_MAX_MEMORY`` is set and is not a size.
    """
    if _budget is not None:
        return _budget
    text = os.environ.get(ENV_VAR)
    if text is None:
        return default_budget()
    try:
        return parse_size(text)
    except ValueError as error:
        raise InputError(f"{ENV_VAR}={text}: {error}") from None


def check_allocation(what: str, nbytes: float, field: str | tuple[str, ...] | None = None) -> None:
    """Raise ``InputError`` if ``nbytes`` exceed the budget, naming ``what`` (the input and the size it gives,
    e.g. ``"x.png: 20000 x 20000 pixels"``; ``field``, the fields it names), the bytes it implies and the budget
    (and the field ``max_memory`` that sets it).

    Call it before allocating anything whose size follows from input; ``nbytes`` is the peak the work of that
    size holds at once (Python ints: no overflow however large the size).
    """
    limit = budget()
    if nbytes > limit:
        named = (field,) if isinstance(field, str) else tuple(field or ())
        raise InputError(f"{what} needs {format_size(nbytes)} of memory, more than the budget of "
                         f"{format_size(limit)} (max_memory SIZE or {ENV_VAR} to change it)",
                         field=(*named, "max_memory"))
