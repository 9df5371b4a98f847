"""LED backlight wire protocols (PROTOCOL.md): exact bytes, independent decoding, dithering, replies."""

import struct

import numpy as np
import pytest
from hwdisplay.drivers.backlight.protocol import (
    BAD_CRC,
    OK,
    PROTOCOLS,
    STALE,
    STATUS_NAMES,
    Reply,
    ReplyParser,
    crc16_ccitt,
    make_protocol,
)

H = bytes.fromhex
LEVELS_2 = np.array([0x1234, 0xFFFF], dtype=np.uint16)


def crc_bitwise(data: bytes) -> int:
    """CRC-16/CCITT-FALSE the slow way, independent of the module's."""
    crc = 0xFFFF
    for byte in data:
        crc ^= byte << 8
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1021) & 0xFFFF if crc & 0x8000 else (crc << 1) & 0xFFFF
    return crc


def decode_native(packet: bytes) -> tuple[int, int, bytes]:
    """(type, seq, payload) of one native packet, checking sync, N and CRC with struct."""
    sync, ptype, seq, n = struct.unpack_from("<HBHH", packet)
    assert sync == 0x5AA5 and len(packet) == 7 + n + 2
    (crc,) = struct.unpack_from("<H", packet, 7 + n)
    assert crc == crc_bitwise(packet[2:7 + n])
    return ptype, seq, packet[7:7 + n]


def test_crc_check_value():
    assert crc16_ccitt(b"123456789") == 0x29B1 == crc_bitwise(b"123456789")
    assert crc16_ccitt(b"") == 0xFFFF


def test_native_example_of_protocol_md():
    # FRAME, seq 1, LATCH_NOW, 2 LEDs at 0x1234 and 0xFFFF: N = 7, CRC of bytes 2…13 = 0x0B5B
    packet = make_protocol("native", 2).frame(LEVELS_2, 1)
    assert packet == H("a55a 01 0100 0700 01 0200 3412 ffff 5b0b")
    assert crc_bitwise(packet[2:14]) == 0x0B5B


def test_native_control_packets_exact_bytes():
    p = make_protocol("native", 1)
    assert p.frame(np.array([0x0102], dtype=np.uint16), 0x1234, latch=False) == H("a55a 01 3412 0500 00 0100 0201 d32d")
    assert p.latch(2) == H("a55a 02 0200 0000 e7b8")
    assert p.keepalive(3) == H("a55a 03 0300 0000 0264")
    assert p.blank(4) == H("a55a 04 0400 0000 fb52")
    assert p.hello(5) == H("a55a 05 0500 0000 1e8e")
    assert p.hello(0xFFFF) == p.hello(-1) == H("a55a 05 ffff 0000 9bb6")  # seq wraps modulo 2**16


def test_native_flags():
    p = make_protocol("native", 4)
    assert p.acknowledged and p.keepalive_interval_s == pytest.approx(0.125)
    assert p.name == "native" and p.led_count == 4


def test_native_round_trip_of_random_levels():
    rng = np.random.default_rng(1)
    for count in (1, 7, 300, 4096):
        p = make_protocol("native", count)
        levels = rng.integers(0, 65536, count, dtype=np.uint16)
        for seq, latch in ((0, True), (40000, False)):
            ptype, got_seq, payload = decode_native(p.frame(levels, seq, latch))
            flags, n = struct.unpack_from("<BH", payload)
            assert (ptype, got_seq, flags, n) == (0x01, seq, int(latch), count)
            assert list(struct.unpack_from(f"<{count}H", payload, 3)) == levels.tolist()


def test_adalight_exact_bytes():
    p = make_protocol("adalight", 2)
    # 'Ada', count-1 = 0x0001, 0x00 ^ 0x01 ^ 0x55; 0x1234 -> 4660 * 255 / 65535 = 18.13 -> 0x12
    assert p.frame(LEVELS_2, 99) == H("416461 00 01 54 121212 ffffff")
    assert make_protocol("adalight", 300).blank(0)[:6] == H("416461 01 2b 7f")
    assert p.blank(0) == H("416461 00 01 54 000000 000000")
    assert not p.acknowledged and p.keepalive_interval_s == 1.0
    assert p.latch(1) == b"" and p.keepalive(1) is None and p.hello(1) is None


