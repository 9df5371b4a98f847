"""The backlight emulator: the firmware's C core on a real pty, driven with pyserial and protocol.py's packets."""

import struct
import time

import numpy as np
import pytest
import serial
from hwdisplay.drivers.backlight import emulator as emu_module
from hwdisplay.drivers.backlight.emulator import Core, DeviceEmulator, build_core
from hwdisplay.drivers.backlight.protocol import (
    BAD_CRC,
    BAD_LENGTH,
    BAD_TYPE,
    LED_COUNT,
    OK,
    STALE,
    TYPE_FRAME,
    Reply,
    ReplyParser,
    encode_packet,
    make_protocol,
)

from hwdisplay.errors import DeviceError

N = 16
RNG = np.random.default_rng(7)


class Host:
    """The host end: a pyserial port on the emulator's path, native packets, parsed replies."""

    def __init__(self, path: str, led_count: int = N):
        self.port = serial.Serial(path, timeout=0.05)
        self.protocol = make_protocol("native", led_count)
        self.parser = ReplyParser()
        self.replies: list[Reply] = []

    def send(self, packet: bytes, replies: int = 1, timeout: float = 3.0) -> list[Reply]:
        """Write packet and wait for `replies` more replies (returned)."""
        start = len(self.replies)
        self.port.write(packet)
        deadline = time.monotonic() + timeout
        while len(self.replies) < start + replies and time.monotonic() < deadline:
            self.replies += self.parser.feed(self.port.read(max(1, self.port.in_waiting)))
        got = self.replies[start:]
        assert len(got) >= replies, f"{len(got)} of {replies} replies to {packet[:8].hex()}"
        return got

    def frame(self, levels, seq, latch=True) -> Reply:
        return self.send(self.protocol.frame(levels, seq, latch))[0]

    def close(self):
        self.port.close()


@pytest.fixture
def device(tmp_path):
    with DeviceEmulator(N, directory=tmp_path) as emulator:
        yield emulator


@pytest.fixture
def host(device):
    h = Host(device.path)
    yield h
    h.close()


def levels(n=N):
    return RNG.integers(0, 65536, n, dtype=np.uint16)


def test_frames_are_shown_in_order_with_exact_levels(device, host):
    assert device.blanked and not device.levels.any()  # blank at power-up
    sent = [levels() for _ in range(6)]
    for seq, lv in enumerate(sent, start=1):
        assert host.frame(lv, seq) == Reply("ack", seq, status=OK)
    assert device.wait_frames(6)
    assert [f.seq for f in device.frames] == [1, 2, 3, 4, 5, 6]
    for shown, lv in zip(device.frames, sent, strict=True):
        assert (shown.levels == lv).all()
    assert (device.levels == sent[-1]).all() and not device.blanked
    assert device.counters()["frames_shown"] == 6


def test_back_to_back_frames_without_waiting(device, host):
    sent = [levels() for _ in range(20)]
    host.port.write(b"".join(host.protocol.frame(lv, seq) for seq, lv in enumerate(sent, start=100)))
    assert device.wait_frames(20)
    assert [f.seq for f in device.frames] == list(range(100, 120))
    assert all((f.levels == lv).all() for f, lv in zip(device.frames, sent, strict=True))


def test_latch_shows_the_buffered_frame(device, host):
    first, second = levels(), levels()
    assert host.frame(first, 1).status == OK
    assert host.frame(second, 2, latch=False).status == OK
    assert device.wait_for(lambda: device.pending)
    assert len(device.frames) == 1 and (device.levels == first).all()  # buffered, not shown
    assert host.send(host.protocol.latch(3))[0] == Reply("ack", 3, status=OK)
    assert device.wait_frames(2)
    assert device.frames[-1].seq == 2 and (device.levels == second).all() and not device.pending
    host.send(host.protocol.latch(4))  # nothing buffered: nothing changes
    assert len(device.frames) == 2


def test_hello_answers_info(device, host):
    ack, info = host.send(host.protocol.hello(42), replies=2)
    assert ack == Reply("ack", 42, status=OK)
    assert info == Reply("info", 42, led_count=N, level_bits=16, version=1, keepalive_ms=500)


