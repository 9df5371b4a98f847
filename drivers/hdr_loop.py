"""HDR playback on the one output loop: an LCD image and a frame of LED levels per animation frame, changing together.

The HDR display (Sec. 5.4, Eq. 11) shows ``L_f = ξ_f ⊙ (H ξ_b,f)`` (plus the LCD's leakage): the LCD's
transmittance ``ξ_f`` in front of the LED backlight ``ξ_b,f`` blurred by the PSF ``H``. Both must change at
the same refresh, or a moving highlight shows the previous frame's backlight through the new LCD image.
:func:`play_hdr` runs :class:`~hwdisplay.drivers.loop.OutputLoop` (banks, keys, pause, flip, error mapping)
on the program :class:`HdrFrames` and, per animation frame,

1. the loop has the LCD image resident (uploaded one frame ahead into the other of two texture slots),
2. :class:`LedLatch`, a before-flip hook, submits the frame's LED levels to the driver with ``latch=False``
   *before* the flip (native: the device buffers them),
3. the loop flips the LCD, and right after the flip calls
   :meth:`~hwdisplay.drivers.backlight.driver.BacklightDriver.latch`, registered by :class:`LedLatch` with
   :meth:`~hwdisplay.drivers.loop.OutputLoop.call_on_flip` (native: LATCH shows the buffered frame now; the
   8-bit protocols have no latch and show a frame when it arrives).

Each frame is held for ``round(refresh_hz / frame_rate)`` refreshes (default: one frame per refresh); a still
played until quit is one frame held until quit (its LED levels sent once, the driver's keep-alive holding them).
The loop never blocks on the driver: ``submit`` and ``latch`` only hand work to its sender thread. On the
virtual panel (``wait_for_link``) it does wait, before each frame's LED levels, until the link has taken the
previous frame (at most :data:`~hwdisplay.drivers.backlight.driver.LINK_WAIT_S`; not while the link is lost): no real
refresh paces that loop, so a frame superseded there would be the loop outrunning the link, not a frame a
panel showed without its LEDs. On live panels a frame superseded before the link could carry it was really
shown without its LED levels.

Keys: Esc or Q quits, Space pauses on the current frame (LCD and LEDs stay as they are). The loop says so
through ``notify`` (:data:`KEY_HINT` at the start, a line for every pause and resume); the flips made while
paused are marked in the timing record, which leaves them out of its statistics. The output and the driver are
the caller's: :func:`play_hdr` closes neither (closing the driver blanks the LEDs).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np
from hwdisplay.drivers.backlight.driver import LINK_WAIT_S, BacklightDriver, DriverStats, power_cap
from hwdisplay.drivers.loop import OutputLoop, Refresh, check_frames
from hwdisplay.drivers.panels import PanelOutput
from hwdisplay.drivers.prototype import PanelSpec
from hwdisplay.drivers.timing import TimingRecord

from hwdisplay.errors import DeviceError, InputError

FULL_SCALE = 65535
MIN_FRAME_RATE = 1e-3  # frames per second: one frame held for about 17 minutes
#: The keys :func:`play_hdr` handles, as the one line shown when it starts.
KEY_HINT = "Esc/Q quit, Space pause/resume"


@dataclass
class HdrFlip(Refresh):
    """One presented refresh of the HDR loop: the :class:`~hwdisplay.drivers.loop.Refresh` (``first``: the
    flip whose LED levels were submitted and latched) and what it showed.

    Attributes
    ----------
    frame
        The animation frame shown (an index into ``lcd_frames``).
    levels
        The LED levels submitted for the frame at this flip (``first`` only), else ``None``.
    """

    frame: int
    levels: np.ndarray | None


@dataclass
class HdrPlayback:
    """What an HDR playback showed.

    Attributes
    ----------
    timing
        Every flip's timestamp (dropped flips: :meth:`~hwdisplay.drivers.timing.TimingRecord.summary`).
    hold
        Refreshes each animation frame was held for.
    frame_count
        The animation's frames F (1: a still, reported as held for a time rather than as frames shown).
    frame_index
        The animation frame of each shown frame, in order (``frame_index[i]``: the i-th frame shown).
    frame_times
        The timestamp of each shown frame's first flip (when its LEDs were latched).
    levels
        The LED levels submitted for each shown frame (float64 in [0, 1], as given).
    drive
        The 16-bit drive levels they become after the driver's power cap (``levels`` × 65535 rounded, then
        capped), one uint16 row per shown frame.
    driver_stats
        The backlight driver's counters at the end (``None`` for a virtual backlight).
    backend
        The output's GL backend where known (virtual panel), else ``""``.
    """

    timing: TimingRecord
    hold: int
    frame_count: int = 0
    frame_index: list[int] = field(default_factory=list)
    frame_times: list[float] = field(default_factory=list)
    levels: list[np.ndarray] = field(default_factory=list)
    drive: list[np.ndarray] = field(default_factory=list)
    driver_stats: DriverStats | None = None
    backend: str = ""

    @property
    def frames_shown(self) -> int:
        """Animation frames shown."""
        return len(self.frame_index)

    @property
    def flips(self) -> int:
        """Refreshes presented."""
        return len(self.timing.timestamps)

    @property
    def dropped(self) -> int:
        """Flips that came more than 1.2 refresh periods after the previous one."""
        return int(self.timing.dropped_at.size)

    def text(self) -> str:
        """One line: frames, flips, drops and the backlight's counters."""
        s = self.timing.summary()
        if self.frame_count == 1:  # a still is held, its frame count is only the refreshes it was shown for
            held = s["duration_s"] + self.timing.period
            shown = f"held a still for {held:.1f} s" if held >= 1 else f"held a still for {1e3 * held:.0f} ms"
        else:
            shown = f"{self.frames_shown} frame(s) ({self.hold} refresh(es) each)"
        line = f"{shown}, {s['frames']} flips at {self.timing.refresh_hz:g} Hz, {s['dropped']} dropped"
        d = self.driver_stats
        if d is None:
            return line + ", virtual backlight (no device)"
        line += (f", backlight: {d.sent} frame(s) sent, {d.shown} of {d.submitted} shown, {d.lost} lost on the link "
                 f"({d.dropped} given up after re-sends), {d.superseded} superseded (not sent: the link was slower), "
                 f"{d.capped} power-capped, {d.reconnects} reconnect(s)")
        if d.disconnects:
            line += f"; the backlight link was lost {d.disconnects} time(s), {d.offline_s:.1f} s without it"
        if not d.online:
            line += f", and was still lost at the end ({d.last_error})"
        return line


