"""The backlight driver's counters (:class:`DriverStats`) and the share of frames a playback may miss."""

from __future__ import annotations

from dataclasses import dataclass

MAX_MISSED = 0.05
"""The fraction of a playback's frames the backlight may fail to show (:attr:`DriverStats.missed`) before
``hdr play`` fails with exit status 1 (``--max-missed`` changes it)."""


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
