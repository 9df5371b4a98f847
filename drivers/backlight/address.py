"""Where a backlight controller is: its URL parsed (:func:`parse_transport_url`) without opening anything, and
the serial rates and USB id a URL leaves out.

The URLs are those of :mod:`hwdisplay.drivers.backlight.transport` (its table); a URL that cannot be parsed
raises :class:`~hwdisplay.errors.InputError`.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

from hwdisplay.errors import InputError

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
    timeout_s
        For ``udp``: WLED's realtime timeout byte its URL names (``?timeout=S``, whole seconds 0 … 255: 0 leaves
        realtime mode at once, 255 never; the ``drgb`` and ``dnrgb`` protocols), else ``None`` (from the
        keep-alive).
    """

    url: str
    kind: str
    port: str = ""
    vid: int = 0
    pid: int = 0
    host: str = ""
    udp_port: int = 0
    baudrate: int | None = None
    timeout_s: int | None = None


#: WLED's realtime timeout byte (kno.wled.ge/interfaces/udp-realtime): seconds, 255 "never".
WLED_TIMEOUT_RANGE = (0, 255)


def _udp_options(url: str, query: str) -> int | None:
    """The ``timeout`` of a ``udp://`` URL's options (``?timeout=S``), else ``None``; any other option, or a
    timeout that is not a whole number of seconds in :data:`WLED_TIMEOUT_RANGE`, is an ``InputError``."""
    if not query:
        return None
    low, high = WLED_TIMEOUT_RANGE
    match = re.fullmatch(r"timeout=(\d{1,3})", query)
    if match is None or not low <= int(match[1]) <= high:
        raise InputError(f"backlight URL {url!r}: udp:// takes one option, ?timeout=S, WLED's realtime timeout in "
                         f"whole seconds {low} … {high} (255: never), not ?{query}")
    return int(match[1])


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
        address, _, query = rest.partition("?")
        match = _HOST_PORT.match(address)
        if match is None or not 0 < int(match["port"]) < 65536:
            raise InputError(f"backlight URL {url!r}: expected udp://host:port with a port in 1…65535 (WLED 21324, "
                             "DDP 4048, TPM2.NET 65506)")
        return TransportAddress(url, "udp", host=match["host"].strip("[]"), udp_port=int(match["port"]),
                                timeout_s=_udp_options(url, query))
    raise InputError(f"backlight URL {url!r}: unknown scheme {scheme!r} (serial, loop, socket, rfc2217, udp, usb, "
                     "virtual)")
