"""Host side of the LED backlight wire protocols (PROTOCOL.md): packet encoders and the native reply parser.

`make_protocol(name, led_count)` gives a `Protocol` that turns a frame of 16-bit linear levels into the bytes
to write: `native` (16-bit, seq, CRC, ACK, latch, keep-alive) or the 8-bit `adalight` and `tpm2`, which the
host dithers across frames (per-LED temporal error diffusion, state kept in the instance). `ReplyParser` reads
the native device's ACK and INFO packets from the byte stream, resyncing on garbage.
"""

from __future__ import annotations

import binascii
import struct
from dataclasses import dataclass

import numpy as np

SERIAL_PROTOCOLS = ("native", "adalight", "tpm2")  # byte streams: serial, socket://, USB
NETWORK_PROTOCOLS = ("ddp", "drgb", "dnrgb", "tpm2net", "e131")  # UDP datagrams (drivers/backlight/network.py)
PROTOCOLS = SERIAL_PROTOCOLS + NETWORK_PROTOCOLS
MAX_LEDS = 4096

# native packets
SYNC = b"\xa5\x5a"
HEADER_SIZE = 7  # sync, type, seq, N
MAX_PAYLOAD = 3 + 2 * MAX_LEDS  # a FRAME of 4096 LEDs
TYPE_FRAME, TYPE_LATCH, TYPE_KEEPALIVE, TYPE_BLANK, TYPE_HELLO = 0x01, 0x02, 0x03, 0x04, 0x05
TYPE_ACK, TYPE_INFO = 0x80, 0x81
LATCH_NOW = 0x01  # FRAME flags bit 0
VERSION = 1
KEEPALIVE_MS = 500  # the device's default
ACK_TIMEOUT_S = 0.1  # the host's default
MAX_RESENDS = 3

# ACK status
OK, BAD_CRC, BAD_LENGTH, BAD_TYPE, LED_COUNT, STALE = range(6)
STATUS_NAMES = {OK: "OK", BAD_CRC: "BAD_CRC", BAD_LENGTH: "BAD_LENGTH", BAD_TYPE: "BAD_TYPE",
                LED_COUNT: "LED_COUNT", STALE: "STALE"}

_HEADER = struct.Struct("<2sBHH")  # sync, type, seq, N
_INFO = struct.Struct("<HBBH")  # led_count, level_bits, version, keepalive_ms
_REPLY_PAYLOAD = {TYPE_ACK: 1, TYPE_INFO: _INFO.size}


def crc16_ccitt(data: bytes) -> int:
    """CRC-16/CCITT-FALSE (poly 0x1021, init 0xFFFF, not reflected, xorout 0) of `data`."""
    return binascii.crc_hqx(data, 0xFFFF)


def encode_packet(ptype: int, seq: int, payload: bytes = b"") -> bytes:
    """One native packet: sync, type, seq (taken modulo 2**16), N, payload, CRC of type … payload."""
    if len(payload) > MAX_PAYLOAD:
        raise ValueError(f"native payload of {len(payload)} bytes: at most {MAX_PAYLOAD}")
    body = struct.pack("<BHH", ptype & 0xFF, seq & 0xFFFF, len(payload)) + payload
    return SYNC + body + struct.pack("<H", crc16_ccitt(body))


def _check_count(led_count: int) -> int:
    if isinstance(led_count, bool) or not isinstance(led_count, int | np.integer) or not 1 <= led_count <= MAX_LEDS:
        raise ValueError(f"LED count {led_count!r}: must be an integer from 1 to {MAX_LEDS}")
    return int(led_count)


class Protocol:
    """Encodes frames of 16-bit linear levels (uint16, shape (led_count,)) for one backlight protocol."""

    name: str = ""
    acknowledged: bool = False  # the device answers each packet with an ACK
    keepalive_interval_s: float = 1.0  # the host sends a keep-alive when it has sent nothing this long

    def __init__(self, led_count: int):
        self.led_count = _check_count(led_count)

    def _check_levels(self, levels: np.ndarray) -> np.ndarray:
        if not isinstance(levels, np.ndarray):
            raise ValueError(f"{self.name} frame: levels must be a numpy array, not {type(levels).__name__}")
        if levels.dtype != np.uint16:
            raise ValueError(f"{self.name} frame: levels must have dtype uint16, not {levels.dtype}")
        if levels.shape != (self.led_count,):
            raise ValueError(f"{self.name} frame: levels must have shape ({self.led_count},) "
                             f"(one per LED), not {levels.shape}")
        return levels

    def frame(self, levels: np.ndarray, seq: int, latch: bool = True) -> bytes:
        """The bytes of one frame; `latch` False buffers it on a native device until `latch()`."""
        raise NotImplementedError

    def latch(self, seq: int) -> bytes:
        """The bytes that show the buffered frame (b"" where frames show at once)."""
        return b""

    def keepalive(self, seq: int) -> bytes | None:
        """The keep-alive packet, or None: re-send the last frame instead."""
        return None

    def blank(self, seq: int) -> bytes:
        """The bytes that turn every LED off."""
        raise NotImplementedError

    def hello(self, seq: int) -> bytes | None:
        """The packet asking the device for INFO, or None where the protocol has no replies."""
        return None

    def resync(self) -> bytes:
        """The bytes that bring the device's parser back to looking for a frame's start, from any point inside a
        frame cut short (a write timeout, a link lost mid-frame; PROTOCOL.md, "A frame cut short"); b"" where the
        protocol's framing already rejects a cut packet (native: its CRC, its N and the 50 ms abandon)."""
        return b""

    def limit(self, max_total: float, max_per_led: float) -> None:
        """The power caps as fractions of peak, for protocols whose encoding could exceed them after the
        host's cap (nothing to do where the 16-bit levels go on the wire as they are)."""

    def __repr__(self) -> str:
        return f"{type(self).__name__}(led_count={self.led_count})"


