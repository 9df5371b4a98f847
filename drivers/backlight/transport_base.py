"""The byte transport interface to an LED backlight controller, its two errors, and the in-memory transport.

Every transport has the same small interface (:class:`Transport`): ``write`` raises
:class:`TransportTimeout` when the device stops taking bytes and :class:`TransportLost` when it is gone
(unplugged); ``read`` returns what has arrived within a short timeout; ``reopen`` opens the same device again
after a replug. :class:`VirtualTransport` records what is written and answers nothing (dry runs, tests).
"""

from __future__ import annotations

import threading
from abc import ABC, abstractmethod

from hwdisplay.errors import DeviceError


class TransportTimeout(DeviceError):
    """The device did not take the bytes within the write timeout (it is busy or stalled)."""


class TransportLost(DeviceError):
    """The device is gone (unplugged, or the port closed under us)."""


class Transport(ABC):
    """Bytes to and from a backlight controller.

    Attributes
    ----------
    url : str
        What was opened, as given to :func:`open_transport`.
    replies : bool
        Whether the device can answer (native protocol ACKs); False for ``virtual`` and for USB devices
        without a bulk IN endpoint.
    """

    url: str
    replies: bool = True

    @abstractmethod
    def write(self, data: bytes) -> None:
        """Write all of ``data``.

        Raises
        ------
        TransportTimeout
            If the device stopped taking bytes for the write timeout (some may have been written).
        TransportLost
            If the device is gone.
        """

    @abstractmethod
    def read(self, max_bytes: int = 4096) -> bytes:
        """What the device sent, at most ``max_bytes``; waits at most the short read timeout for the first byte.

        Raises
        ------
        TransportLost
            If the device is gone.
        """

    @abstractmethod
    def close(self) -> None:
        """Release the device; safe to call twice."""

    @abstractmethod
    def reopen(self) -> None:
        """Close and open the same device again (after a replug).

        Raises
        ------
        DeviceError
            If it cannot be reached (yet).
        """

    @abstractmethod
    def describe(self) -> str:
        """A short description for messages: what it is and where."""

    def __enter__(self) -> Transport:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __repr__(self) -> str:
        return f"<{type(self).__name__} {self.describe()}>"


class VirtualTransport(Transport):
    """In memory: decodes nothing, records every write (``writes``, ``data``), never answers.

    Set ``connected = False`` to make it behave as unplugged (writes raise :class:`TransportLost`, ``reopen``
    raises :class:`~hwdisplay.errors.DeviceError`) until it is set back.
    """

    replies = False

    def __init__(self, url: str = "virtual"):
        self.url = url
        self.writes: list[bytes] = []
        self.connected = True
        self.closed = False
        self._lock = threading.Lock()

    @property
    def data(self) -> bytes:
        """Everything written, concatenated."""
        with self._lock:
            return b"".join(self.writes)

    def write(self, data: bytes) -> None:
        if not self.connected or self.closed:
            raise TransportLost(f"backlight {self.url}: disconnected")
        with self._lock:
            self.writes.append(bytes(data))

    def read(self, max_bytes: int = 4096) -> bytes:
        if not self.connected or self.closed:
            raise TransportLost(f"backlight {self.url}: disconnected")
        return b""

    def close(self) -> None:
        self.closed = True

    def reopen(self) -> None:
        if not self.connected:
            raise DeviceError(f"backlight {self.url}: not connected")
        self.closed = False

    def describe(self) -> str:
        with self._lock:
            return f"virtual ({len(self.writes)} writes, {sum(map(len, self.writes))} bytes)"
