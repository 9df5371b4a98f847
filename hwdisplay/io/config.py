"""Configuration files: TOML (prototype descriptions, calibration profiles) and the CSV tables they name."""

from __future__ import annotations

import tomllib
import warnings
from pathlib import Path
from typing import Any

import numpy as np

from hwdisplay.errors import InputError


def read_toml(path: Path, missing: str, field: str | None = None) -> dict[str, Any]:
    """The contents of the TOML file ``path``; ``InputError`` with ``missing`` (naming ``field``, where given) if
    it is absent, or naming the parse error."""
    if not path.is_file():
        raise InputError(missing, field=field)
    try:
        with path.open("rb") as f:
            return tomllib.load(f)
    except tomllib.TOMLDecodeError as error:
        raise InputError(f"{path}: not valid TOML ({error})") from None
    except RecursionError:  # arrays or inline tables nested thousands deep: the parser recurses per level
        raise InputError(f"{path}: arrays or tables nested too deeply to parse (a prototype or profile "
                         "needs a few levels)") from None
    except UnicodeDecodeError as error:
        raise InputError(f"{path}: not a UTF-8 text file, so not TOML ({error.reason} at byte {error.start})") from None


def read_csv(path: Path, what: str) -> np.ndarray:
    """A CSV table of numbers, at least 2-D (one row per line); ``InputError`` naming ``what`` (the file's
    role, e.g. ``"LUT"``) where it is missing or not numbers. An empty file is a table with no rows."""
    if not path.is_file():
        raise InputError(f"{what} {path}: file not found")
    try:
        with warnings.catch_warnings():  # an empty file is reported by the caller's shape check, not a warning
            warnings.simplefilter("ignore", UserWarning)
            return np.loadtxt(path, delimiter=",", ndmin=2, dtype=np.float64)
    except (ValueError, UnicodeDecodeError) as error:
        raise InputError(f"{what} {path}: not a CSV of numbers ({error})") from None