def test_wrong_led_count_is_refused(device, host):
    wrong = make_protocol("native", N + 1).frame(levels(N + 1), 1)
    assert host.send(wrong)[0] == Reply("ack", 1, status=LED_COUNT)
    assert device.frames == [] and device.blanked


def test_a_corrupted_byte_is_bad_crc_and_nothing_is_shown(device, host):
    packet = bytearray(host.protocol.frame(levels(), 5))
    packet[20] ^= 0x10
    assert host.send(bytes(packet))[0] == Reply("ack", 5, status=BAD_CRC)
    assert device.frames == [] and device.counters()["bad_crc"] == 1
    assert host.frame(levels(), 6).status == OK  # the next packet is fine


def test_stale_seq_is_dropped(device, host):
    assert host.frame(levels(), 10).status == OK
    assert host.frame(levels(), 10).status == STALE  # a duplicate
    assert host.frame(levels(), 9).status == STALE  # older
    assert host.frame(levels(), 11).status == OK
    assert [f.seq for f in device.frames] == [10, 11]
    assert device.counters()["stale"] == 2


def test_blank_and_bad_packets(device, host):
    host.frame(levels(), 1)
    assert host.send(host.protocol.blank(2))[0].status == OK
    assert device.wait_for(lambda: device.blanked) and not device.levels.any()
    assert device.blanks[-1].reason == "blank"
    assert host.send(encode_packet(0x42, 3))[0] == Reply("ack", 3, status=BAD_TYPE)
    assert host.send(encode_packet(0x02, 4, b"\x00"))[0] == Reply("ack", 4, status=BAD_LENGTH)  # LATCH with a payload
    assert host.send(b"\xa5\x5a\x01\x05\x00\xff\xff")[0] == Reply("ack", 5, status=BAD_LENGTH)  # N > 8195


def test_leds_blank_when_the_host_goes_silent(tmp_path):
    with DeviceEmulator(N, keepalive_ms=100, directory=tmp_path) as device:
        host = Host(device.path)
        host.frame(levels(), 1)
        assert device.wait_for(lambda: device.blanked, timeout=5)  # nothing sent for 100 ms
        assert device.blanks[-1].reason == "timeout" and not device.levels.any()
        assert device.counters()["timeout_blanks"] == 1
        lv = levels()
        assert host.frame(lv, 2).status == OK  # the next frame lights it again
        assert device.wait_for(lambda: not device.blanked) and (device.levels == lv).all()
        host.close()


def test_unplug_fails_host_io_and_replug_gives_a_blank_device_at_the_same_path(device, host):
    host.frame(levels(), 7)
    path = device.path
    device.unplug()
    with pytest.raises(serial.SerialException):
        host.port.write(host.protocol.keepalive(8))
        host.port.read(10)
    host.close()
    with pytest.raises(serial.SerialException):
        serial.Serial(path)
    device.replug()
    assert device.path == path and device.blanked and not device.levels.any()
    again = Host(path)
    lv = levels()
    assert again.frame(lv, 1).status == OK  # a power-cycled device has no last seq: 1 is not stale
    assert device.wait_frames(2) and (device.levels == lv).all() and device.frames[-1].seq == 1
    again.close()


def test_corrupted_and_dropped_bytes_never_show_a_wrong_frame(device, host):
    device.faults.corrupt = 0.002
    device.faults.drop = 0.002
    sent, total = {}, 0
    for seq in range(1, 61):
        sent[seq] = levels()
        total += host.port.write(host.protocol.frame(sent[seq], seq))
    assert device.wait_for(lambda: device.bytes_received == total)
    counters = device.counters()
    assert counters["bad_crc"] + counters["abandoned"] > 0 and 0 < len(device.frames) < 60
    assert all((f.levels == sent[f.seq]).all() for f in device.frames)
    seqs = [f.seq for f in device.frames]
    assert seqs == sorted(seqs)


def test_delayed_bytes_and_lost_replies(device, host):
    device.faults.delay_s = 0.03
    assert host.frame(levels(), 1).status == OK
    device.faults.delay_s = 0.0
    device.faults.drop_reply = 1.0
    host.port.write(host.protocol.frame(levels(), 2))
    assert device.wait_frames(2)
    time.sleep(0.05)
    assert host.parser.feed(host.port.read(100)) == []  # shown, but the ACK was lost


