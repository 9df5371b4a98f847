"""Byte transports to an LED backlight controller: serial ports (and pyserial's URLs), USB bulk, in-memory.

``open_transport(url)`` parses where the controller is and opens it; a port or device that cannot be
reached raises :class:`~hwdisplay.errors.DeviceError` naming it, before any playback, and a URL that cannot
be parsed raises :class:`~hwdisplay.errors.InputError`.

| URL | transport |
| --- | --- |
| ``serial:///dev/ttyACM0``, ``/dev/ttyACM0``, ``COM3`` | a serial port (USB CDC-ACM controllers, Arduino); |
| ``/dev/ttyUSB0?baudrate=115200`` | the same at a given rate (default: the protocol's, :func:`default_baudrate`) |
| ``loop://`` | pyserial's loopback: what is written is read back |
| ``socket://host:port``, ``rfc2217://host:port`` | a serial port behind a TCP server (ser2net, ESP bridges) |
| ``usb:VID:PID`` (hex: ``usb:16c0:05dc``), ``usb`` | a USB bulk OUT endpoint (bulk IN for replies), through pyusb |
| ``udp://host:port`` | UDP datagrams to a network LED controller (WLED, DDP, TPM2.NET: ``network.py``) |
| ``virtual`` | in memory: records the bytes written, answers nothing (dry runs without a device) |

Every transport has the same small interface (:class:`Transport`): ``write`` raises
:class:`TransportTimeout` when the device stops taking bytes and :class:`TransportLost` when it is gone
(unplugged); ``read`` returns what has arrived within a short timeout; ``reopen`` opens the same device again
after a replug.
"""

from __future__ import annotations

import errno
import os
import re
import select
import threading
import time
from abc import ABC, abstractmethod
from dataclasses import dataclass
from typing import Any

from hwdisplay.errors import DeviceError, InputError

DEFAULT_BAUDRATE = 1_000_000
"""Baud rate for real UARTs (USB CDC-ACM ignores it): the native protocol's."""

CUSTOMARY_BAUDRATES = {"adalight": 115_200, "tpm2": 115_200}
"""The 8-bit protocols' customary rates: the common Adalight sketches (``serialRate 115200``) and WLED's serial
input for Adalight and TPM2 (kno.wled.ge/interfaces/serial: 115200 by default); a prototype's ``baudrate`` or
``hdr play --baudrate`` overrides it."""


def default_baudrate(protocol: str) -> int:
    """The serial rate a protocol's controllers customarily run at (:data:`CUSTOMARY_BAUDRATES`; the native
    protocol's :data:`DEFAULT_BAUDRATE`)."""
    return CUSTOMARY_BAUDRATES.get(protocol, DEFAULT_BAUDRATE)

DEFAULT_VID_PID = (0x16C0, 0x05DC)
"""The backlight controller's USB VID:PID for a bare ``usb`` URL (``usb:VID:PID`` names another; also in the
udev rule)."""

UDEV_RULE = "drivers/udev/99-hwdisplay-backlight.rules"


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


