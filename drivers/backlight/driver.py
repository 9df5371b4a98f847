"""The host side of the LED backlight: a sender thread between the output loop and a transport.

The output loop calls :meth:`BacklightDriver.submit` once per frame and :meth:`BacklightDriver.latch` at the
LCD's flip; neither blocks. ``submit`` caps the frame's power and leaves it in a one-slot mailbox (a newer
frame replaces one not yet sent: only the newest matters); the sender thread encodes it with the
:class:`~hwdisplay.drivers.backlight.protocol.Protocol`, writes it and, for the native protocol, follows
``PROTOCOL.md``'s host behaviour:

- HELLO before playback and after every re-open (a new session: the device forgets its last seq, so the
  host's seqs, which run on, are accepted whatever they are); a device whose LED count or protocol version
  differs is refused (:class:`LedCountMismatch`, :class:`IncompatibleDevice`).
- STALE for a frame just numbered (the seq circle passed half way with no FRAME accepted, or old firmware):
  HELLO again, then the re-send.
- Every FRAME is acknowledged within ``ack_timeout``; on BAD_CRC (a NAK of the oldest unacknowledged
  packet) or no ACK in time the newest frame is re-sent under a new seq, at most ``retries`` times, then
  counted dropped. A frame superseded before its ACK is not re-sent.
- KEEPALIVE when nothing was sent for the keep-alive interval (the 8-bit protocols re-send the last frame).
- A frame cut short on a byte stream (the 8-bit protocols: a write timeout or a link lost mid-frame) is
  followed by the protocol's resync bytes, written whole, before anything else (PROTOCOL.md, "A frame cut
  short"), so the device's parser never reads one frame's bytes as part of another.

Every frame given to ``submit`` ends in one of three counters (:class:`DriverStats`): ``shown`` (the device
took it whole, as far as the host can tell), ``lost`` (written, at least in part, and not shown) or
``superseded`` (replaced in the mailbox before it was written).
- BLANK on close, on a fatal error and at interpreter exit for drivers never closed.

A disconnect (:class:`~hwdisplay.drivers.backlight.transport.TransportLost`, or an ``OSError`` from the transport)
is survived: the thread waits ``settle_s``, re-opens (again and again, ``settle_s`` apart), says HELLO and
resumes with the newest frame. Write timeouts are logged and counted in :attr:`BacklightDriver.stats`,
not fatal. A fatal error in the thread (a different device after a replug, a bug) is raised as
:class:`~hwdisplay.errors.DeviceError` by the next ``submit`` or ``close``.
"""

from __future__ import annotations

import atexit
import logging
import threading
import time
import weakref
from collections import OrderedDict
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
from hwdisplay.drivers.backlight.protocol import ACK_TIMEOUT_S, MAX_RESENDS, VERSION, Protocol, Reply, ReplyParser
from hwdisplay.drivers.backlight.transport import Transport, TransportLost, TransportTimeout

from hwdisplay.errors import DeviceError

log = logging.getLogger(__name__)

FULL_SCALE = 65535

# ACK status codes (PROTOCOL.md)
OK, BAD_CRC, BAD_LENGTH, BAD_TYPE, LED_COUNT, STALE = range(6)
_NAKS = (BAD_CRC, BAD_LENGTH, BAD_TYPE)


class IncompatibleDevice(DeviceError):
    """The device's INFO does not fit this host: another protocol version or LED count. Fatal at the first
    HELLO and after a re-open alike."""


class LedCountMismatch(IncompatibleDevice):
    """The device reports a different LED count from the prototype's LED grid."""


MAX_MISSED = 0.05
"""The fraction of a playback's frames the backlight may fail to show (:attr:`DriverStats.missed`) before
``hdr play`` fails with exit status 1 (``--max-missed`` changes it)."""
LINK_WAIT_S = 1.0
"""Seconds a loop that no real refresh paces (the virtual panel's, :func:`hwdisplay.drivers.hdr_loop.play_hdr`)
waits for the link to take a frame before the next one supersedes it."""