# --- the C core directly, through ctypes ---------------------------------------------------------------------

def feed_bytewise(core: Core, data: bytes, now_ms: int = 0) -> list[Reply]:
    parser = ReplyParser()
    return [r for i in range(len(data)) for r in parser.feed(core.feed(data[i:i + 1], now_ms))]


def test_core_byte_by_byte_with_garbage_and_resync():
    shown = []
    core = Core(3, on_show=lambda lv, seq, event: shown.append((lv.tolist(), seq, event)))
    p = make_protocol("native", 3)
    a, b = np.array([1, 2, 3], np.uint16), np.array([4, 5, 65535], np.uint16)
    lost = bytearray(p.frame(a, 1))
    del lost[12]  # a level byte lost in transit: the packet swallows the next one's start, fails its CRC ...
    garbage = b"\x00\xff\xa5Ada\n" + b"\xa5\x5a\x01\x00\x00\xff\xff"  # a false sync with N > 8195
    stream = garbage + bytes(lost) + p.frame(b, 2) + b"\xa5" + p.frame(a, 3, latch=False)
    replies = feed_bytewise(core, stream)
    # ... and the rescan finds the next packet inside it
    assert [(r.seq, r.status) for r in replies if r.status != OK] == [(0, BAD_LENGTH), (1, BAD_CRC)]
    assert [(r.seq, r.status) for r in replies if r.status == OK] == [(2, OK), (3, OK)]
    assert shown == [([4, 5, 65535], 2, "frame")] and core.has_pending
    assert core.feed(p.latch(4), 0) and shown[-1] == ([1, 2, 3], 3, "frame")
    counters = core.counters()
    assert counters["bad_crc"] == 1 and counters["frames_shown"] == 2 and counters["skipped"] > 0


def test_core_keepalive_and_interbyte_timeouts_on_its_own_clock():
    events = []
    core = Core(2, keepalive_ms=500, on_show=lambda lv, seq, event: events.append(event))
    p = make_protocol("native", 2)
    assert core.blank and not core.tick(10_000)  # blank at power-up; no timer before the first packet
    core.feed(p.frame(np.array([9, 9], np.uint16), 1), 1000)
    assert not core.tick(1499) and not core.blank
    core.feed(p.keepalive(2), 1400)  # resets the timer
    assert not core.tick(1899) and core.tick(1900) and core.blank and events == ["frame", "timeout"]
    assert not core.tick(5000)  # stays blank, one timeout
    # a packet stalled for more than 50 ms is abandoned, unanswered
    packet = p.frame(np.array([7, 8], np.uint16), 3)
    assert core.feed(packet[:6], 6000) == b""
    assert core.feed(packet[6:], 6051) == b"" and core.counters()["abandoned"] == 1
    assert core.blank
    assert ReplyParser().feed(core.feed(packet, 6100)) == [Reply("ack", 3, status=OK)]
    assert core.shown.tolist() == [7, 8]
    # a false sync in line noise, with a FRAME type and a plausible N, holds the parser until the
    # inter-byte timeout, unless its led_count field disagrees with N (then it is refused at once)
    noise = b"\xa5\x5a\x01\x07\x00\x07\x00\x00\x02\x00"  # FRAME, N = 7 = 3 + 2 * 2: consistent
    assert core.feed(noise + p.frame(np.array([1, 1], np.uint16), 4)[:4], 7000) == b""
    assert ReplyParser().feed(core.feed(p.frame(np.array([2, 2], np.uint16), 5), 7100))[0].status == OK
    assert core.shown.tolist() == [2, 2] and core.counters()["abandoned"] == 2


