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
from dataclasses import replace
from typing import Any

import numpy as np
from hwdisplay.drivers.backlight.acks import Flight, FrameAccounting
from hwdisplay.drivers.backlight.link import IncompatibleDevice, LedCountMismatch, LinkWatchdog
from hwdisplay.drivers.backlight.power import FULL_SCALE, capped_levels, power_cap
from hwdisplay.drivers.backlight.protocol import ACK_TIMEOUT_S, MAX_RESENDS, Protocol, Reply, ReplyParser
from hwdisplay.drivers.backlight.stats import MAX_MISSED, DriverStats
from hwdisplay.drivers.backlight.transport import Transport, TransportLost, TransportTimeout

from hwdisplay.errors import DeviceError

__all__ = [
    "FULL_SCALE", "LINK_WAIT_S", "MAX_MISSED", "BacklightDriver", "DriverStats", "IncompatibleDevice",
    "LedCountMismatch", "open_driver", "power_cap",
]

log = logging.getLogger(__name__)

LINK_WAIT_S = 1.0
"""Seconds a loop that no real refresh paces (the virtual panel's, :func:`hwdisplay.drivers.hdr_loop.play_hdr`)
waits for the link to take a frame before the next one supersedes it."""


_open_drivers: weakref.WeakSet[BacklightDriver] = weakref.WeakSet()


@atexit.register
def _blank_at_exit() -> None:
    for driver in list(_open_drivers):
        try:
            driver.close()
        except Exception:  # noqa: BLE001 - exiting: the LEDs are blanked best effort, errors were logged
            pass


class BacklightDriver(LinkWatchdog, FrameAccounting):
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
        self._flight: Flight | None = None
        self._open: list[Flight] = []  # frames written and not yet counted shown or lost, oldest first
        self._carried: Flight | None = None  # the newest frame, open when the link went: its repeat counts for it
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
        q, capped = capped_levels(levels, self.led_count, self.max_total, self.max_per_led)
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
        flight = Flight(levels, latch, repeat=repeat)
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

    def _write_frame(self, flight: Flight) -> None:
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
    wire = make_protocol(protocol, led_count, url)  # before the port is opened: nothing to close
    return BacklightDriver(open_transport(url, **transport_args), wire, led_count, **kwargs)