@dataclass(frozen=True)
class DriverStats:
    """A snapshot of the driver's counters.

    Attributes
    ----------
    submitted : int
        Frames given to ``submit``.
    sent : int
        Frames written for the first time (re-sends are in ``resent``).
    acknowledged : int
        Frames the device acknowledged (native protocol).
    shown : int
        Frames the device took whole and showed, as far as the host can tell: native, a FRAME of it
        acknowledged with ``LATCH_NOW``, or acknowledged and then an acknowledged LATCH; the 8-bit protocols
        and a device that cannot answer, written whole.
    lost : int
        Frames written (at least in part) and not shown: native, never acknowledged (``dropped`` after the
        re-sends, or replaced by a newer frame before an ACK came), buffered and never latched, or with the
        link lost; 8-bit, cut short by a write timeout or a lost link, or not written because the stream
        could not be brought back in step. A frame whose every ACK was lost is counted here though the device
        may have shown it: the count never misses a frame the device did not show.
    resent : int
        Re-sends after a NAK, a STALE or an ACK timeout.
    dropped : int
        Frames given up after ``retries`` re-sends (counted in ``lost`` too).
    superseded : int
        Frames replaced in the mailbox by a newer one before they were written, or still unwritten at close
        (the output loop outpaced the link). ``submitted == shown + lost + superseded`` once the driver is
        closed.
    capped : int
        Frames scaled down by the total power cap.
    keepalives : int
        Keep-alive packets (or 8-bit re-sends of the last frame).
    write_timeouts : int
        Writes that timed out.
    resyncs : int
        Resync writes (8-bit protocols) that brought the device's parser back in step after a frame cut short.
    reconnects : int
        Successful re-opens after a disconnect.
    bytes_written : int
        Bytes the transport took.
    disconnects : int
        Times the link was lost (each followed by re-opens until it came back or the driver closed).
    offline_s : float
        Seconds without a link, the current outage included: frames submitted then never reached the LEDs.
    offline_frames : int
        Frames submitted while the link was down, and those not yet shown when it went: the outage's, reported
        with it (``disconnects``, ``offline_s``) and left out of :attr:`missed`.
    online : bool
        Whether the link is up now (False while re-opening after a disconnect, and after a ``close`` that
        came while it was lost).
    last_error : str or None
        The last error message (disconnect, timeout, NAK, dropped frame).
    """

    submitted: int = 0
    sent: int = 0
    acknowledged: int = 0
    shown: int = 0
    lost: int = 0
    resent: int = 0
    dropped: int = 0
    superseded: int = 0
    capped: int = 0
    keepalives: int = 0
    write_timeouts: int = 0
    resyncs: int = 0
    reconnects: int = 0
    bytes_written: int = 0
    disconnects: int = 0
    offline_s: float = 0.0
    offline_frames: int = 0
    online: bool = True
    last_error: str | None = None

    @property
    def missed(self) -> float:
        """The fraction of the frames submitted while the link was up that the device did not show:
        ``(lost + superseded − offline_frames) / (submitted − offline_frames)`` (0 without such frames)."""
        online = self.submitted - self.offline_frames
        return max(0, self.lost + self.superseded - self.offline_frames) / online if online > 0 else 0.0


def power_cap(levels: np.ndarray, led_count: int, max_total: float = 1.0, max_per_led: float = 1.0) -> np.ndarray:
    """Float levels in 0…1 → uint16 drive levels that respect the power cap.

    Each LED is clipped at ``max_per_led`` of its peak, then the whole frame is scaled down uniformly if its
    sum exceeds ``max_total`` of all LEDs at peak. The caps are applied in integer drive units (floors), so
    no returned frame exceeds them. Values outside 0…1 are clipped.

    Raises
    ------
    ValueError
        If ``levels`` is not of shape ``(led_count,)`` or holds NaN or infinity.
    """
    return _cap(levels, led_count, max_total, max_per_led)[0]