def test_core_refuses_a_corrupt_length_at_the_header_and_keeps_the_leds_lit():
    """One flipped bit in a FRAME's N (67 -> 4163 for 32 LEDs) is refused as soon as the led_count field is
    in, instead of buffering 4 KB behind it: the next frames show at once and the keep-alive never blanks."""
    shown = []
    core = Core(32, keepalive_ms=500, on_show=lambda lv, seq, event: shown.append((seq, event)))
    p = make_protocol("native", 32)
    frame = np.full(32, 1000, np.uint16)
    core.feed(p.frame(frame, 1), 0)
    bad = bytearray(p.frame(frame, 2))
    bad[6] ^= 0x10  # N's high byte: 67 + 4096
    assert struct.unpack_from("<H", bad, 5)[0] == 4163
    replies = []
    for k, t in enumerate(range(16, 1000, 16)):  # 60 Hz traffic after the corrupt packet
        data = bytes(bad) if k == 0 else p.frame(frame + k, 2 + k)
        replies += ReplyParser().feed(core.feed(data, t))
        core.tick(t)
    assert replies[0] == Reply("ack", 2, status=BAD_LENGTH)
    assert all(r.status == OK for r in replies[1:]) and len(replies) == len(range(16, 1000, 16))
    assert ("timeout" not in {e for _, e in shown}) and core.counters()["timeout_blanks"] == 0
    assert [s for s, _ in shown] == [1, *range(3, 2 + len(range(16, 1000, 16)))]
    for header, status in ((b"\xa5\x5a\x02\x09\x00\x01\x00", BAD_LENGTH),  # LATCH with a payload
                           (b"\xa5\x5a\x77\x0a\x00\x00\x10", BAD_TYPE)):  # unknown type, N = 4096
        assert ReplyParser().feed(core.feed(header, 2000)) == [Reply("ack", struct.unpack_from("<H", header, 3)[0],
                                                                      status=status)]


def test_core_seq_wraps():
    core = Core(1)
    p = make_protocol("native", 1)
    one = np.array([1], np.uint16)

    def status(seq):
        return ReplyParser().feed(core.feed(p.frame(one, seq), 0))[0].status

    assert [status(s) for s in (65534, 65535, 0, 1)] == [OK, OK, OK, OK]  # 0 is newer than 65535
    assert status(1 + 0x8000) == STALE  # half the ring away is not newer
    assert status(0x7FFF) == OK


def test_core_crc_matches_the_host():
    lib = emu_module.load_core()
    data = (emu_module.ctypes.c_uint8 * 9).from_buffer_copy(b"123456789")
    assert lib.hdrled_crc16(data, 9) == 0x29B1


def test_core_refuses_bad_counts():
    for count in (0, 4097):
        with pytest.raises(ValueError):
            Core(count)


def test_core_frame_header_matches_the_spec():
    core = Core(2)
    frame = struct.pack("<BHH", TYPE_FRAME, 1, 7) + struct.pack("<BH2H", 1, 2, 0x1234, 0xFFFF)
    assert ReplyParser().feed(core.feed(b"\xa5\x5a" + frame + bytes.fromhex("5b0b"), 0))[0].status == OK
    assert core.shown.tolist() == [0x1234, 0xFFFF]


def test_build_is_cached_and_gcc_is_required(tmp_path, monkeypatch):
    lib = build_core(tmp_path)
    assert lib.exists() and build_core(tmp_path) == lib and list(tmp_path.iterdir()) == [lib]
    monkeypatch.setattr(emu_module.shutil, "which", lambda name: None)
    with pytest.raises(DeviceError, match="gcc"):
        build_core(tmp_path / "fresh")


def test_hello_starts_a_new_session(device, host):
    lv, other = levels(), levels()
    assert host.frame(lv, 500).status == OK
    assert host.frame(other, 1).status == STALE  # same session: 1 is older than 500
    assert host.frame(other, 501, latch=False).status == OK and device.wait_for(lambda: device.pending)
    hello = host.send(host.protocol.hello(2), replies=2)
    assert [r.kind for r in hello] == ["ack", "info"] and hello[0].status == OK
    assert not device.pending and (device.levels == lv).all()  # buffered frame dropped, LEDs unchanged
    assert host.frame(other, 1).status == OK  # a restarted host's seq 1 is accepted and shown
    assert device.wait_for(lambda: (device.levels == other).all()) and device.frames[-1].seq == 1
    assert host.frame(lv, 1).status == STALE  # and the new session's seqs are checked again
