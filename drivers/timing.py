"""The timing record of a presentation loop, in the manner of PsychoPy and Psychtoolbox.

Every flip (a swap that puts a new subframe on the panels) is timestamped; the record keeps the
intervals between flips, counts an interval over 1.2 refresh periods as a dropped frame, and summarises
the run (also as ``timing.json``). Drops are counted twice: against the nominal period (``1 / refresh_hz``
of the prototype) and, as PsychoPy does (``Window.refreshThreshold`` is 1.2 × the period that
``Window.getActualFrameRate`` measured), against the measured one, here the median interval of the run.
Flips made while the loop was paused (the key Space) are kept but left out of every statistic: the pause
is the operator's, not the display's. :class:`VblankClock` is the vertical-blank clock of the virtual
panel: GLFW's null platform swaps instantly, so the clock simulates the panels' refresh.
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

    Attributes
    ----------
    timestamps
        Every flip's time (seconds).
    paused
        Per flip, whether the loop was paused at it; an interval that begins or ends at a paused flip is
        left out of :attr:`intervals` and of every count.
    """

    def __init__(self, refresh_hz: float) -> None:
        if not refresh_hz > 0:
            raise ValueError(f"refresh rate must be positive, got {refresh_hz}")
        self.refresh_hz = float(refresh_hz)
        self.timestamps: list[float] = []
        self.paused: list[bool] = []

    @property
    def period(self) -> float:
        """The nominal refresh period in seconds."""
        return 1.0 / self.refresh_hz

    def flip(self, timestamp: float, paused: bool = False) -> None:
        """Record a flip at ``timestamp`` (seconds, any monotonic origin); ``paused``: the loop was paused."""
        self.timestamps.append(float(timestamp))
        self.paused.append(bool(paused))

    def _counted(self) -> tuple[np.ndarray, np.ndarray]:
        """Every interval between consecutive flips, and whether it counts (neither end paused)."""
        gaps = np.diff(np.asarray(self.timestamps, dtype=np.float64))
        paused = np.asarray(self.paused, dtype=bool)
        return gaps, ~(paused[:-1] | paused[1:])

    @property
    def intervals(self) -> np.ndarray:
        """Seconds between consecutive flips, those that begin or end at a paused flip left out."""
        gaps, counted = self._counted()
        return gaps[counted]

    def _after(self, late: np.ndarray) -> np.ndarray:
        """Indices of the flips after the counted intervals where ``late`` (over all intervals) holds."""
        _, counted = self._counted()
        return np.flatnonzero(late & counted) + 1

    @property
    def measured_period(self) -> float | None:
        """The refresh period the run measured: the median counted interval (``None`` without one)."""
        iv = self.intervals
        return float(np.median(iv)) if iv.size else None

    @property
    def dropped_at(self) -> np.ndarray:
        """Indices of the flips that came late: an interval over ``DROP_FACTOR`` nominal periods before them."""
        return self._after(self._counted()[0] > DROP_FACTOR * self.period)

    @property
    def dropped_measured_at(self) -> np.ndarray:
        """As :attr:`dropped_at`, against ``DROP_FACTOR`` measured periods (PsychoPy's threshold)."""
        measured = self.measured_period
        if measured is None:
            return np.zeros(0, dtype=np.int64)
        return self._after(self._counted()[0] > DROP_FACTOR * measured)

    @property
    def early_at(self) -> np.ndarray:
        """Indices of flips that came too soon after the previous one (under ``EARLY_FACTOR`` periods)."""
        return self._after(self._counted()[0] < EARLY_FACTOR * self.period)

    def summary(self) -> dict[str, float | int | list[int] | None]:
        """``frames, dropped, interval_mean_s, interval_std_s, refresh_hz`` (the ``timing.json`` record),
        plus ``dropped_at``, ``early`` (flips that did not wait for a vblank), the run's ``duration_s``, both
        drop thresholds and counts (``drop_threshold_s``/``dropped`` against the nominal period,
        ``measured_drop_threshold_s``/``dropped_measured`` against ``measured_period_s``, ``None`` when no
        interval counted), and the ``paused_flips`` and ``paused_s`` (time between them) left out."""
        iv = self.intervals
        gaps, counted = self._counted()
        measured = self.measured_period
        return {
            "frames": len(self.timestamps),
            "dropped": int(self.dropped_at.size),
            "early": int(self.early_at.size),
            "interval_mean_s": float(iv.mean()) if iv.size else 0.0,
            "interval_std_s": float(iv.std()) if iv.size else 0.0,
            "refresh_hz": self.refresh_hz,
            "dropped_at": [int(i) for i in self.dropped_at],
            "duration_s": float(self.timestamps[-1] - self.timestamps[0]) if self.timestamps else 0.0,
            "period_s": self.period,
            "drop_threshold_s": DROP_FACTOR * self.period,
            "measured_period_s": measured,
            "measured_refresh_hz": None if not measured else 1.0 / measured,
            "measured_drop_threshold_s": None if measured is None else DROP_FACTOR * measured,
            "dropped_measured": int(self.dropped_measured_at.size),
            "paused_flips": int(sum(self.paused)),
            "paused_s": float(gaps[~counted].sum()),
        }

    def text(self) -> str:
        """The summary as one line for the terminal."""
        s = self.summary()
        early = f", {s['early']} early (vsync not in effect?)" if s["early"] else ""
        measured = "" if s["measured_period_s"] is None else (
            f", measured {1e3 * s['measured_period_s']:.3f} ms: {s['dropped_measured']} dropped against it")
        paused = (f"; {s['paused_flips']} flips in {s['paused_s']:.1f} s paused, not counted"
                  if s["paused_flips"] else "")
        return (f"{s['frames']} flips at {self.refresh_hz:g} Hz, {s['dropped']} dropped{early}, interval "
                f"{1e3 * s['interval_mean_s']:.3f} ± {1e3 * s['interval_std_s']:.3f} ms "
                f"(nominal {1e3 * self.period:.3f} ms{measured}){paused}")

    @staticmethod
    def check_path(path: str | Path) -> None:
        """Raise ``InputError`` unless a timing record may be written to ``path`` (checked before playing):
        its folder exists and is writable, and it is new or an earlier (writable) timing record (JSON with
        ``interval_mean_s`` and ``timestamps_s``), never another file."""
        path = Path(path)
        if path.is_dir():
            raise InputError(f"timing {path}: is a directory; give a file name such as {path / 'timing.json'}",
                             field="timing")
        parent = path.resolve().parent
        if not parent.is_dir():
            raise InputError(f"timing {path}: parent directory {parent} does not exist", field="timing")
        try:  # writable: found now, not after a whole session was played
            descriptor, probe = tempfile.mkstemp(prefix=".timing-check-", dir=parent)
            os.close(descriptor)
            os.unlink(probe)
        except OSError as error:
            raise InputError(f"timing {path}: cannot write in {parent} ({error.strerror or error})",
                             field="timing") from None
        if path.exists() and not os.access(path, os.W_OK):
            raise InputError(f"timing {path}: exists and is not writable", field="timing")
        if path.exists():
            try:
                record = json.loads(path.read_text())
            except (OSError, UnicodeDecodeError, ValueError):
                record = None
            if not (isinstance(record, dict) and {"interval_mean_s", "timestamps_s"} <= record.keys()):
                raise InputError(f"timing {path}: exists and is not a timing record; not overwritten", field="timing")

    def write(self, path: str | Path) -> None:
        """Write the summary, every timestamp and the paused flips' indices as JSON."""
        record = {**self.summary(), "timestamps_s": self.timestamps,
                  "paused_at": [i for i, paused in enumerate(self.paused) if paused]}
        Path(path).write_text(json.dumps(record, indent=1) + "\n")


#: The virtual panel's clocks: ``realtime`` follows the wall clock, ``simulated`` runs as fast as the machine goes
#: (:class:`VblankClock`'s ``realtime``).
CLOCKS = ("realtime", "simulated")


def check_clock(clock: str) -> None:
    """Refuse a virtual clock that is not one of :data:`CLOCKS`, naming the field ``clock``."""
    if clock not in CLOCKS:
        raise InputError(f"clock must be one of {', '.join(CLOCKS)}, got {clock!r}", field="clock")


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