def frame_hold(refresh_hz: float, frame_rate: float | None) -> int:
    """Refreshes per animation frame: ``round(refresh_hz / frame_rate)``, at least 1 (``None``: 1).

    Raises
    ------
    InputError
        If ``frame_rate`` is not a finite number of at least :data:`MIN_FRAME_RATE`.
    """
    if frame_rate is None:
        return 1
    if (isinstance(frame_rate, bool) or not isinstance(frame_rate, (int, float))
            or not (np.isfinite(frame_rate) and frame_rate >= MIN_FRAME_RATE)):
        raise InputError(f"frame_rate must be a finite number of frames per second, at least {MIN_FRAME_RATE:g}, "
                         f"got {frame_rate!r}", field="frame_rate")
    return max(1, int(round(refresh_hz / float(frame_rate))))


def _lcd_levels(image: np.ndarray, shape: tuple[int, int], k: int) -> np.ndarray:
    """An LCD image (float transmittance in [0, 1], or uint16 levels) as the panel's 16-bit subframe."""
    a = np.asarray(image)
    if a.shape != (*shape, 3):
        raise InputError(f"LCD frame {k} is {a.shape[1] if a.ndim > 1 else '?'}x{a.shape[0]}"
                         f"{'x' + str(a.shape[2]) if a.ndim > 2 else ''}; the LCD panel is "
                         f"{shape[1]}x{shape[0]} RGB")
    if a.dtype == np.uint16:
        return a
    return np.rint(np.clip(a.astype(np.float32), 0.0, 1.0) * FULL_SCALE).astype(np.uint16)


