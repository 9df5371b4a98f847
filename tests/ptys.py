"""Test helper: what a program wrote to a pseudo-terminal, read from its master side."""

from __future__ import annotations

import os


def drain(master: int) -> bytes:
    """Everything readable now on the non-blocking pty ``master`` fd (until it would block or closes)."""
    got = bytearray()
    while True:
        try:
            chunk = os.read(master, 4096)
        except BlockingIOError:
            break
        if not chunk:
            break
        got += chunk
    return bytes(got)
