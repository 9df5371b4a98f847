"""LED controllers on the network: WLED's realtime UDP (DRGB, DNRGB), DDP, TPM2.NET and E1.31, over UDP.

WLED and Hyperion setups drive their LEDs over UDP. Each protocol here is an 8-bit
:class:`~hwdisplay.drivers.backlight.protocol.Protocol` (R = G = B = level, dithered across frames as for Adalight and
TPM2) whose frame is a list of datagrams, split as the protocol specifies:

| protocol | port | packet | LEDs per packet |
| --- | --- | --- | --- |
| ``drgb`` | 21324 | ``2``, timeout, R G B … | 490 (a longer frame: DNRGB packets) |
| ``dnrgb`` | 21324 | ``4``, timeout, start index (hi, lo), R G B … | 489 |
| ``ddp`` | 4048 | 10-byte header (flags, seq, type, id, offset, length), R G B … | 480 |
| ``tpm2net`` | 65506 | ``0x9C 0xDA``, size (hi, lo), packet number, packets, R G B …, ``0x36`` | 170 |
| ``e131`` | 5568 | 126-byte root, framing and DMP layers (universe 1, 2, …), R G B … | 170 (a universe) |

The documents: WLED's "UDP Realtime" (kno.wled.ge/interfaces/udp-realtime) for DRGB and DNRGB, the
Distributed Display Protocol (3waylabs.com/ddp), the TPM2.NET protocol (tpm2 over UDP, port 65506, as
WLED and Hyperion receive and send it) and ANSI E1.31-2016 (sACN: DMX512 data over UDP, sent unicast).

A frame's bytes are :class:`Datagrams`: a ``bytes`` (the driver counts and records them as any protocol's)
that keeps its packet boundaries, which :class:`UdpTransport` sends one datagram each. UDP is connectionless:
nothing answers, a write never waits longer than the write timeout, and a send error is a
:class:`~hwdisplay.errors.DeviceError` naming the address. :func:`check_pairing` refuses a UDP protocol on a
byte-stream URL and a serial protocol on ``udp://``.
"""

from __future__ import annotations

import math
import socket
import struct
import time
from collections.abc import Iterable

import numpy as np
from hwdisplay.drivers.backlight.address import parse_transport_url
from hwdisplay.drivers.backlight.protocol import KEEPALIVE_MS, NETWORK_PROTOCOLS, _EightBitProtocol
from hwdisplay.drivers.backlight.transport_base import Transport, TransportLost, TransportTimeout

from hwdisplay.errors import DeviceError, InputError

DEFAULT_PORTS = {"drgb": 21324, "dnrgb": 21324, "ddp": 4048, "tpm2net": 65506, "e131": 5568}
"""Each protocol's customary UDP port (WLED's realtime port, DDP's, TPM2.NET's, sACN's)."""

WLED_DRGB, WLED_DNRGB = 2, 4  # byte 0 of a WLED realtime packet
DRGB_MAX_LEDS = 490
DNRGB_LEDS_PER_PACKET = 489
WLED_MAX_TIMEOUT_S = 254  # 255 means "stay in realtime mode": never sent

DDP_HEADER = struct.Struct(">BBBBIH")  # flags, sequence, data type, destination id, data offset, data length
DDP_VERSION_1 = 0x40  # flags bits 7-6: version 1
DDP_PUSH = 0x01  # flags bit 0: show the data (on a frame's last packet)
DDP_TYPE_RGB8 = 0x0B  # data type: C=0, R=0, TTT=001 (RGB), SSS=011 (8 bits per element)
DDP_ID_DISPLAY = 1  # destination id: the default output device
DDP_LEDS_PER_PACKET = 480  # 1440 data bytes

TPM2NET_START, TPM2NET_DATA, TPM2NET_END = 0x9C, 0xDA, 0x36
TPM2NET_LEDS_PER_PACKET = 170  # 510 bytes, one DMX universe: every packet but the last is this size

# E1.31-2016: root layer (preamble 0x0010, postamble 0, ACN identifier, flags+length, vector, CID), framing
# layer (flags+length, vector, source name, priority, sync address, sequence, options, universe), DMP layer
# (flags+length, vector, address and data type, first address, increment, property count, start code)
E131_ROOT = struct.Struct(">HH12sHI16s")
E131_FRAMING = struct.Struct(">HI64sBHBBH")
E131_DMP = struct.Struct(">HBBHHHB")
E131_ACN_ID = b"ASC-E1.17\x00\x00\x00"
E131_VECTOR_ROOT_DATA, E131_VECTOR_DATA_PACKET, E131_VECTOR_DMP_SET_PROPERTY = 0x00000004, 0x00000002, 0x02
E131_FLAGS = 0x7000  # the top 4 bits of each layer's flags-and-length field
E131_PRIORITY = 100  # the default
E131_LEDS_PER_UNIVERSE = 170  # 510 of a universe's 512 slots
E131_CID = bytes.fromhex("8c0f5a1e6b3d4e2f9a7c1b2d3e4f5a6b")  # this source's fixed component id (any UUID)
E131_SOURCE = "hwdisplay"