class HdrFrames:
    """The HDR display's program for :class:`~hwdisplay.drivers.loop.OutputLoop`: position ``k`` is animation
    frame ``k mod F``, its LCD image on the LCD panel (any other panel held fully open), ``hold`` refreshes each
    (``None``: a still held until quit)."""

    rank = 1
    stepping = False
    key_hint = KEY_HINT

    def __init__(self, lcd_frames: Sequence[np.ndarray], lcd_panel: str, shape: tuple[int, int],
                 others: dict[str, np.ndarray], hold: int | None) -> None:
        self.lcd_frames, self.lcd_panel, self.shape, self.others = lcd_frames, lcd_panel, shape, others
        self.hold = hold

    def frame(self, k: int) -> int:
        """The animation frame at position ``k``."""
        return k % len(self.lcd_frames)

    def images(self, k: int) -> tuple[object, dict[str, np.ndarray]]:
        """The frame's index and its LCD levels (the other panels open)."""
        f = self.frame(k)
        return f, {self.lcd_panel: _lcd_levels(self.lcd_frames[f], self.shape, f), **self.others}

    def where(self, k: int) -> str:
        """``frame f``."""
        return f"frame {self.frame(k)}"


class LedLatch:
    """The backlight as hooks of the output loop: before the first flip of each frame its LED levels go to the
    driver with ``latch=False`` (buffered on the device), and :meth:`~hwdisplay.drivers.loop.OutputLoop.call_on_flip`
    latches them right after that flip (native LATCH), so LCD and LEDs change at the same refresh.

    Parameters
    ----------
    loop
        The loop whose flips it latches at.
    driver
        The backlight driver (opened and closed by the caller).
    levels
        ``(F, K)`` LED levels in [0, 1].
    wait_for_link
        Wait (at most :data:`~hwdisplay.drivers.backlight.driver.LINK_WAIT_S`, not while the link is lost) for
        the link to take the previous frame before submitting the next (the virtual panel's loop).
    """

    def __init__(self, loop: OutputLoop, driver: BacklightDriver, levels: np.ndarray, wait_for_link: bool) -> None:
        self.loop, self.driver, self.levels, self.wait_for_link = loop, driver, levels, wait_for_link

    def __call__(self, k: int, first: bool) -> None:
        """The before-flip hook: submit frame ``k mod F``'s levels on its first flip."""
        if not first:
            return
        try:
            if self.wait_for_link and k > 0 and self.driver.stats.online:
                self.driver.flush(LINK_WAIT_S)  # the previous frame on the link: this one does not supersede it
            self.driver.submit(self.levels[k % len(self.levels)], latch=False)  # buffered until the LATCH
        except OSError as error:
            raise DeviceError(f"HDR playback failed: {error}") from error
        self.loop.call_on_flip(self.driver.latch)


def _check_hdr(output: PanelOutput, count: int, levels: np.ndarray, driver: BacklightDriver | None,
               lcd_panel: str, frames: int | None) -> PanelSpec:
    """Raise ``InputError`` unless the frames fit the LCD panel and the LED count; return the LCD panel."""
    renderers = output.renderers()
    if lcd_panel not in renderers:
        raise InputError(f"no panel {lcd_panel!r} to show the LCD frames on (panels: {', '.join(renderers)})")
    if count < 1:
        raise InputError("an HDR playback needs at least one frame")
    led_count = driver.led_count if driver is not None else (levels.shape[1] if levels.ndim == 2 else 0)
    if levels.shape != (count, led_count):
        raise InputError(f"LED levels of shape {levels.shape}: expected ({count}, {led_count}), one row of "
                         f"{led_count} LEDs per LCD frame")
    if not np.all(np.isfinite(levels)):
        raise InputError("LED levels hold NaN or infinite values")
    check_frames(frames)
    return renderers[lcd_panel].spec


def _recorder(report: HdrPlayback, program: HdrFrames, levels: np.ndarray,
              caps: tuple[float, float]) -> Callable[[Refresh], None]:
    """The on-flip hook that writes each shown frame (its first flip) into ``report``."""
    def record(refresh: Refresh) -> None:
        if refresh.first:
            f = program.frame(refresh.position)
            report.frame_index.append(f)
            report.frame_times.append(refresh.timestamp)
            report.levels.append(levels[f].copy())
            report.drive.append(power_cap(levels[f], levels.shape[1], *caps))
    return record