def _cap(levels: np.ndarray, led_count: int, max_total: float, max_per_led: float) -> tuple[np.ndarray, bool]:
    a = np.asarray(levels)
    if a.shape != (led_count,):
        raise ValueError(f"backlight frame of shape {a.shape}: expected ({led_count},), one level per LED")
    if not np.issubdtype(a.dtype, np.number) or np.issubdtype(a.dtype, np.complexfloating):
        raise ValueError(f"backlight frame of dtype {a.dtype}: expected float levels in 0…1")
    a = a.astype(np.float64)
    if not np.isfinite(a).all():
        raise ValueError("backlight frame holds NaN or infinite levels")
    per_led = int(np.floor(max_per_led * FULL_SCALE))
    total = int(np.floor(max_total * FULL_SCALE * led_count))
    q = np.minimum(np.rint(np.clip(a, 0.0, 1.0) * FULL_SCALE).astype(np.int64), per_led)
    s = int(q.sum())
    if s > total:
        q = q * total // s  # exact integers: the sum of floors is at most total
    return q.astype(np.uint16), s > total


@dataclass(eq=False)  # compared by identity (its levels are an array)
class _Flight:
    """A frame written and not yet counted ``shown`` or ``lost``.

    It is shown once the device acknowledges one of its FRAMEs sent with ``LATCH_NOW``, or one sent without it
    (``buffered``) and then a LATCH written while it was the device's buffered frame (one of ``latches``). Once
    ``final`` (a newer frame was written, so no more packets are written for it) it is lost when no such ACK
    has come by ``expires``: the last of its packets' ACK timeouts.
    """

    levels: np.ndarray
    latch: bool
    seqs: dict[int, bool] = field(default_factory=dict)  # FRAME seq → sent with LATCH_NOW
    latches: set[int] = field(default_factory=set)
    resends: int = 0
    deadline: float = 0.0
    last_write: float = 0.0
    acked: bool = False
    buffered: bool = False
    nak: bool = False
    stale: bool = False
    final: bool = False
    expires: float = float("inf")
    counted: bool = False
    repeat: bool = False  # the newest frame shown again after a re-open: counted already


_open_drivers: weakref.WeakSet[BacklightDriver] = weakref.WeakSet()


@atexit.register
def _blank_at_exit() -> None:
    for driver in list(_open_drivers):
        try:
            driver.close()
        except Exception:  # noqa: BLE001 - exiting: the LEDs are blanked best effort, errors were logged
            pass