class USBTransport(Transport):
    """A USB device's bulk OUT endpoint (bulk IN for replies, if it has one), through pyusb.

    Parameters
    ----------
    backend : usb.backend.IBackend, optional
        pyusb backend; None picks libusb. Tests pass a fake one.
    """

    def __init__(self, url: str, vid: int, pid: int, *, backend: Any = None, write_timeout: float = 0.5,
                 read_timeout: float = 0.01):
        self.url = url
        self.vid, self.pid = vid, pid
        self.backend = backend
        self.write_timeout = write_timeout
        self.read_timeout = read_timeout
        self._dev: Any = None
        self._intf: int | None = None
        self._ep_out: Any = None
        self._ep_in: Any = None
        self._open()

    @property
    def id(self) -> str:
        return f"{self.vid:04x}:{self.pid:04x}"

    @property
    def replies(self) -> bool:  # type: ignore[override]
        return self._ep_in is not None

    def _permission_hint(self) -> str:
        return (f"permission denied on USB device {self.id}: install the udev rule {UDEV_RULE} "
                "(see drivers/README.md, 'LED backlight') and re-plug the controller")

    def _open(self) -> None:
        import usb.core
        import usb.util

        try:
            dev = usb.core.find(idVendor=self.vid, idProduct=self.pid, backend=self.backend)
        except usb.core.NoBackendError:
            raise DeviceError(f"backlight {self.url}: no USB backend (apt-get install libusb-1.0-0)") from None
        except usb.core.USBError as error:
            raise DeviceError(f"backlight {self.url}: cannot list USB devices ({error})") from None
        if dev is None:
            raise DeviceError(f"backlight {self.url}: no USB device {self.id} is connected")
        try:
            try:
                cfg = dev.get_active_configuration()
            except usb.core.USBError as error:
                if error.errno == errno.EACCES:
                    raise
                dev.set_configuration()
                cfg = dev.get_active_configuration()
            chosen = None
            for intf in cfg:
                eps = list(intf)
                out = [e for e in eps if usb.util.endpoint_type(e.bmAttributes) == usb.util.ENDPOINT_TYPE_BULK
                       and usb.util.endpoint_direction(e.bEndpointAddress) == usb.util.ENDPOINT_OUT]
                if out:
                    inn = [e for e in eps if usb.util.endpoint_type(e.bmAttributes) == usb.util.ENDPOINT_TYPE_BULK
                           and usb.util.endpoint_direction(e.bEndpointAddress) == usb.util.ENDPOINT_IN]
                    chosen = (intf, out[0], inn[0] if inn else None)
                    break
            if chosen is None:
                raise DeviceError(f"backlight {self.url}: USB device {self.id} has no bulk OUT endpoint")
            intf, self._ep_out, self._ep_in = chosen
            number = intf.bInterfaceNumber
            try:
                if dev.is_kernel_driver_active(number):
                    dev.detach_kernel_driver(number)
            except (NotImplementedError, usb.core.USBError):
                pass  # not on this OS / backend; claiming below says whether it is free
            usb.util.claim_interface(dev, number)
        except usb.core.USBError as error:
            usb.util.dispose_resources(dev)
            if error.errno == errno.EACCES:
                raise DeviceError(f"backlight {self.url}: {self._permission_hint()}") from None
            raise DeviceError(f"backlight {self.url}: cannot open USB device {self.id} ({error})") from None
        self._dev, self._intf = dev, number

    def _lost(self, error: Exception) -> TransportLost:
        return TransportLost(f"backlight {self.url}: USB device {self.id} lost ({error})")

    def write(self, data: bytes) -> None:
        import usb.core

        if self._dev is None:
            raise TransportLost(f"backlight {self.url} is closed")
        view = memoryview(bytes(data))
        timeout_ms = max(1, int(self.write_timeout * 1000))
        try:
            while len(view):
                written = self._dev.write(self._ep_out.bEndpointAddress, view, timeout_ms)
                if written <= 0:
                    raise TransportTimeout(f"backlight {self.url}: USB device {self.id} took no bytes")
                view = view[written:]
        except usb.core.USBTimeoutError:
            raise TransportTimeout(f"backlight {self.url}: USB write timed out after {self.write_timeout} s") \
                from None
        except usb.core.USBError as error:
            raise self._lost(error) from None

    def read(self, max_bytes: int = 4096) -> bytes:
        import usb.core

        if self._dev is None:
            raise TransportLost(f"backlight {self.url} is closed")
        if self._ep_in is None:
            time.sleep(self.read_timeout)
            return b""
        packet = max(1, int(self._ep_in.wMaxPacketSize))
        size = -(-max(max_bytes, packet) // packet) * packet  # whole packets: a short buffer overflows
        try:
            data = self._dev.read(self._ep_in.bEndpointAddress, size, max(1, int(self.read_timeout * 1000)))
        except usb.core.USBTimeoutError:
            return b""
        except usb.core.USBError as error:
            raise self._lost(error) from None
        return bytes(data)

    def close(self) -> None:
        import usb.util

        dev, self._dev = self._dev, None
        if dev is None:
            return
        try:
            usb.util.release_interface(dev, self._intf)
        except Exception:  # noqa: BLE001 - an unplugged device cannot be released; its handle is freed below
            pass
        try:
            usb.util.dispose_resources(dev)
        except Exception:  # noqa: BLE001
            pass

    def reopen(self) -> None:
        self.close()
        self._open()

    def describe(self) -> str:
        return f"USB {self.id}"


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


_HOST_PORT = re.compile(r"^(?P<host>[A-Za-z0-9._-]+|\[[0-9A-Fa-f:.]+\]):(?P<port>\d{1,5})(?:\?.*)?$")
_USB = re.compile(r"^usb:(?P<vid>[0-9A-Fa-f]{1,4}):(?P<pid>[0-9A-Fa-f]{1,4})$")
_WINDOWS_PORT = re.compile(r"^COM\d+$", re.IGNORECASE)


def parse_vid_pid(text: str) -> tuple[int, int]:
    """``"16c0:05dc"`` → ``(0x16c0, 0x05dc)``; InputError if it is not two hex numbers of up to 4 digits."""
    match = _USB.match(f"usb:{text}")
    if match is None:
        raise InputError(f"USB id {text!r}: expected VID:PID in hex, e.g. 16c0:05dc")
    return int(match["vid"], 16), int(match["pid"], 16)


@dataclass(frozen=True)
class TransportAddress:
    """Where a backlight controller is, parsed from its URL (see the module's table); nothing is opened.

    Attributes
    ----------
    url
        The URL as given (stripped).
    kind
        ``virtual``, ``usb``, ``udp`` or ``serial`` (pyserial's ports and URLs: device paths, ``loop://``,
        ``socket://``, ``rfc2217://``).
    port
        For ``serial``: what pyserial opens.
    vid, pid
        For ``usb``: the device's id.
    host, udp_port
        For ``udp``: where the datagrams go (an IPv6 address without its brackets).
    baudrate
        For a serial port: the rate its URL names (``?baudrate=N``), else ``None``.
    """

    url: str
    kind: str
    port: str = ""
    vid: int = 0
    pid: int = 0
    host: str = ""
    udp_port: int = 0
    baudrate: int | None = None


def _serial_port(url: str, path: str) -> TransportAddress:
    """A serial port's address from its path, which may end in ``?baudrate=N``."""
    path, sep, query = path.partition("?")
    if not sep:
        return TransportAddress(url, "serial", path)
    match = re.fullmatch(r"baudrate=(\d{1,9})", query)
    if match is None or int(match[1]) < 1:
        raise InputError(f"backlight URL {url!r}: a serial port takes one option, ?baudrate=N (a positive integer), "
                         f"not ?{query}")
    return TransportAddress(url, "serial", path, baudrate=int(match[1]))


def parse_transport_url(url: str, vid_pid: tuple[int, int] | str | None = None) -> TransportAddress:
    """Parse a backlight URL without opening anything (so a command can check it before any work).

    Parameters
    ----------
    url : str
        Where the controller is.
    vid_pid : (int, int) or str, optional
        The USB id for a bare ``usb`` URL; default :data:`DEFAULT_VID_PID`.

    Raises
    ------
    InputError
        If ``url`` cannot be parsed.
    """
    if not isinstance(url, str) or not url.strip():
        raise InputError(f"backlight URL {url!r}: empty")
    url = url.strip()
    if url == "virtual":
        return TransportAddress(url, "virtual")
    if url == "usb":
        vid, pid = parse_vid_pid(vid_pid) if isinstance(vid_pid, str) else (vid_pid or DEFAULT_VID_PID)
        return TransportAddress(url, "usb", vid=vid, pid=pid)
    if url.startswith("usb:"):
        match = _USB.match(url)
        if match is None:
            raise InputError(f"backlight URL {url!r}: expected usb:VID:PID in hex, e.g. usb:16c0:05dc")
        return TransportAddress(url, "usb", vid=int(match["vid"], 16), pid=int(match["pid"], 16))
    scheme, sep, rest = url.partition("://")
    if not sep:
        if url.startswith(("/", "./", "../")) or _WINDOWS_PORT.match(url.partition("?")[0]):
            return _serial_port(url, url)
        raise InputError(f"backlight URL {url!r}: expected a device path (/dev/ttyACM0), serial:///dev/ttyACM0, "
                         "loop://, socket://host:port, rfc2217://host:port, udp://host:port, usb:VID:PID or virtual")
    scheme = scheme.lower()
    if scheme == "serial":
        if not rest or rest.startswith("?"):
            raise InputError(f"backlight URL {url!r}: no device path (serial:///dev/ttyACM0)")
        return _serial_port(url, rest)
    if scheme == "loop":
        if rest and not rest.startswith("?"):
            raise InputError(f"backlight URL {url!r}: loop:// takes no address")
        return TransportAddress(url, "serial", url)
    if scheme in ("socket", "rfc2217"):
        match = _HOST_PORT.match(rest)
        if match is None or not 0 < int(match["port"]) < 65536:
            raise InputError(f"backlight URL {url!r}: expected {scheme}://host:port with a port in 1…65535")
        return TransportAddress(url, "serial", url)
    if scheme == "udp":
        match = _HOST_PORT.match(rest)
        if match is None or "?" in rest or not 0 < int(match["port"]) < 65536:
            raise InputError(f"backlight URL {url!r}: expected udp://host:port with a port in 1…65535 (WLED 21324, "
                             "DDP 4048, TPM2.NET 65506)")
        return TransportAddress(url, "udp", host=match["host"].strip("[]"), udp_port=int(match["port"]))
    raise InputError(f"backlight URL {url!r}: unknown scheme {scheme!r} (serial, loop, socket, rfc2217, udp, usb, "
                     "virtual)")


def open_transport(url: str, *, vid_pid: tuple[int, int] | str | None = None, baudrate: int = DEFAULT_BAUDRATE,
                   write_timeout: float = 0.5, read_timeout: float = 0.01, usb_backend: Any = None) -> Transport:
    """Open the backlight controller at ``url`` (see the module's table; parsed by :func:`parse_transport_url`).

    Parameters
    ----------
    url : str
        Where the controller is.
    vid_pid : (int, int) or str, optional
        The USB id for a bare ``usb`` URL; default :data:`DEFAULT_VID_PID` (a prototype names another id in
        its URL, ``usb:VID:PID``).
    baudrate, write_timeout, read_timeout
        Serial settings (a ``?baudrate=N`` in the URL wins over ``baudrate``); the timeouts (seconds) apply to
        USB and UDP too.
    usb_backend : usb.backend.IBackend, optional
        pyusb backend for ``usb:`` URLs (None: libusb).

    Raises
    ------
    InputError
        If ``url`` cannot be parsed.
    DeviceError
        If the port or device cannot be reached or opened (the message names it; for a USB permission error
        it points to the udev rule).
    """
    address = parse_transport_url(url, vid_pid)
    if address.kind == "virtual":
        return VirtualTransport(address.url)
    if address.kind == "usb":
        return USBTransport(address.url, address.vid, address.pid, backend=usb_backend, write_timeout=write_timeout,
                            read_timeout=read_timeout)
    if address.kind == "udp":
        from hwdisplay.drivers.backlight.network import UdpTransport  # it builds on this module

        return UdpTransport(address.url, address.host, address.udp_port, write_timeout=write_timeout,
                            read_timeout=read_timeout)
    return SerialTransport(address.url, address.port, baudrate=address.baudrate or baudrate,
                           write_timeout=write_timeout, read_timeout=read_timeout)