def play_hdr(output: PanelOutput, lcd_frames: Sequence[np.ndarray], leds: np.ndarray,
             driver: BacklightDriver | None, lcd_panel: str = "lcd", frames: int | None = None, loop: bool = False,
             frame_rate: float | None = None, on_flip: Callable[[HdrFlip], None] | None = None,
             notify: Callable[[str], None] | None = None, wait_for_link: bool = False) -> HdrPlayback:
    """Show an HDR animation on :class:`~hwdisplay.drivers.loop.OutputLoop`: ``lcd_frames`` on the LCD panel
    and ``leds`` on the backlight (:class:`LedLatch`), frame by frame.

    Parameters
    ----------
    output
        The panels (live or virtual), already open, with at least two slots; left open (the caller closes it).
    lcd_frames
        Per animation frame, the LCD transmittance ``ξ_f`` (Sec. 5.4, Eq. 11): ``(H, W, 3)`` float in [0, 1]
        (or uint16 levels, 0 … 65535), H × W the LCD panel's resolution.
    leds
        ``(F, K)`` LED levels in [0, 1], one row per frame, LEDs row-major from the top-left.
    driver
        The backlight driver (its LED count must be K), or ``None`` for a virtual backlight: the levels are
        only recorded. Flushed at the end, left open: the caller closes it (which blanks the LEDs), also after
        an error, and may then set the report's ``driver_stats``.
    lcd_panel
        The panel that is the LCD; any other panel of the prototype is held fully open.
    frames
        Animation frames to show (wrapping over ``F``); ``None``: all once, or until quit with ``loop``.
    loop
        Repeat the animation until Esc/Q (when ``frames`` is ``None``).
    frame_rate
        Animation frames per second; each frame is held ``round(refresh_hz / frame_rate)`` refreshes.
        ``None``: one frame per refresh.
    on_flip
        Called after every flip (tests, recording).
    notify
        Called with one line for the operator: :data:`KEY_HINT` before the first flip, then a line for every
        pause and resume (the live command prints them).
    wait_for_link
        Wait for the driver to take each frame before submitting the next (see the module docstring): the
        virtual panel's, whose refreshes are not a real panel's.

    Returns
    -------
    HdrPlayback
        Frames shown, flip times and the submitted LED levels (``driver_stats`` is the caller's to fill in
        once it closed the driver).

    Raises
    ------
    InputError
        If the frames do not fit the LCD panel or the LED count.
    DeviceError
        If the GL output or the backlight fails. A Ctrl-C propagates (the caller's ``with`` blanks the LEDs).
    """
    count = len(lcd_frames)
    levels = np.asarray(leds, dtype=np.float64)
    spec = _check_hdr(output, count, levels, driver, lcd_panel, frames)
    hold = frame_hold(output.refresh_hz, frame_rate)
    total = frames if frames is not None else (None if loop else count)
    others = {s.name: np.full((s.height, s.width, 3), FULL_SCALE, np.uint16)
              for s in output.prototype.panels if s.name != lcd_panel}
    # a still played until quit is one frame held (its LEDs sent once, the driver's keep-alive holding them)
    program = HdrFrames(lcd_frames, lcd_panel, (spec.height, spec.width), others,
                        None if total is None and count == 1 else hold)
    runner = OutputLoop(output, program, notify, interrupt_quits=False)
    report = HdrPlayback(runner.record, hold, count)
    backend = getattr(output, "backend", "")
    report.backend = backend if isinstance(backend, str) else ""
    caps = (driver.max_total, driver.max_per_led) if driver is not None else (1.0, 1.0)
    if driver is not None:
        runner.before_flip(LedLatch(runner, driver, levels, wait_for_link))
    runner.on_flip(_recorder(report, program, levels, caps))
    if on_flip is not None:
        def flip(r: Refresh) -> HdrFlip:
            f = program.frame(r.position)
            return HdrFlip(**vars(r), frame=f, levels=levels[f].copy() if r.first else None)

        runner.on_flip(lambda r: on_flip(flip(r)))
    runner.run(total)
    if driver is not None:
        driver.flush(1.0)  # the last frame on the link before the caller closes (blanks) it
    return report