class BacklightDriver:
    """Sends LED frames from the output loop to a backlight controller without blocking it.

    Parameters
    ----------
    transport : Transport or callable returning a Transport
        Where the controller is (:func:`~hwdisplay.drivers.backlight.transport.open_transport`). A callable is called
        to open it and again to re-open it after a disconnect; a Transport is re-opened with ``reopen()``.
    protocol : Protocol
        The wire protocol (:func:`~hwdisplay.drivers.backlight.protocol.make_protocol`).
    led_count : int, optional
        The prototype's LED count; default ``protocol.led_count`` (they must agree).
    max_total : float
        Power cap: the most a frame may draw, as a fraction of all LEDs at peak, in [0, 1].
    max_per_led : float
        The most one LED may be driven, as a fraction of its peak, in [0, 1].
    ack_timeout : float
        Seconds to wait for a FRAME's ACK (native).
    retries : int
        Re-sends of a frame before it is counted dropped (native).
    settle_s : float
        Seconds to wait after a disconnect before each re-open.
    keepalive_s : float, optional
        Keep-alive interval; default the protocol's (for native, at most the device's ``keepalive_ms / 4``).

    Raises
    ------
    DeviceError
        If the device does not answer HELLO, or answers with another protocol version or LED count
        (:class:`IncompatibleDevice`, :class:`LedCountMismatch`); the transport is closed.
    """

    def __init__(self, transport: Transport | Callable[[], Transport], protocol: Protocol,
                 led_count: int | None = None, *, max_total: float = 1.0, max_per_led: float = 1.0,
                 ack_timeout: float = ACK_TIMEOUT_S, retries: int = MAX_RESENDS, settle_s: float = 0.5,
                 keepalive_s: float | None = None):
        led_count = protocol.led_count if led_count is None else int(led_count)
        if led_count != protocol.led_count:
            raise ValueError(f"protocol encodes {protocol.led_count} LEDs, the driver was given {led_count}")
        for name, value in (("max_total", max_total), ("max_per_led", max_per_led)):
            if not 0.0 <= float(value) <= 1.0:
                raise ValueError(f"{name} = {value}: expected a fraction in [0, 1]")
        if ack_timeout <= 0 or retries < 0 or settle_s < 0:
            raise ValueError("ack_timeout must be > 0, retries and settle_s >= 0")
        self.protocol = protocol
        self.led_count = led_count
        self.max_total, self.max_per_led = float(max_total), float(max_per_led)
        protocol.limit(self.max_total, self.max_per_led)
        self.ack_timeout, self.retries, self.settle_s = float(ack_timeout), int(retries), float(settle_s)
        self._factory: Callable[[], Transport] | None = None if isinstance(transport, Transport) else transport
        self.transport: Transport = transport if isinstance(transport, Transport) else transport()
        self._keepalive_s = float(protocol.keepalive_interval_s if keepalive_s is None else keepalive_s)
        self._cond = threading.Condition()
        self._stats = DriverStats()
        self._lost_at: float | None = None  # when the link went down, while it is down
        self._pending: tuple[np.ndarray, bool] | None = None
        self._latch_requested = False
        self._repeat = False  # the pending frame is the newest one again after a re-open, not a new submit
        self._busy = False
        self._closing = False
        self._closed = False
        self._fatal: BaseException | None = None
        self._fatal_reported = False
        self._seq = 0
        self._parser = ReplyParser() if protocol.acknowledged else None
        self._outstanding: OrderedDict[int, tuple[str, float]] = OrderedDict()
        self._flight: _Flight | None = None
        self._open: list[_Flight] = []  # frames written and not yet counted shown or lost, oldest first
        self._carried: _Flight | None = None  # the newest frame, open when the link went: its repeat counts for it
        self._desynced = False  # a byte-stream frame was cut short: resync before the next write
        self._last_levels: np.ndarray | None = None
        self._last_write = time.monotonic()
        self.info: Reply | None = None
        try:
            self._hello()
        except BaseException:
            self._blank()
            self._close_transport()
            raise
        self._thread = threading.Thread(target=self._run, name=f"backlight {self.transport.describe()}", daemon=True)
        _open_drivers.add(self)
        self._thread.start()

    # ---- the caller's side ------------------------------------------------------------------------------

    @property
    def acknowledged(self) -> bool:
        """Whether frames are acknowledged: the native protocol on a transport that can answer."""
        return bool(self.protocol.acknowledged and self.transport.replies)

    @property
    def stats(self) -> DriverStats:
        """A snapshot of the counters."""
        with self._cond:
            if self._lost_at is None:
                return replace(self._stats)
            return replace(self._stats, offline_s=self._stats.offline_s + time.monotonic() - self._lost_at,
                           online=False)

    def submit(self, levels: np.ndarray, latch: bool = True) -> None:
        """Hand the sender thread a frame of levels (floats in 0…1, one per LED); never blocks.

        ``latch=False`` (native) buffers it on the device until :meth:`latch`.

        Raises
        ------
        ValueError
            If the shape is not ``(led_count,)`` or a level is NaN.
        DeviceError
            If the sender thread stopped on a fatal error, or the driver is closed.
        """
        self._raise_fatal()
        if self._closing:
            raise DeviceError(f"backlight driver for {self.transport.describe()} is closed")
        q, capped = _cap(levels, self.led_count, self.max_total, self.max_per_led)
        with self._cond:
            self._bump(submitted=1, superseded=int(self._pending is not None and not self._repeat), capped=int(capped),
                       offline_frames=int(self._lost_at is not None))
            self._pending = (q, bool(latch))
            self._repeat = False
            self._cond.notify_all()

    def latch(self) -> None:
        """Show the buffered frame now (native LATCH, at the LCD's flip); a no-op for the 8-bit protocols."""
        self._raise_fatal()
        if not self.protocol.acknowledged:
            return
        with self._cond:
            if self._pending is not None:  # not sent yet: it goes out with LATCH_NOW instead
                self._pending = (self._pending[0], True)
            else:  # refers to the frame already sent, so it goes out before any newer frame
                self._latch_requested = True
            self._cond.notify_all()

    def flush(self, timeout: float = 1.0) -> bool:
        """Wait until the mailbox is empty and the frame in flight is resolved; False if ``timeout`` passed."""
        with self._cond:
            return self._cond.wait_for(lambda: self._closing or self._fatal is not None or (
                self._pending is None and not self._latch_requested and not self._busy), timeout)

    def close(self) -> None:
        """Blank the LEDs (best effort), stop the thread and close the transport; safe to call twice.

        Raises
        ------
        DeviceError
            If the thread had stopped on a fatal error not yet raised by ``submit``.
        """
        with self._cond:
            already = self._closed
            self._closing = True
            self._cond.notify_all()
        if not already:
            self._thread.join(timeout=5.0 + 2 * getattr(self.transport, "write_timeout", 0.5))
            if self._thread.is_alive():
                log.error("backlight sender thread did not stop; blanking anyway")
            self._blank()
            self._close_transport()
            _open_drivers.discard(self)
            self._resolve_open()
            with self._cond:
                self._closed = True
                if self._pending is not None and not self._repeat:  # never written: closed before the link took it
                    self._bump(superseded=1)
                self._pending = None
                if self._lost_at is not None:  # lost until the end: the outage stops counting here
                    self._stats = replace(self._stats, offline_s=self._stats.offline_s + time.monotonic()
                                          - self._lost_at, online=False)
                    self._lost_at = None
        self._raise_fatal()

    def __enter__(self) -> BacklightDriver:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _raise_fatal(self) -> None:
        with self._cond:
            fatal = self._fatal
            if fatal is None or (self._closing and self._fatal_reported):
                return
            self._fatal_reported = True
        if isinstance(fatal, DeviceError):
            raise type(fatal)(str(fatal)) from fatal
        raise DeviceError(f"backlight sender thread failed: {fatal!r}") from fatal

    # ---- counters -----------------------------------------------------------------------------------------

    def _bump(self, last_error: str | None = None, **counts: int) -> None:
        """Add to the counters (and set ``last_error``); the caller holds ``self._cond``."""
        s = self._stats
        self._stats = replace(s, **{k: getattr(s, k) + v for k, v in counts.items()},
                              last_error=s.last_error if last_error is None else last_error)

    def _count(self, last_error: str | None = None, **counts: int) -> None:
        with self._cond:
            self._bump(last_error, **counts)

    # ---- the sender thread --------------------------------------------------------------------------------

    def _next_seq(self) -> int:
        self._seq = (self._seq + 1) & 0xFFFF
        return self._seq

    def _run(self) -> None:
        try:
            while True:
                job = self._next_job()
                if job is None:
                    return
                try:
                    job()
                except (TransportLost, OSError) as error:
                    self._reconnect(error)
                finally:
                    with self._cond:
                        self._busy = False
                        self._flight = None
                        self._cond.notify_all()
        except BaseException as error:  # noqa: BLE001 - kept and raised in the caller's thread
            log.error("backlight sender thread stopped: %s", error)
            with self._cond:
                self._fatal = error
                self._bump(last_error=str(error))
                self._cond.notify_all()
            self._blank()

    def _next_job(self) -> Callable[[], None] | None:
        with self._cond:
            while True:
                if self._closing:
                    return None
                if self._latch_requested:  # the LATCH of the frame sent last comes before a newer frame
                    self._latch_requested = False
                    self._busy = True
                    return self._send_latch
                if self._pending is not None:
                    levels, latch = self._pending
                    repeat, self._pending, self._repeat = self._repeat, None, False
                    self._busy = True
                    self._last_levels = levels
                    return lambda: self._send(levels, latch, repeat)
                due = self._last_write + self._keepalive_s
                wait = due - time.monotonic()
                if wait <= 0:
                    self._busy = True
                    return self._send_keepalive
                self._cond.wait(wait)

    def _write(self, data: bytes, kind: str, seq: int | None = None) -> bool:
        """Write one packet whole; False if it was not (a timeout, counted and logged, or a stream that could not
        be resynchronised first). TransportLost propagates."""
        if not data:
            return True
        if self._desynced and not self._resync_stream():
            return False
        now = time.monotonic()
        self._last_write = now
        if seq is not None and self.acknowledged:
            self._outstanding[seq] = (kind, now)
            while len(self._outstanding) > 64:
                self._outstanding.popitem(last=False)
        try:
            self.transport.write(data)
        except TransportTimeout as error:
            log.warning("backlight %s: %s", kind, error)
            self._count(str(error), write_timeouts=1)
            self._desynced = bool(self.protocol.resync())
            return False
        except (TransportLost, OSError):
            self._desynced = bool(self.protocol.resync())  # a bridge's device may still be inside this frame
            raise
        self._count(bytes_written=len(data))
        return True

    def _resync_stream(self) -> bool:
        """Write the protocol's resync bytes after a frame cut short (PROTOCOL.md, "A frame cut short"); True once
        they went out whole. Until then nothing else is written: the device would parse it out of step."""
        data = self.protocol.resync()
        self._last_write = time.monotonic()
        try:
            self.transport.write(data)
        except TransportTimeout as error:
            log.warning("backlight resync: %s", error)
            self._count(str(error), write_timeouts=1)
            return False
        self._desynced = False
        self._count(bytes_written=len(data), resyncs=1)
        return True

    def _send(self, levels: np.ndarray, latch: bool, repeat: bool = False) -> None:
        self._count(sent=int(not repeat))
        carried, self._carried = self._carried, None
        if repeat and carried is not None and not carried.counted:  # the repeat is counted for the frame it shows
            carried.counted = True
            self._open.remove(carried)
            repeat = carried.repeat
        flight = _Flight(levels, latch, repeat=repeat)
        self._supersede_open()
        self._open.append(flight)
        self._flight = flight
        if not self.acknowledged:  # no ACKs: shown is what went out whole
            self._resolve(flight, self._write(self.protocol.frame(levels, self._next_seq(), latch), "frame"))
            return
        self._write_frame(flight)
        while True:
            with self._cond:
                if self._closing:
                    return
                latch_now, self._latch_requested = self._latch_requested, False
                newer = self._pending is not None
            if latch_now:  # this frame's LATCH (requested before any newer frame was submitted)
                self._send_latch()
                flight.latch = True  # a re-send must show itself: its LATCH has gone
            if newer:  # not re-sent: a late ACK of a packet already written may still show it (_expire)
                return
            if time.monotonic() - self._last_write >= self._keepalive_s:
                self._send_keepalive()  # a long ack_timeout must not let the device blank
            self._poll()
            if flight.acked:
                self._count(acknowledged=1)
                return
            if flight.nak or flight.stale or time.monotonic() >= flight.deadline:
                why = "NAK" if flight.nak else "STALE" if flight.stale else f"no ACK in {self.ack_timeout} s"
                if flight.resends >= self.retries:
                    message = f"backlight frame dropped after {flight.resends} re-sends ({why})"
                    log.warning(message)
                    self._count(message, dropped=1)
                    self._resolve(flight, False)
                    return
                if flight.stale:
                    self._resync()
                flight.resends += 1
                self._count(f"backlight frame re-sent ({why})", resent=1)
                self._write_frame(flight)

    def _resync(self) -> None:
        """After STALE for a seq just numbered: a new session (HELLO resets the device's last seq, PROTOCOL.md).

        A device that does not answer is left to the frame's re-sends and ACK timeouts (counted, not fatal);
        a different LED count or protocol version is fatal as at the first HELLO.
        """
        try:
            self._hello()
        except IncompatibleDevice:
            raise
        except DeviceError as error:
            log.warning("backlight re-HELLO after STALE: %s", error)
            self._count(str(error))

    def _write_frame(self, flight: _Flight) -> None:
        seq = self._next_seq()
        flight.seqs[seq] = flight.latch
        flight.nak = flight.stale = False
        flight.last_write = time.monotonic()
        flight.deadline = flight.last_write + self.ack_timeout
        self._write(self.protocol.frame(flight.levels, seq, flight.latch), "frame", seq)

    def _send_latch(self) -> None:
        seq = self._next_seq()
        latest = self._open[-1] if self._open and not self._open[-1].final else None
        if latest is not None:  # the LATCH shows the frame written last, if the device has it buffered
            latest.latches.add(seq)
            latest.last_write = time.monotonic()
        self._write(self.protocol.latch(seq), "latch", seq)

    # ---- shown or lost ------------------------------------------------------------------------------------

    def _resolve(self, flight: _Flight, shown: bool) -> None:
        """Count a frame ``shown`` or ``lost``, once (a repeat after a re-open is not counted again)."""
        if flight.counted:
            return
        flight.counted = True
        self._open.remove(flight)
        if not flight.repeat:
            self._count(shown=int(shown), lost=int(not shown))

    def _supersede_open(self) -> None:
        """A newer frame is about to be written: no packet is written for the open frames any more. One buffered
        and never latched is lost now (the new FRAME replaces it on the device); others wait for the ACKs of
        packets already written, until those are due."""
        for flight in list(self._open):
            flight.final = True
            if not flight.latches and not any(flight.seqs.values()):
                self._resolve(flight, False)
            else:
                flight.expires = flight.last_write + self.ack_timeout

    def _expire(self) -> None:
        """Count lost the final frames whose last ACK is overdue."""
        now = time.monotonic()
        for flight in [f for f in self._open if f.final and now > f.expires]:
            self._resolve(flight, False)

    def _resolve_open(self) -> None:
        """Count lost every open frame (a new device session, or the driver closed): no ACK can show it now."""
        for flight in list(self._open):
            self._resolve(flight, False)

    def _send_keepalive(self) -> None:
        seq = self._next_seq()
        packet = self.protocol.keepalive(seq)
        if packet is None:
            if self._last_levels is None:
                self._last_write = time.monotonic()  # nothing shown yet: nothing to keep alive
                return
            packet = self.protocol.frame(self._last_levels, seq, True)
        self._write(packet, "keepalive", seq)
        self._count(keepalives=1)

    def _poll(self) -> list[Reply]:
        """Read what arrived (waits at most the transport's read timeout) and act on the ACKs."""
        replies = self._parser.feed(self.transport.read(4096)) if self._parser is not None else []
        for reply in replies:
            self._on_reply(reply)
        self._expire()
        return replies

    def _on_reply(self, reply: Reply) -> None:
        if reply.kind != "ack":
            return
        flight = self._flight
        pending = flight is not None and not flight.acked
        if reply.status in _NAKS:
            if reply.status == BAD_CRC or reply.seq not in self._outstanding:
                # the seq may itself be corrupt: a NAK of the oldest unacknowledged packet
                now = time.monotonic()
                while self._outstanding and now - next(iter(self._outstanding.values()))[1] > 2 * self.ack_timeout:
                    self._outstanding.popitem(last=False)  # long gone without an answer
                target = next(iter(self._outstanding), None)
            else:
                target = reply.seq
            kind = self._outstanding.pop(target)[0] if target is not None else None
            log.debug("backlight NAK (status %d) of seq %s (%s)", reply.status, target, kind)
            if pending and (target is None or target in flight.seqs):
                flight.nak = True
            elif kind == "latch":
                with self._cond:
                    self._latch_requested = True  # the LATCH is lost: send it again
            return
        self._outstanding.pop(reply.seq, None)
        if reply.status == OK:
            self._confirm(reply.seq)
        mine = pending and reply.seq in flight.seqs
        if reply.status == OK and mine:
            flight.acked = True
        elif reply.status == STALE and mine:
            flight.stale = True
        elif reply.status == LED_COUNT:
            raise LedCountMismatch(f"backlight at {self.transport.describe()} refused a frame of {self.led_count} "
                                   "LEDs (LED_COUNT): its LED count differs from the prototype's LED grid")

    def _confirm(self, seq: int) -> None:
        """An ACK OK of ``seq``: the open frame it belongs to is buffered, or shown (LATCH_NOW, or its LATCH)."""
        for open_frame in list(self._open):
            if seq in open_frame.seqs:
                if open_frame.seqs[seq]:
                    self._resolve(open_frame, True)
                else:
                    open_frame.buffered = True
                return
            if seq in open_frame.latches and open_frame.buffered:
                self._resolve(open_frame, True)
                return

    def _hello(self) -> None:
        """HELLO, wait for INFO, check the LED count (native on a transport that answers; else nothing)."""
        if not self.acknowledged:
            return
        self._parser = ReplyParser()
        self._outstanding.clear()
        wait = max(self.ack_timeout, 0.25)
        for _ in range(self.retries + 1):
            seq = self._next_seq()
            self._write(self.protocol.hello(seq) or b"", "hello", seq)
            deadline = time.monotonic() + wait
            while time.monotonic() < deadline:
                for reply in self._poll():
                    if reply.kind == "info":
                        self._check_info(reply)
                        return
        raise DeviceError(f"backlight at {self.transport.describe()} did not answer HELLO "
                          f"({self.retries + 1} tries, {wait} s each): not running the native protocol?")

    def _check_info(self, info: Reply) -> None:
        if info.version != VERSION:
            raise IncompatibleDevice(f"backlight at {self.transport.describe()} speaks protocol version "
                                     f"{info.version}; this host speaks version {VERSION}: update the firmware "
                                     "or hwdisplay")
        if info.led_count != self.led_count:
            raise LedCountMismatch(f"backlight at {self.transport.describe()} has {info.led_count} LEDs; "
                                   f"the prototype's LED grid has {self.led_count}")
        self.info = info
        if info.keepalive_ms:
            self._keepalive_s = min(self._keepalive_s, info.keepalive_ms / 4000)

    def _reconnect(self, error: BaseException) -> None:
        message = f"backlight at {self.transport.describe()} lost ({error}); re-opening every {self.settle_s} s"
        log.warning(message)
        with self._cond:
            self._lost_at = time.monotonic()
            self._bump(message, disconnects=1)
        self._close_transport()
        # the device comes back as a new session (HELLO) or power-cycled: no ACK counts an open frame shown now,
        # except the newest, shown again after the re-open (its repeat is counted for it)
        newest = self._open[-1] if self._open and self._open[-1].levels is self._last_levels else None
        self._count(offline_frames=sum(not f.repeat for f in self._open))
        for flight in [f for f in self._open if f is not newest]:
            self._resolve(flight, False)
        self._carried = newest
        tries = 0
        while True:
            with self._cond:
                if self._cond.wait_for(lambda: self._closing, self.settle_s):
                    return
            tries += 1
            try:
                if self._factory is not None:
                    self.transport = self._factory()
                else:
                    self.transport.reopen()
                self._hello()
                break
            except IncompatibleDevice:
                raise
            except (DeviceError, OSError) as again:
                log.debug("backlight re-open %d failed: %s", tries, again)
                self._close_transport()
        log.warning("backlight at %s re-opened after %d tries", self.transport.describe(), tries)
        with self._cond:
            self._bump(reconnects=1, offline_s=time.monotonic() - self._lost_at)
            self._lost_at = None
            if self._pending is None and self._last_levels is not None:
                self._pending = (self._last_levels, True)  # the device came back blank: show the newest frame
                self._repeat = True  # counted already (lost with the link)

    # ---- shutdown -------------------------------------------------------------------------------------------

    def _blank(self) -> None:
        """BLANK, best effort (and for native, wait briefly for its ACK so it is not lost in a closing port)."""
        try:
            seq = self._next_seq()
            if not self._write(self.protocol.blank(seq), "blank", seq) or not self.acknowledged:
                return
            deadline = time.monotonic() + self.ack_timeout
            while time.monotonic() < deadline:
                if any(r.kind == "ack" and r.seq == seq for r in self._poll()):
                    return
        except Exception as error:  # noqa: BLE001 - best effort: the device may be gone
            log.debug("backlight BLANK failed: %s", error)

    def _close_transport(self) -> None:
        try:
            self.transport.close()
        except Exception as error:  # noqa: BLE001
            log.debug("backlight transport close failed: %s", error)

    def __repr__(self) -> str:
        return f"<BacklightDriver {self.protocol.name} × {self.led_count} on {self.transport.describe()}>"


def open_driver(url: str, protocol: str, led_count: int, **kwargs: Any) -> BacklightDriver:
    """Open the transport at ``url`` and a driver speaking ``protocol`` over it (re-opening the same URL).

    ``kwargs`` go to :class:`BacklightDriver`, except ``transport_args`` (a dict for
    :func:`~hwdisplay.drivers.backlight.transport.open_transport`).
    """
    from hwdisplay.drivers.backlight.protocol import make_protocol
    from hwdisplay.drivers.backlight.transport import open_transport

    transport_args = kwargs.pop("transport_args", {})
    return BacklightDriver(open_transport(url, **transport_args), make_protocol(protocol, led_count), led_count,
                           **kwargs)