def test_tpm2_exact_bytes():
    p = make_protocol("tpm2", 2)
    assert p.frame(LEVELS_2, 0) == H("c9da 0006 121212 ffffff 36")
    assert make_protocol("tpm2", 300).blank(0)[:4] == H("c9da 0384")
    assert p.blank(0) == H("c9da 0006") + bytes(6) + H("36")
    assert not p.acknowledged and p.keepalive_interval_s == 1.0
    assert p.latch(1) == b"" and p.keepalive(1) is None and p.hello(1) is None


@pytest.mark.parametrize("name, length", [("adalight", 6 + 3 * 300), ("tpm2", 4 + 3 * 300 + 1), ("native", 0)])
def test_resync_is_a_frames_length_of_zeros_and_forgets_the_dither(name, length):
    p, fresh, levels = make_protocol(name, 300), make_protocol(name, 300), np.full(300, 0x1234, np.uint16)
    p.frame(levels, 1)  # 18.13 steps: leaves errors to carry into the next frame
    assert p.resync() == bytes(length)  # native: nothing, its CRC and N reject a cut packet
    assert p.frame(levels, 2) == fresh.frame(levels, 2)  # as if the frame cut short had not been dithered


def decode_8bit(name: str, packet: bytes, count: int) -> np.ndarray:
    if name == "adalight":
        magic, hi, lo, check = struct.unpack_from(">3sBBB", packet)
        assert magic == b"Ada" and (hi << 8 | lo) == count - 1 and check == hi ^ lo ^ 0x55
        rgb, rest = packet[6:6 + 3 * count], packet[6 + 3 * count:]
    else:
        start, kind, size = struct.unpack_from(">BBH", packet)
        assert (start, kind, size) == (0xC9, 0xDA, 3 * count)
        rgb, rest = packet[4:4 + size], packet[4 + size:]
        assert rest[:1] == b"\x36"
        rest = rest[1:]
    assert rest == b""
    rgb = np.frombuffer(rgb, dtype=np.uint8).reshape(count, 3)
    assert (rgb == rgb[:, :1]).all()  # white: R = G = B
    return rgb[:, 0]


@pytest.mark.parametrize("name", ["adalight", "tpm2"])
def test_8bit_round_trip_within_one_step(name):
    rng = np.random.default_rng(2)
    count = 500
    p = make_protocol(name, count)
    for _ in range(5):
        levels = rng.integers(0, 65536, count, dtype=np.uint16)
        got = decode_8bit(name, p.frame(levels, 0), count).astype(float)
        assert np.abs(got - levels.astype(float) * 255 / 65535).max() < 1.0
    assert (decode_8bit(name, p.frame(np.array([0, 65535] * 250, dtype=np.uint16), 0), count)
            == np.array([0, 255] * 250)).all()


@pytest.mark.parametrize("name", ["adalight", "tpm2"])
def test_dithering_mean_approaches_the_16bit_level(name):
    rng = np.random.default_rng(3)
    count, frames = 256, 300
    levels = rng.integers(0, 65536, count, dtype=np.uint16)
    levels[:4] = (0, 1, 65534, 65535)
    p = make_protocol(name, count)
    total = sum(decode_8bit(name, p.frame(levels, i), count).astype(np.int64) for i in range(frames))
    error = np.abs(total / frames / 255 - levels / 65535)
    assert error.max() <= 1 / 255 / frames  # PROTOCOL.md's bound (the diffusion keeps it to half that)
    assert error.max() > 0  # the levels are not all multiples of 257: dithering is what makes the mean right


@pytest.mark.parametrize("name", ["adalight", "tpm2"])
def test_dithered_frames_keep_the_power_caps_on_the_wire(name):
    """The host's 16-bit cap at half power, dithered to 8 bits: every LED rounds the same way, so without a
    cap on the wire every other frame would draw 73,728 of the 73,440 steps allowed. Each decoded frame keeps
    both caps, and the mean over frames stays within one step of what was asked."""
    from hwdisplay.drivers.backlight.driver import power_cap

    count, frames = 576, 64
    p = make_protocol(name, count)
    p.limit(0.5, 0.5)
    rng = np.random.default_rng(5)
    asked = np.zeros(count)
    shown = np.zeros(count)
    for _ in range(frames):
        levels = power_cap(rng.uniform(0.3, 1.0, count), count, 0.5, 0.5)
        wire = decode_8bit(name, p.frame(levels, 0), count).astype(np.int64)
        assert wire.max() <= 127 and wire.sum() <= int(0.5 * 255 * count)
        asked += levels / 65535
        shown += wire / 255
    assert np.abs(shown - asked).max() / frames < 1 / 255
    flat = power_cap(np.ones(count), count, 0.5, 0.5)  # the audit's case: all LEDs at the cap
    assert all(decode_8bit(name, p.frame(flat, 0), count).sum() <= 73440 for _ in range(4))


