"""A one-line progress bar on the terminal for long runs."""

from __future__ import annotations

import sys
import time
from typing import TextIO


class Progress:
    """Redraws one status line on ``stream`` (standard error by default).

    On a terminal the line is redrawn in place; elsewhere (a log file, CI) each update is its own line.

    Parameters
    ----------
    total
        Number of steps expected (the iteration limit).
    label
        Text in front of the bar.
    enabled
        ``False`` draws nothing.
    """

    def __init__(self, total: int, label: str = "", enabled: bool = True, stream: TextIO | None = None) -> None:
        self.total = max(int(total), 1)
        self.label = label
        self.enabled = enabled
        self.stream = stream or sys.stderr
        self.start = time.perf_counter()
        self.live = enabled and self.stream.isatty()

    def update(self, step: int, status: str) -> None:
        """Show ``step`` of ``total`` with a status text."""
        if not self.enabled:
            return
        width = 24
        filled = int(width * min(step, self.total) / self.total)
        line = (f"{self.label} [{'#' * filled}{'.' * (width - filled)}] {step}/{self.total} {status} "
                f"{time.perf_counter() - self.start:7.1f} s")
        self.stream.write(("\r" + line + "\033[K") if self.live else line + "\n")
        self.stream.flush()

    def close(self) -> None:
        """End the line."""
        if self.live:
            self.stream.write("\n")
            self.stream.flush()
