"""The timing record of a presentation loop, in the manner of PsychoPy and Psychtoolbox.

Every flip (a swap that puts a new subframe on the panels) is timestamped; the record keeps the
intervals between flips, counts an interval over 1.2 refresh periods as a dropped frame, and summarises
the run (also as ``timing.json``). :class:`VblankClock` is the vertical-blank clock of the virtual panel:
GLFW's null platform swaps instantly, so the clock simulates the panels' refresh.
"""

from __future__ import annotations

import json
import math
import os
import tempfile
import time
from pathlib import Path

import numpy as np

from hwdisplay.errors import InputError

#: An interval longer than this many refresh periods is a dropped frame.
DROP_FACTOR = 1.2
#: An interval shorter than this many periods: the swap did not wait for a vblank (vsync not in effect,
#: e.g. forced off by the driver or a compositor, or a virtual X server), so subframes tear.
EARLY_FACTOR = 0.5


class TimingRecord:
    """Timestamps of flips at a nominal ``refresh_hz``.

    Parameters
    ----------
    refresh_hz
        The panels' refresh rate; the period is ``1 / refresh_hz``.
    """

    def __init__(self, refresh_hz: float) -> None:
        if not refresh_hz > 0:
            raise ValueError(f"refresh rate must be positive, got {refresh_hz}")
        self.refresh_hz = float(refresh_hz)
        self.timestamps: list[float] = []

    @property
    def period(self) -> float:
        """The nominal refresh period in seconds."""
        return 1.0 / self.refresh_hz

    def flip(self, timestamp: float) -> None:
        """Record a flip at ``timestamp`` (seconds, any monotonic origin)."""
        self.timestamps.append(float(timestamp))

    @property
    def intervals(self) -> np.ndarray:
        """Seconds between consecutive flips."""
        return np.diff(np.asarray(self.timestamps, dtype=np.float64))

    @property
    def dropped_at(self) -> np.ndarray:
        """Indices of the flips that came late: an interval over ``DROP_FACTOR`` periods before them."""
        return np.flatnonzero(self.intervals > DROP_FACTOR * self.period) + 1

    @property
    def early_at(self) -> np.ndarray:
        """Indices of flips that came too soon after the previous one (under ``EARLY_FACTOR`` periods)."""
        return np.flatnonzero(self.intervals < EARLY_FACTOR * self.period) + 1

    def summary(self) -> dict[str, float | int | list[int]]:
        """``frames, dropped, interval_mean_s, interval_std_s, refresh_hz`` (the ``timing.json`` record),
        plus ``dropped_at``, ``early`` (flips that did not wait for a vblank) and the run's ``duration_s``."""
        iv = self.intervals
        return {
            "frames": len(self.timestamps),
            "dropped": int(self.dropped_at.size),
            "early": int(self.early_at.size),
            "interval_mean_s": float(iv.mean()) if iv.size else 0.0,
            "interval_std_s": float(iv.std()) if iv.size else 0.0,
            "refresh_hz": self.refresh_hz,
            "dropped_at": [int(i) for i in self.dropped_at],
            "duration_s": float(self.timestamps[-1] - self.timestamps[0]) if self.timestamps else 0.0,
        }

    def text(self) -> str:
        """The summary as one line for the terminal."""
        s = self.summary()
        early = f", {s['early']} early (vsync not in effect?)" if s["early"] else ""
        return (f"{s['frames']} flips at {self.refresh_hz:g} Hz, {s['dropped']} dropped{early}, interval "
                f"{1e3 * s['interval_mean_s']:.3f} ± {1e3 * s['interval_std_s']:.3f} ms "
                f"(nominal {1e3 * self.period:.3f} ms)")

    @staticmethod
    def check_path(path: str | Path) -> None:
        """Raise ``InputError`` unless a timing record may be written to ``path`` (checked before playing):
        its folder exists and is writable, and it is new or an earlier (writable) timing record (JSON with
        ``interval_mean_s`` and ``timestamps_s``), never another file."""
        path = Path(path)
        if path.is_dir():
            raise InputError(f"--timing {path}: is a directory; give a file name such as {path / 'timing.json'}")
        parent = path.resolve().parent
        if not parent.is_dir():
            raise InputError(f"--timing {path}: parent directory {parent} does not exist")
        try:  # writable: found now, not after a whole session was played
            descriptor, probe = tempfile.mkstemp(prefix=".timing-check-", dir=parent)
            os.close(descriptor)
            os.unlink(probe)
        except OSError as error:
            raise InputError(f"--timing {path}: cannot write in {parent} ({error.strerror or error})") from None
        if path.exists() and not os.access(path, os.W_OK):
            raise InputError(f"--timing {path}: exists and is not writable")
        if path.exists():
            try:
                record = json.loads(path.read_text())
            except (OSError, UnicodeDecodeError, ValueError):
                record = None
            if not (isinstance(record, dict) and {"interval_mean_s", "timestamps_s"} <= record.keys()):
                raise InputError(f"--timing {path}: exists and is not a timing record; not overwritten")

    def write(self, path: str | Path) -> None:
        """Write the summary and every timestamp as JSON."""
        record = {**self.summary(), "timestamps_s": self.timestamps}
        Path(path).write_text(json.dumps(record, indent=1) + "\n")


class VblankClock:
    """A simulated vertical blank at ``refresh_hz`` for panels whose swaps do not wait (the virtual panel).

    A flip lands on the first vblank after the frame is ready and never earlier than one period after the
    previous flip, so work that overruns a period shows as a dropped frame, as on a real panel.

    Parameters
    ----------
    refresh_hz
        The simulated refresh rate.
    realtime
        ``True``: the clock is the wall clock and :meth:`wait_vblank` sleeps. ``False``: simulated time,
        which only :meth:`wait_vblank` and :meth:`stall` advance, so the record is exactly reproducible
        and a run goes as fast as the machine allows.
    """

    def __init__(self, refresh_hz: float, realtime: bool = True) -> None:
        self.period = 1.0 / float(refresh_hz)
        self.realtime = realtime
        self._simulated = 0.0
        self._last: float | None = None

    def now(self) -> float:
        """The current time in seconds."""
        return time.perf_counter() if self.realtime else self._simulated

    def stall(self, seconds: float) -> None:
        """Work that takes ``seconds`` (sleeps on the wall clock; advances simulated time)."""
        if self.realtime:
            time.sleep(seconds)
        else:
            self._simulated += seconds

    def wait_vblank(self) -> float:
        """Wait for the vblank the pending frame is shown at; return its time."""
        now = self.now()
        if self._last is None:
            target = now
        else:
            periods = max(1, math.ceil((now - self._last) / self.period - 1e-9))
            target = self._last + periods * self.period
        if self.realtime:
            delay = target - time.perf_counter()
            if delay > 0:
                time.sleep(delay)
        else:
            self._simulated = target
        self._last = target
        return target