class Datagrams(bytes):
    """The bytes of one frame, concatenated, with the datagrams they are sent as (``packets``)."""

    packets: tuple[bytes, ...]

    def __new__(cls, packets: Iterable[bytes]) -> Datagrams:
        packets = tuple(bytes(p) for p in packets)
        self = super().__new__(cls, b"".join(packets))
        self.packets = packets
        return self


class _NetworkProtocol(_EightBitProtocol):
    """An 8-bit protocol whose frame is split into datagrams by :meth:`_packets`."""

    def _packets(self, rgb: bytes) -> list[bytes]:
        """The datagrams carrying ``rgb`` (R G B per LED, in wire order)."""
        raise NotImplementedError

    def frame(self, levels: np.ndarray, seq: int, latch: bool = True) -> Datagrams:
        return Datagrams(self._packets(np.repeat(self.dither(levels), 3).tobytes()))

    def blank(self, seq: int) -> Datagrams:
        self.reset_dither()
        return Datagrams(self._packets(bytes(3 * self.led_count)))


class DnrgbProtocol(_NetworkProtocol):
    """WLED realtime DNRGB: ``4``, the timeout byte, the first LED's index (16 bits, big-endian), R G B per LED;
    at most 489 LEDs per packet (WLED, "UDP Realtime").

    Parameters
    ----------
    led_count
        LEDs (1 … 4096).
    keepalive_ms
        The device's keep-alive, as for the native protocol: WLED returns to its own effects when no packet
        came for the timeout byte's seconds, which is this rounded up to whole seconds (at least 1, at most
        254: 255, "never", is not used). The host re-sends the last frame every quarter of it.
    timeout_s
        The timeout byte itself (``udp://HOST:PORT?timeout=S``): whole seconds 0 … 255 (WLED: 0 leaves realtime
        mode at once, 255 never), in place of the one ``keepalive_ms`` gives; the host re-sends the last frame
        every quarter of it (of ``keepalive_ms``'s, for 0 and 255).
    """

    name = "dnrgb"

    def __init__(self, led_count: int, keepalive_ms: int = KEEPALIVE_MS, timeout_s: int | None = None):
        super().__init__(led_count)
        if isinstance(keepalive_ms, bool) or not isinstance(keepalive_ms, int | float) or not keepalive_ms > 0:
            raise ValueError(f"WLED keepalive_ms {keepalive_ms!r}: must be a positive number of milliseconds")
        if timeout_s is not None and (isinstance(timeout_s, bool) or not isinstance(timeout_s, int)
                                      or not 0 <= timeout_s <= 255):
            raise ValueError(f"WLED timeout_s {timeout_s!r}: must be whole seconds 0 … 255")
        derived = min(WLED_MAX_TIMEOUT_S, max(1, math.ceil(keepalive_ms / 1000)))
        self.timeout_s = derived if timeout_s is None else timeout_s
        self.keepalive_interval_s = (self.timeout_s if 0 < self.timeout_s <= WLED_MAX_TIMEOUT_S else derived) / 4

    def _packets(self, rgb: bytes) -> list[bytes]:
        step = DNRGB_LEDS_PER_PACKET
        return [bytes((WLED_DNRGB, self.timeout_s)) + struct.pack(">H", start) + rgb[3 * start:3 * (start + step)]
                for start in range(0, self.led_count, step)]


class DrgbProtocol(DnrgbProtocol):
    """WLED realtime DRGB: ``2``, the timeout byte, R G B per LED from the first; it carries at most 490 LEDs,
    so a longer frame goes as DNRGB packets of 489 LEDs (WLED, "UDP Realtime")."""

    name = "drgb"

    def _packets(self, rgb: bytes) -> list[bytes]:
        if self.led_count > DRGB_MAX_LEDS:
            return super()._packets(rgb)
        return [bytes((WLED_DRGB, self.timeout_s)) + rgb]