def test_blank_resets_the_dither_state():
    p = make_protocol("adalight", 1)
    level = np.array([128], dtype=np.uint16)  # 0.5 of an 8-bit step
    first = [p.frame(level, 0)[-1] for _ in range(3)]
    p.blank(0)
    assert [p.frame(level, 0)[-1] for _ in range(3)] == first


@pytest.mark.parametrize("name", PROTOCOLS)
def test_bad_levels_are_refused_naming_the_problem(name):
    p = make_protocol(name, 4)
    with pytest.raises(ValueError, match="dtype uint16"):
        p.frame(np.zeros(4, dtype=np.float32), 0)
    with pytest.raises(ValueError, match="dtype uint16"):
        p.frame(np.zeros(4, dtype=np.uint8), 0)
    with pytest.raises(ValueError, match=r"shape \(4,\)"):
        p.frame(np.zeros(5, dtype=np.uint16), 0)
    with pytest.raises(ValueError, match=r"shape \(4,\)"):
        p.frame(np.zeros((2, 2), dtype=np.uint16), 0)
    with pytest.raises(ValueError, match="numpy array"):
        p.frame([0, 0, 0, 0], 0)


def test_bad_counts_and_names_are_refused():
    for count in (0, 4097, -1, 2.0, True):
        with pytest.raises(ValueError, match="LED count"):
            make_protocol("native", count)
    with pytest.raises(ValueError, match="unknown backlight protocol 'dmx'"):
        make_protocol("dmx", 4)
    assert make_protocol("tpm2", 4096).led_count == 4096


ACK_7_OK = H("a55a 80 0700 0100 00 d48a")
ACK_8_BAD_CRC = H("a55a 80 0800 0100 01 0cff")
INFO_9 = H("a55a 81 0900 0600 2c01 10 01 f401 2057")  # 300 LEDs, 16 bits, version 1, 500 ms


def test_reply_parser_reads_acks_and_info():
    replies = ReplyParser().feed(ACK_7_OK + ACK_8_BAD_CRC + INFO_9)
    assert replies == [Reply("ack", 7, status=OK), Reply("ack", 8, status=BAD_CRC),
                       Reply("info", 9, led_count=300, level_bits=16, version=1, keepalive_ms=500)]
    assert replies[1].status_name == "BAD_CRC" and STATUS_NAMES[STALE] == "STALE"


def test_reply_parser_split_chunks_and_garbage():
    stream = b"Ada\n\x00\xa5\xa5" + ACK_7_OK + b"\xa5\x5a\xff\xff\xff\xff" + INFO_9 + b"\x5a" + ACK_8_BAD_CRC
    for chunk in (1, 2, 3, 7, 1000):
        parser = ReplyParser()
        replies = []
        for i in range(0, len(stream), chunk):
            replies += parser.feed(stream[i:i + chunk])
        assert [(r.kind, r.seq) for r in replies] == [("ack", 7), ("info", 9), ("ack", 8)]
        assert parser.skipped > 0


def test_reply_parser_drops_a_corrupt_reply_and_keeps_the_next():
    bad = bytearray(ACK_7_OK)
    bad[7] ^= 0x04  # status byte: the CRC no longer matches
    truncated = INFO_9[:10]  # an INFO cut short, then a whole ACK: the ACK is found inside it
    parser = ReplyParser()
    assert parser.feed(bytes(bad) + truncated + ACK_8_BAD_CRC) == [Reply("ack", 8, status=BAD_CRC)]
    assert parser.feed(ACK_7_OK[:5]) == [] and parser.feed(ACK_7_OK[5:]) == [Reply("ack", 7, status=OK)]