class NativeProtocol(Protocol):
    """hwdisplay's own protocol: 16-bit levels, seq, CRC-16, ACKs, LATCH, KEEPALIVE."""

    name = "native"
    acknowledged = True

    def __init__(self, led_count: int, keepalive_ms: int = KEEPALIVE_MS):
        super().__init__(led_count)
        self.keepalive_ms = int(keepalive_ms)
        self.keepalive_interval_s = self.keepalive_ms / 4 / 1000

    def frame(self, levels: np.ndarray, seq: int, latch: bool = True) -> bytes:
        levels = self._check_levels(levels)
        payload = struct.pack("<BH", LATCH_NOW if latch else 0, self.led_count) + levels.astype("<u2").tobytes()
        return encode_packet(TYPE_FRAME, seq, payload)

    def latch(self, seq: int) -> bytes:
        return encode_packet(TYPE_LATCH, seq)

    def keepalive(self, seq: int) -> bytes | None:
        return encode_packet(TYPE_KEEPALIVE, seq)

    def blank(self, seq: int) -> bytes:
        return encode_packet(TYPE_BLANK, seq)

    def hello(self, seq: int) -> bytes | None:
        return encode_packet(TYPE_HELLO, seq)


class _EightBitProtocol(Protocol):
    """8 bits per channel, R = G = B = level, dithered across frames; no seq, no latch, no replies."""

    def __init__(self, led_count: int):
        super().__init__(led_count)
        self._error = np.zeros(self.led_count, dtype=np.int64)  # in units of 1/65535 of an 8-bit step
        self._per_led, self._total = 255, 255 * self.led_count

    def limit(self, max_total: float, max_per_led: float) -> None:
        """Keep every dithered frame within the power caps on the wire: at most ``floor(max_per_led · 255)``
        per LED and ``floor(max_total · 255 · K)`` in all (the host's 16-bit cap alone does not bound the
        8-bit frames, where every LED may round up at once)."""
        self._per_led = int(np.floor(max_per_led * 255))
        self._total = int(np.floor(max_total * 255 * self.led_count))

    def reset_dither(self) -> None:
        """Forget the carried quantisation errors."""
        self._error[:] = 0

    def dither(self, levels: np.ndarray) -> np.ndarray:
        """16-bit levels to 8 bits with per-LED temporal error diffusion (exact integer arithmetic).

        Each LED's wanted level in 8-bit steps is level × 255 / 65535; the error carried from the previous
        frame is added before rounding, and the new rounding error is carried to the next frame. The mean
        over F frames of a constant level is therefore within 0.5 / 255 / F of level / 65535. Where a frame
        would break the caps of :meth:`limit`, LEDs are clipped at the per-LED cap and, for the total, the
        ones that rounded up most step down by one; the carried error is bounded by one step.
        """
        want = self._check_levels(levels).astype(np.int64) * 255 + self._error
        out = np.clip((want + 32767) // 65535, 0, self._per_led)
        excess = int(out.sum()) - self._total
        if excess > 0:  # only rounding can do this (the 16-bit frame is capped): at most one step per LED
            rounded_up = want - out * 65535  # negative where an LED rounded up
            down = np.argsort(np.where(out > 0, rounded_up, np.iinfo(np.int64).max), kind="stable")[:excess]
            out[down] -= 1
        # at most one step carried: what a cap withheld is not made up later in a burst
        self._error = np.clip(want - out * 65535, -65535, 65535)
        return out.astype(np.uint8)

    def _rgb(self, levels: np.ndarray) -> bytes:
        return np.repeat(self.dither(levels), 3).tobytes()

    def _zeros(self) -> bytes:
        self.reset_dither()
        return bytes(3 * self.led_count)

    def frame(self, levels: np.ndarray, seq: int, latch: bool = True) -> bytes:
        return self._header() + self._rgb(levels) + self._footer()

    def blank(self, seq: int) -> bytes:
        return self._header() + self._zeros() + self._footer()

    def resync(self) -> bytes:
        """A whole frame's length of zero bytes (and the dithering errors forgotten: the frames they were carried
        for were not shown). Whatever prefix of a frame the device has, the zeros complete it as LED data (off,
        within any cap) and every zero after that is skipped while it looks for a header (no header starts with
        0x00, and a zero never completes one with a count above the frame's), so the next frame is parsed from
        its first byte."""
        return bytes(len(self._header()) + len(self._zeros()) + len(self._footer()))

    def _header(self) -> bytes:
        raise NotImplementedError

    def _footer(self) -> bytes:
        return b""


class AdalightProtocol(_EightBitProtocol):
    """'Ada', count−1 (hi, lo), hi ^ lo ^ 0x55, then R G B per LED."""

    name = "adalight"

    def _header(self) -> bytes:
        hi, lo = divmod(self.led_count - 1, 256)
        return bytes((0x41, 0x64, 0x61, hi, lo, hi ^ lo ^ 0x55))


class Tpm2Protocol(_EightBitProtocol):
    """0xC9 0xDA, size (hi, lo) = 3 × count, R G B per LED, 0x36."""

    name = "tpm2"

    def _header(self) -> bytes:
        return b"\xc9\xda" + struct.pack(">H", 3 * self.led_count)

    def _footer(self) -> bytes:
        return b"\x36"


_CLASSES = {"native": NativeProtocol, "adalight": AdalightProtocol, "tpm2": Tpm2Protocol}


def check_protocol(name: str) -> None:
    """Refuse a backlight protocol that is not one of :data:`PROTOCOLS`, naming the field ``protocol``."""
    from hwdisplay.errors import InputError

    if name not in PROTOCOLS:
        raise InputError(f"protocol must be one of {', '.join(PROTOCOLS)}, got {name!r}", field="protocol")


def make_protocol(name: str, led_count: int, url: str | None = None) -> Protocol:
    """The encoder of protocol `name` (one of PROTOCOLS) for `led_count` LEDs (1 … 4096); a UDP protocol's
    WLED timeout byte is the `?timeout=S` of its `url` where given (`network.make_network_protocol`)."""
    if name in NETWORK_PROTOCOLS:
        from hwdisplay.drivers.backlight.network import make_network_protocol  # it builds on this module

        return make_network_protocol(name, led_count, url)
    if name not in _CLASSES:
        raise ValueError(f"unknown backlight protocol {name!r}: expected one of {', '.join(PROTOCOLS)}")
    return _CLASSES[name](led_count)


@dataclass(frozen=True)
class Reply:
    """A native device's reply: an ACK (status) or an INFO (led_count, level_bits, version, keepalive_ms)."""

    kind: str  # "ack" | "info"
    seq: int
    status: int | None = None
    led_count: int | None = None
    level_bits: int | None = None
    version: int | None = None
    keepalive_ms: int | None = None

    @property
    def status_name(self) -> str | None:
        return None if self.status is None else STATUS_NAMES.get(self.status, f"status {self.status}")


class ReplyParser:
    """Incremental parser of device → host native packets.

    `feed(data)` returns the replies completed by `data`. Bytes before a sync are skipped; a packet with a bad
    CRC, an unknown type or the wrong length for its type is dropped and the scan resumes one byte after its
    sync, so a reply hidden inside garbage is still found. `skipped` counts the bytes thrown away.
    """

    def __init__(self):
        self._buf = bytearray()
        self.skipped = 0

    def feed(self, data: bytes) -> list[Reply]:
        self._buf += data
        buf = self._buf
        out: list[Reply] = []
        while True:
            start = buf.find(SYNC)
            if start < 0:  # keep a trailing A5: it may be the first half of a sync
                keep = 1 if buf[-1:] == SYNC[:1] else 0
                self.skipped += len(buf) - keep
                del buf[:len(buf) - keep]
                break
            if start:
                self.skipped += start
                del buf[:start]
            if len(buf) < HEADER_SIZE:
                break
            _, ptype, seq, n = _HEADER.unpack_from(buf)
            if _REPLY_PAYLOAD.get(ptype) != n:
                self.skipped += 1
                del buf[:1]
                continue
            total = HEADER_SIZE + n + 2
            if len(buf) < total:
                break
            (crc,) = struct.unpack_from("<H", buf, HEADER_SIZE + n)
            if crc != crc16_ccitt(bytes(buf[2:HEADER_SIZE + n])):
                self.skipped += 1
                del buf[:1]
                continue
            if ptype == TYPE_ACK:
                out.append(Reply("ack", seq, status=buf[HEADER_SIZE]))
            else:
                count, bits, version, keepalive = _INFO.unpack_from(buf, HEADER_SIZE)
                out.append(Reply("info", seq, led_count=count, level_bits=bits, version=version,
                                 keepalive_ms=keepalive))
            del buf[:total]
        return out