class DdpProtocol(_NetworkProtocol):
    """DDP (Distributed Display Protocol, 3waylabs.com/ddp): per packet a 10-byte big-endian header (flags:
    version 1, push on the frame's last packet; sequence 1 … 15, per packet; data type RGB 8 bits;
    destination id 1, the default output device; the data's byte offset in the frame; its length) and at
    most 1440 data bytes (480 LEDs)."""

    name = "ddp"

    def __init__(self, led_count: int):
        super().__init__(led_count)
        self._sequence = 0

    def _next_sequence(self) -> int:
        self._sequence = self._sequence % 15 + 1  # 0 means "not used"
        return self._sequence

    def _packets(self, rgb: bytes) -> list[bytes]:
        size = 3 * DDP_LEDS_PER_PACKET
        out = []
        for offset in range(0, len(rgb), size):
            data = rgb[offset:offset + size]
            flags = DDP_VERSION_1 | (DDP_PUSH if offset + size >= len(rgb) else 0)
            out.append(DDP_HEADER.pack(flags, self._next_sequence(), DDP_TYPE_RGB8, DDP_ID_DISPLAY, offset,
                                       len(data)) + data)
        return out


class Tpm2NetProtocol(_NetworkProtocol):
    """TPM2.NET: per packet ``0x9C``, ``0xDA`` (data frame), its data size (16 bits, big-endian), its number
    (1 …), the frame's number of packets, the data, ``0x36``; 170 LEDs per packet (the size a receiver such as
    WLED takes for every packet but the last, to place the later packets)."""

    name = "tpm2net"

    def _packets(self, rgb: bytes) -> list[bytes]:
        size = 3 * TPM2NET_LEDS_PER_PACKET
        chunks = [rgb[i:i + size] for i in range(0, len(rgb), size)]
        return [bytes((TPM2NET_START, TPM2NET_DATA)) + struct.pack(">HBB", len(chunk), number, len(chunks)) + chunk
                + bytes((TPM2NET_END,)) for number, chunk in enumerate(chunks, 1)]


class E131Protocol(_NetworkProtocol):
    """E1.31 (sACN, ANSI E1.31-2016) data packets sent unicast to the controller: 170 LEDs (510 slots) per
    universe, universes 1, 2, … (WLED's default start universe); per packet a root layer (vector
    VECTOR_ROOT_E131_DATA, this source's CID), a framing layer (VECTOR_E131_DATA_PACKET, source name, priority
    100, the frame's sequence number, the universe) and a DMP layer (VECTOR_DMP_SET_PROPERTY, address and data
    type 0xA1, first address 0, increment 1, property count 1 + slots, start code 0, the slots); each layer's
    flags-and-length field is 0x7 in the top bits and the bytes from it to the packet's end."""

    name = "e131"

    def __init__(self, led_count: int):
        super().__init__(led_count)
        self._sequence = 0

    def _packets(self, rgb: bytes) -> list[bytes]:
        self._sequence = (self._sequence + 1) & 0xFF  # one per frame: each universe's sequence runs on by one
        size = 3 * E131_LEDS_PER_UNIVERSE
        out = []
        for universe, start in enumerate(range(0, len(rgb), size), 1):
            slots = rgb[start:start + size]
            total = E131_ROOT.size + E131_FRAMING.size + E131_DMP.size + len(slots)
            root = E131_ROOT.pack(0x0010, 0, E131_ACN_ID, E131_FLAGS | (total - 16), E131_VECTOR_ROOT_DATA, E131_CID)
            framing = E131_FRAMING.pack(E131_FLAGS | (total - E131_ROOT.size), E131_VECTOR_DATA_PACKET,
                                        E131_SOURCE.encode(), E131_PRIORITY, 0, self._sequence, 0, universe)
            dmp = E131_DMP.pack(E131_FLAGS | (total - E131_ROOT.size - E131_FRAMING.size),
                                E131_VECTOR_DMP_SET_PROPERTY, 0xA1, 0, 1, 1 + len(slots), 0)
            out.append(root + framing + dmp + slots)
        return out


CLASSES = {"drgb": DrgbProtocol, "dnrgb": DnrgbProtocol, "ddp": DdpProtocol, "tpm2net": Tpm2NetProtocol,
           "e131": E131Protocol}


