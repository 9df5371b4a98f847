"""TOML configuration files (prototype descriptions, calibration profiles)."""

from __future__ import annotations

import tomllib
from pathlib import Path
from typing import Any

from hwdisplay.errors import InputError


def read_toml(path: Path, missing: str) -> dict[str, Any]:
    """The contents of the TOML file ``path``; ``InputError`` with ``missing`` if it is absent, or naming the
    parse error."""
    if not path.is_file():
        raise InputError(missing)
    try:
        with path.open("rb") as f:
            return tomllib.load(f)
    except tomllib.TOMLDecodeError as error:
        raise InputError(f"{path}: not valid TOML ({error})") from None
    except UnicodeDecodeError as error:
        raise InputError(f"{path}: not a UTF-8 text file, so not TOML ({error.reason} at byte {error.start})") from None
