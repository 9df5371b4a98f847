"""Serial ports and pyserial's URLs (``loop://``, ``socket://``, ``rfc2217://``) as a backlight transport."""

from __future__ import annotations

import os
import select
import time
from typing import Any

from hwdisplay.drivers.backlight.address import DEFAULT_BAUDRATE
from hwdisplay.drivers.backlight.transport_base import Transport, TransportLost, TransportTimeout

from hwdisplay.errors import DeviceError


class SerialTransport(Transport):
    """A serial port or a pyserial URL (``loop://``, ``socket://``, ``rfc2217://``) through ``serial_for_url``."""

    def __init__(self, url: str, port: str, *, baudrate: int = DEFAULT_BAUDRATE, write_timeout: float = 0.5,
                 read_timeout: float = 0.01):
        self.url = url
        self.port_url = port
        self.baudrate = baudrate
        self.write_timeout = write_timeout
        self.read_timeout = read_timeout
        self._port: Any = None
        self._open()

    def _open(self) -> None:
        import serial

        try:
            self._port = serial.serial_for_url(self.port_url, baudrate=self.baudrate, timeout=self.read_timeout,
                                               write_timeout=self.write_timeout)
        except (serial.SerialException, OSError, ValueError) as error:
            self._port = None
            raise DeviceError(f"backlight port {self.url}: cannot open it ({error})") from None

    def write(self, data: bytes) -> None:
        import serial

        if self._port is None:
            raise TransportLost(f"backlight port {self.url} is closed")
        fd = getattr(self._port, "fd", None)  # a POSIX port (pyserial opens it non-blocking)
        try:
            if isinstance(fd, int) and not os.get_blocking(fd):
                self._write_fd(fd, data)
            else:
                self._port.write(data)
        except serial.SerialTimeoutException:
            raise TransportTimeout(f"backlight port {self.url}: write timed out after {self.write_timeout} s") \
                from None
        except (serial.SerialException, OSError) as error:
            raise TransportLost(f"backlight port {self.url}: {error}") from None

    def _write_fd(self, fd: int, data: bytes) -> None:
        """Write ``data`` to the port's non-blocking fd, waiting for room at most the write timeout in all.

        pyserial's own write can raise its timeout after the last byte went out (it checks the clock and waits
        for room after each write, before counting it), which would make a whole frame look cut short; here
        TransportTimeout means some bytes were not written, and says how many were.
        """
        view = memoryview(data)
        deadline = time.monotonic() + self.write_timeout
        while view:
            try:
                view = view[os.write(fd, view):]
                continue
            except (BlockingIOError, InterruptedError):
                pass
            left = deadline - time.monotonic()
            if left <= 0 or not select.select([], [fd], [], left)[1]:
                raise TransportTimeout(f"backlight port {self.url}: write timed out after {self.write_timeout} s "
                                       f"({len(data) - len(view)} of {len(data)} bytes written)")

    def read(self, max_bytes: int = 4096) -> bytes:
        import serial

        if self._port is None:
            raise TransportLost(f"backlight port {self.url} is closed")
        try:
            data = self._port.read(1)
            while data and len(data) < max_bytes:
                waiting = self._port.in_waiting
                if not waiting:
                    break
                data += self._port.read(min(waiting, max_bytes - len(data)))
            return data
        except (serial.SerialException, OSError) as error:
            raise TransportLost(f"backlight port {self.url}: {error}") from None

    def close(self) -> None:
        port, self._port = self._port, None
        if port is not None:
            try:
                port.close()
            except Exception:  # noqa: BLE001 - a port that is gone may fail to close; it is released anyway
                pass

    def reopen(self) -> None:
        self.close()
        self._open()

    def describe(self) -> str:
        return f"serial {self.port_url}" + ("" if "://" in self.port_url else f" at {self.baudrate} baud")
