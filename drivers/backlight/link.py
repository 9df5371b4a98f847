"""The backlight link's watchdog: HELLO and the device's INFO checked, a lost link re-opened, the LEDs blanked.

HELLO goes out before playback and after every re-open (a new session: the device forgets its last seq, so the
host's seqs, which run on, are accepted whatever they are); a device whose LED count or protocol version
differs is refused (:class:`LedCountMismatch`, :class:`IncompatibleDevice`). STALE for a frame just numbered
means HELLO again. A disconnect (:class:`~hwdisplay.drivers.backlight.transport.TransportLost`, or an
``OSError`` from the transport) is survived: the sender thread waits ``settle_s``, re-opens (again and again,
``settle_s`` apart), says HELLO and resumes with the newest frame. :class:`LinkWatchdog` is the part of
:class:`~hwdisplay.drivers.backlight.driver.BacklightDriver` that does this.
"""

from __future__ import annotations

import logging
import threading
import time
from collections import OrderedDict
from collections.abc import Callable
from typing import TYPE_CHECKING

import numpy as np
from hwdisplay.drivers.backlight.protocol import VERSION, Protocol, Reply, ReplyParser
from hwdisplay.drivers.backlight.transport_base import Transport

from hwdisplay.errors import DeviceError

if TYPE_CHECKING:
    from hwdisplay.drivers.backlight.acks import Flight

log = logging.getLogger(__name__)


class IncompatibleDevice(DeviceError):
    """The device's INFO does not fit this host: another protocol version or LED count. Fatal at the first
    HELLO and after a re-open alike."""


class LedCountMismatch(IncompatibleDevice):
    """The device reports a different LED count from the prototype's LED grid."""


class LinkWatchdog:
    """The session with the device (HELLO, INFO), re-opens after a disconnect, BLANK and the transport's close;
    a mixin of :class:`~hwdisplay.drivers.backlight.driver.BacklightDriver`, whose sender thread (and
    constructor and ``close``) call these methods."""

    protocol: Protocol
    transport: Transport
    led_count: int
    ack_timeout: float
    retries: int
    settle_s: float
    info: Reply | None
    acknowledged: bool
    _factory: Callable[[], Transport] | None
    _cond: threading.Condition
    _parser: ReplyParser | None
    _outstanding: OrderedDict[int, tuple[str, float]]
    _keepalive_s: float
    _lost_at: float | None
    _open: list[Flight]
    _carried: Flight | None
    _last_levels: np.ndarray | None
    _pending: tuple[np.ndarray, bool] | None
    _repeat: bool
    _closing: bool

    if TYPE_CHECKING:  # the driver's own methods these use
        def _next_seq(self) -> int: ...
        def _write(self, data: bytes, kind: str, seq: int | None = None) -> bool: ...
        def _poll(self) -> list[Reply]: ...
        def _resolve(self, flight: Flight, shown: bool) -> None: ...
        def _bump(self, last_error: str | None = None, **counts: int) -> None: ...
        def _count(self, last_error: str | None = None, **counts: int) -> None: ...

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