def make_network_protocol(name: str, led_count: int, url: str | None = None) -> _NetworkProtocol:
    """The encoder of UDP protocol ``name`` for ``led_count`` LEDs, with the WLED timeout byte ``url`` names
    (``udp://HOST:PORT?timeout=S``, :func:`~hwdisplay.drivers.backlight.address.parse_transport_url`).

    Raises
    ------
    InputError
        A ``timeout`` on the URL of a protocol without WLED's timeout byte (not ``drgb`` or ``dnrgb``).
    """
    timeout = _wled_timeout(name, url)
    return CLASSES[name](led_count) if timeout is None else CLASSES[name](led_count, timeout_s=timeout)


def _wled_timeout(protocol: str, url: str | None) -> int | None:
    """The ``?timeout=S`` of a ``udp://`` ``url`` (``None`` without one, or for another URL), refused for a
    ``protocol`` without WLED's timeout byte."""
    address = None if url is None else parse_transport_url(url)
    if address is None or address.timeout_s is None:
        return None
    if not issubclass(CLASSES[protocol], DnrgbProtocol):
        raise InputError(f"backlight URL {url!r}: option timeout is WLED's realtime timeout byte (protocols drgb, "
                         f"dnrgb); protocol {protocol!r} has none")
    return address.timeout_s


def check_pairing(protocol: str, url: str) -> None:
    """Refuse a protocol on a transport that cannot carry it: the UDP protocols (``NETWORK_PROTOCOLS``) need a
    ``udp://`` URL, and a ``udp://`` URL carries only them (``virtual`` takes any), its ``?timeout=S`` only
    WLED's (``drgb``, ``dnrgb``).

    Raises
    ------
    InputError
        Naming the protocol and the URL (which must parse,
        :func:`~hwdisplay.drivers.backlight.transport.parse_transport_url`).
    """
    kind = parse_transport_url(url).kind
    if kind == "virtual":
        return
    if protocol in NETWORK_PROTOCOLS and kind != "udp":
        raise InputError(f"backlight protocol {protocol!r} is sent over UDP: the URL must be udp://HOST:PORT "
                         f"(port {DEFAULT_PORTS[protocol]} by custom), not {url!r}")
    if kind == "udp" and protocol not in NETWORK_PROTOCOLS:
        raise InputError(f"backlight URL {url!r} is UDP: the protocol must be one of {', '.join(NETWORK_PROTOCOLS)}, "
                         f"not {protocol!r}")
    if kind == "udp":
        _wled_timeout(protocol, url)


class UdpTransport(Transport):
    """Datagrams to a host and port: each write of :class:`Datagrams` sends its packets, of other bytes one
    datagram. Connectionless: nothing is read back (``replies`` False, ``read`` waits its timeout and returns
    nothing), ICMP errors of earlier datagrams are not reported, a write waits at most ``write_timeout`` for
    room in the socket's buffer.
    """

    replies = False

    def __init__(self, url: str, host: str, port: int, *, write_timeout: float = 0.5, read_timeout: float = 0.01):
        self.url = url
        self.host, self.port = host, int(port)
        self.write_timeout, self.read_timeout = write_timeout, read_timeout
        self._socket: socket.socket | None = None
        self._address: tuple = ()
        self._open()

    def _open(self) -> None:
        try:
            family, kind, proto, _, address = socket.getaddrinfo(self.host, self.port, type=socket.SOCK_DGRAM)[0]
        except (socket.gaierror, UnicodeError) as error:
            raise DeviceError(f"backlight {self.url}: cannot resolve {self.host} ({error})") from None
        sock = socket.socket(family, kind, proto)
        if family == socket.AF_INET:
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_BROADCAST, 1)  # a broadcast address reaches every WLED
        sock.settimeout(self.write_timeout)
        self._socket, self._address = sock, address

    def write(self, data: bytes) -> None:
        if self._socket is None:
            raise TransportLost(f"backlight {self.url} is closed")
        for packet in getattr(data, "packets", None) or (bytes(data),):
            try:
                self._socket.sendto(packet, self._address)
            except TimeoutError:
                raise TransportTimeout(f"backlight {self.url}: no room to send to {self.describe()} within "
                                       f"{self.write_timeout} s") from None
            except OSError as error:
                raise TransportLost(f"backlight {self.url}: cannot send to {self.describe()} ({error})") from None

    def read(self, max_bytes: int = 4096) -> bytes:
        if self._socket is None:
            raise TransportLost(f"backlight {self.url} is closed")
        time.sleep(self.read_timeout)
        return b""

    def close(self) -> None:
        sock, self._socket = self._socket, None
        if sock is not None:
            sock.close()

    def reopen(self) -> None:
        self.close()
        self._open()

    def describe(self) -> str:
        host = f"[{self.host}]" if ":" in self.host else self.host
        return f"UDP {host}:{self.port}"
