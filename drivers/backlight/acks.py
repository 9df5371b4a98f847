"""Which backlight frames were shown: the frames in flight, counted ``shown`` or ``lost`` from the device's ACKs.

The native protocol acknowledges every packet (PROTOCOL.md): a frame is shown once a FRAME of it sent with
``LATCH_NOW`` is acknowledged, or one sent without it and then a LATCH; BAD_CRC is a NAK of the oldest
unacknowledged packet, STALE asks for a new session. :class:`FrameAccounting` is the part of
:class:`~hwdisplay.drivers.backlight.driver.BacklightDriver` that keeps this account.
"""

from __future__ import annotations

import logging
import threading
import time
from collections import OrderedDict
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np
from hwdisplay.drivers.backlight.link import LedCountMismatch
from hwdisplay.drivers.backlight.protocol import BAD_CRC, BAD_LENGTH, BAD_TYPE, LED_COUNT, OK, STALE, Reply
from hwdisplay.drivers.backlight.transport_base import Transport

log = logging.getLogger(__name__)

_NAKS = (BAD_CRC, BAD_LENGTH, BAD_TYPE)


@dataclass(eq=False)  # compared by identity (its levels are an array)
class Flight:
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


class FrameAccounting:
    """The frames written and not yet counted shown or lost (``_open``, oldest first) and the device's replies
    that settle them; a mixin of :class:`~hwdisplay.drivers.backlight.driver.BacklightDriver`, whose sender
    thread alone calls these methods."""

    transport: Transport
    led_count: int
    ack_timeout: float
    _cond: threading.Condition
    _flight: Flight | None
    _open: list[Flight]
    _outstanding: OrderedDict[int, tuple[str, float]]
    _latch_requested: bool

    if TYPE_CHECKING:  # the driver's own methods these use
        def _count(self, last_error: str | None = None, **counts: int) -> None: ...

    # ---- shown or lost ----------------------------------------------------------------------------------

    def _resolve(self, flight: Flight, shown: bool) -> None:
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
