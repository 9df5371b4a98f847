"""The backlight driver's sender thread against the firmware core on a pty (DeviceEmulator), and 8-bit protocols
on a bare pty, decoded here."""

from __future__ import annotations

import os
import struct
import subprocess
import sys
import textwrap
import threading
from pathlib import Path

import numpy as np
import pytest
from hwdisplay.drivers.backlight.driver import BacklightDriver, IncompatibleDevice, LedCountMismatch, power_cap
from hwdisplay.drivers.backlight.emulator import DeviceEmulator
from hwdisplay.drivers.backlight.protocol import (
    HEADER_SIZE,
    SYNC,
    TYPE_FRAME,
    TYPE_HELLO,
    TYPE_INFO,
    crc16_ccitt,
    encode_packet,
    make_protocol,
)
from hwdisplay.drivers.backlight.transport import open_transport
from ptys import drain

from hwdisplay.errors import DeviceError

N = 8
ROOT = Path(__file__).resolve().parent.parent


def frames(count: int, n: int = N, seed: int = 1) -> list[np.ndarray]:
    """Distinct frames: frame i has LED 0 at level i / 1000 (so shown frames identify themselves)."""
    rng = np.random.default_rng(seed)
    out = []
    for i in range(count):
        f = rng.uniform(0.0, 0.5, n)
        f[0] = (i + 1) / 1000
        out.append(f)
    return out


def u16(levels: np.ndarray) -> np.ndarray:
    return np.rint(np.clip(levels, 0, 1) * 65535).astype(np.uint16)


@pytest.fixture
def emu():
    with DeviceEmulator(N, seed=3) as device:
        yield device


def native(device: DeviceEmulator, **kwargs) -> BacklightDriver:
    kwargs.setdefault("settle_s", 0.05)
    return BacklightDriver(open_transport(device.path), make_protocol("native", device.led_count), device.led_count,
                           **kwargs)


def shown_index(levels: np.ndarray) -> int:
    return int(round(levels[0] / 65535 * 1000)) - 1


def send_each(emu: DeviceEmulator, wanted: list[np.ndarray]):
    """Submit the frames one at a time, each flushed, until the device shows the last; the driver's stats."""
    with native(emu) as driver:
        for f in wanted:
            driver.submit(f)
            assert driver.flush(5.0)
        assert emu.wait_for(lambda: len(emu.frames) and shown_index(emu.levels) == len(wanted) - 1, 5.0)
        return driver.stats


def test_frames_arrive_in_order(emu):
    wanted = frames(30)
    with native(emu) as driver:
        assert driver.info.led_count == N and driver.info.version == 1
        for f in wanted:
            driver.submit(f)
            assert driver.flush(5.0)
        assert emu.wait_frames(30, 5.0)
        stats = driver.stats
    shown = [f.levels for f in emu.frames]
    assert [shown_index(s) for s in shown] == list(range(30))
    assert all(np.array_equal(s, u16(w)) for s, w in zip(shown, wanted, strict=True))
    assert [f.seq for f in emu.frames] == sorted(f.seq for f in emu.frames)
    assert (stats.submitted, stats.sent, stats.acknowledged, stats.dropped, stats.resent) == (30, 30, 30, 0, 0)
    assert emu.blanked and emu.blanks[-1].reason == "blank"  # close() blanked


def test_latch_shows_the_buffered_frame(emu):
    with native(emu) as driver:
        driver.submit(np.full(N, 0.5), latch=False)
        assert driver.flush(5.0)
        assert emu.wait_for(lambda: emu.pending, 5.0) and emu.blanked and not emu.frames
        driver.latch()
        assert emu.wait_frames(1, 5.0)
        assert np.array_equal(emu.levels, u16(np.full(N, 0.5)))


def test_submit_never_blocks_on_a_slow_device(emu):
    emu.faults.delay_s = 0.15  # every byte reaches the core 150 ms late: past the ACK timeout
    wanted = frames(300)
    with native(emu) as driver:
        for f in wanted:
            driver.submit(f)  # the loop outpaces the device: frames are superseded in the mailbox
        submitted_before_any_shown = len(emu.frames) < 300
        assert emu.wait_for(lambda: len(emu.frames) and shown_index(emu.levels) == 299, 10.0)
        assert driver.flush(10.0)
        stats = driver.stats
    assert submitted_before_any_shown
    assert stats.submitted == 300 and stats.superseded > 0 and stats.sent < 300
    indices = [shown_index(f.levels) for f in emu.frames]
    assert indices == sorted(indices) and indices[-1] == 299


def test_corrupted_bytes_are_re_sent_and_never_shown(emu):
    emu.faults.corrupt = 0.004  # per byte: a frame of 8 LEDs (28 bytes) is hit about one time in nine
    wanted = frames(120)
    stats = send_each(emu, wanted)
    counters = emu.counters()
    assert counters["bad_crc"] + counters["bad_length"] + counters["bad_type"] > 0
    assert stats.resent > 0 and stats.acknowledged + stats.dropped == 120
    valid = {u16(w).tobytes() for w in wanted}
    assert all(f.levels.tobytes() in valid for f in emu.frames)  # the CRC keeps corrupted levels off the LEDs
    assert np.array_equal(emu.frames[-1].levels, u16(wanted[-1]))


def test_lossy_link_drops_bytes_and_replies(emu):
    emu.faults.drop = 0.003
    emu.faults.drop_reply = 0.1
    wanted = frames(60)
    stats = send_each(emu, wanted)
    assert stats.resent > 0 and stats.acknowledged + stats.dropped == 60


def test_a_device_that_never_acknowledges_drops_after_the_retries(emu):
    with native(emu, retries=2, ack_timeout=0.03) as driver:
        emu.faults.drop_reply = 1.0
        driver.submit(np.full(N, 0.2))
        assert driver.flush(5.0)
        stats = driver.stats
    assert (stats.sent, stats.resent, stats.dropped, stats.acknowledged) == (1, 2, 1, 0)
    assert "dropped after 2 re-sends" in stats.last_error
    assert all(np.array_equal(f.levels, u16(np.full(N, 0.2))) for f in emu.frames)


def test_unplug_and_replug_mid_stream(emu):
    wanted = frames(400)
    stop = threading.Event()
    done = []

    with native(emu, settle_s=0.05) as driver:
        def feed():
            for f in wanted:
                if stop.is_set():
                    break
                driver.submit(f)
                done.append(1)
                stop.wait(0.005)

        feeder = threading.Thread(target=feed)
        feeder.start()
        try:
            assert emu.wait_frames(5, 5.0)
            emu.unplug()
            stop.wait(0.3)
            before = len(done)
            emu.replug()
            assert emu.wait_for(lambda: emu.frames and shown_index(emu.frames[-1].levels) > before + 5, 10.0)
        finally:
            stop.set()
            feeder.join()
        stats = driver.stats
    assert stats.reconnects == 1 and "lost" in (stats.last_error or "")
    assert emu.blanked
    # closed: every frame is accounted for once, the one sent as the cable went lost, none shown twice over
    closed = driver.stats
    assert closed.shown + closed.lost + closed.superseded == closed.submitted == len(done) and closed.lost >= 1
    assert closed.shown <= len({shown_index(f.levels) for f in emu.frames})


def test_no_frame_on_the_wire_exceeds_the_power_cap(emu):
    rng = np.random.default_rng(5)
    wanted = [rng.uniform(0, 1, N) for _ in range(40)] + [np.ones(N), np.full(N, 2.0)]
    per_led, total = 0.6, 0.3
    with native(emu, max_total=total, max_per_led=per_led) as driver:
        for f in wanted:
            driver.submit(f)
            assert driver.flush(5.0)
        assert emu.wait_frames(len(wanted), 5.0)
        assert driver.stats.capped > 0
    for shown in emu.frames:
        assert shown.levels.max() <= per_led * 65535 and int(shown.levels.sum()) <= total * 65535 * N
    full = emu.frames[-1].levels  # all at peak: the per-LED clip, then a uniform scale to the total
    assert len(set(full.tolist())) == 1 and int(full.sum()) > total * 65535 * N - N


def test_power_cap_arithmetic():
    levels = np.array([0.0, 0.1, 0.5, 1.0])
    assert np.array_equal(power_cap(levels, 4), u16(levels))
    clipped = power_cap(levels, 4, max_per_led=0.5)
    assert np.array_equal(clipped, [0, 6554, 32767, 32767])
    scaled = power_cap(levels, 4, max_total=0.25)  # sum 1.6 of 4 at peak: scaled by 1 / 1.6
    assert int(scaled.sum()) <= 0.25 * 65535 * 4 and np.allclose(scaled / 65535, levels / 1.6, atol=2e-5)
    assert not power_cap(np.ones(4), 4, max_total=0.0).any()
    for bad in (np.zeros(3), np.zeros((4, 1)), np.array([0, np.nan, 0, 0]), np.array([0, np.inf, 0, 0])):
        with pytest.raises(ValueError):
            power_cap(bad, 4)


def test_submit_validates_and_blanks_when_closed(emu):
    driver = native(emu)
    with pytest.raises(ValueError, match="shape"):
        driver.submit(np.zeros(N + 1))
    with pytest.raises(ValueError, match="NaN"):
        driver.submit(np.full(N, np.nan))
    driver.submit(np.full(N, 0.4))
    assert emu.wait_frames(1, 5.0) and not emu.blanked
    driver.close()
    assert emu.wait_for(lambda: emu.blanked, 5.0) and emu.blanks[-1].reason == "blank"
    driver.close()
    with pytest.raises(DeviceError, match="closed"):
        driver.submit(np.zeros(N))
    with pytest.raises(ValueError):
        BacklightDriver(open_transport("virtual"), make_protocol("native", N), N, max_total=1.5)


def test_led_count_mismatch_is_refused(emu):
    with pytest.raises(LedCountMismatch, match=rf"has {N} LEDs; the prototype's LED grid has {N + 4}"):
        BacklightDriver(open_transport(emu.path), make_protocol("native", N + 4), N + 4)


def test_a_different_device_after_replug_is_fatal_on_the_next_submit(emu):
    driver = native(emu)
    driver.submit(np.full(N, 0.1))
    assert emu.wait_frames(1, 5.0)
    emu.led_count = N + 1  # another controller on the same port
    emu.replug()
    with pytest.raises(DeviceError, match=rf"has {N + 1} LEDs"):
        for _ in range(500):
            driver.submit(np.full(N, 0.1))
            driver.flush(0.02)
    driver.close()  # the error was raised once already


def test_a_second_host_session_is_not_stale(emu):
    with native(emu) as first:
        for f in frames(40):
            first.submit(f)
            first.flush(5.0)
    last = emu.frames[-1].seq
    with native(emu) as second:  # starts its seqs at 1 again; its HELLO made the device forget the last seq
        second.submit(np.full(N, 0.7))
        assert second.flush(5.0)
        assert emu.wait_for(lambda: emu.frames and np.array_equal(emu.frames[-1].levels, u16(np.full(N, 0.7))), 5.0)
        assert emu.frames[-1].seq < last  # a restarted host's low seq is shown as it is
        assert (second.stats.acknowledged, second.stats.resent, second.stats.dropped) == (1, 0, 0)
    assert emu.counters()["stale"] == 0


def test_stale_after_a_seq_wrap_says_hello_again_and_resends(emu):
    with native(emu) as driver:
        driver.submit(np.full(N, 0.2))
        assert driver.flush(5.0)
        driver._seq = (driver._seq + 0x8000) & 0xFFFF  # half the circle on with no FRAME accepted (a long pause)
        driver.submit(np.full(N, 0.3))
        assert driver.flush(5.0)
        assert emu.wait_for(lambda: np.array_equal(emu.levels, u16(np.full(N, 0.3))), 5.0)
        stats = driver.stats
    assert emu.counters()["stale"] == 1
    assert (stats.acknowledged, stats.resent, stats.dropped) == (2, 1, 0)


def test_no_answer_to_hello_is_a_device_error():
    master, slave = os.openpty()
    try:
        with pytest.raises(DeviceError, match="did not answer HELLO"):
            BacklightDriver(open_transport(os.ttyname(slave)), make_protocol("native", N), N, retries=1,
                            ack_timeout=0.05)
    finally:
        os.close(slave)
        os.close(master)


def test_a_device_of_another_protocol_version_is_refused():
    """A controller that answers HELLO with INFO of protocol version 2 (this host speaks 1) is refused with
    the version named, and the transport is closed."""
    master, slave = os.openpty()

    def device() -> None:  # answer the first HELLO read from the wire
        got = b""
        while len(got) < HEADER_SIZE + 2:
            got += os.read(master, 64)
        start = got.index(SYNC)
        ptype, seq = got[start + 2], struct.unpack_from("<H", got, start + 3)[0]
        assert ptype == TYPE_HELLO
        os.write(master, encode_packet(TYPE_INFO, seq, struct.pack("<HBBH", N, 16, 2, 500)))

    thread = threading.Thread(target=device, daemon=True)
    thread.start()
    try:
        with pytest.raises(IncompatibleDevice, match="speaks protocol version 2; this host speaks version 1"):
            BacklightDriver(open_transport(os.ttyname(slave)), make_protocol("native", N), N, ack_timeout=0.5)
        thread.join(5.0)
    finally:
        os.close(slave)
        os.close(master)


def _child(script: str, path: str) -> subprocess.Popen:
    code = textwrap.dedent(f"""
        import sys, time
        import numpy as np
        sys.path.insert(0, {str(ROOT)!r})
        from hwdisplay.drivers.backlight.driver import BacklightDriver
        from hwdisplay.drivers.backlight.protocol import make_protocol
        from hwdisplay.drivers.backlight.transport import open_transport
        driver = BacklightDriver(open_transport({path!r}), make_protocol("native", {N}), {N})
        driver.submit(np.full({N}, 0.5))
        driver.flush(5.0)
        print("ready", flush=True)
    """) + textwrap.dedent(script)
    return subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)


def test_leds_blank_after_the_host_process_is_killed():
    with DeviceEmulator(N, keepalive_ms=200) as device:
        child = _child("time.sleep(60)\n", device.path)
        try:
            assert child.stdout.readline().strip() == "ready"
            assert device.wait_frames(1, 5.0)
            assert not device.wait_for(lambda: device.blanked, 0.8)  # keep-alives hold it past 4 timeouts
            child.kill()  # SIGKILL: no atexit, no BLANK
            child.wait(5)
            assert device.wait_for(lambda: device.blanked, 5.0)
            assert device.blanks[-1].reason == "timeout"
        finally:
            child.kill()
            child.wait(5)


def test_a_driver_never_closed_blanks_at_interpreter_exit():
    with DeviceEmulator(N, keepalive_ms=60000) as device:
        child = _child("", device.path)  # exits without close()
        assert child.stdout.readline().strip() == "ready"
        assert child.wait(10) == 0
        assert device.wait_for(lambda: device.blanked, 5.0) and device.blanks[-1].reason == "blank"


# ---- 8-bit protocols on a bare pty, decoded here ----------------------------------------------------------


def decode_8bit(name: str, data: bytes, n: int) -> list[np.ndarray]:
    out, i = [], 0
    while i < len(data):
        if name == "adalight":
            assert data[i:i + 3] == b"Ada"
            hi, lo, check = data[i + 3:i + 6]
            assert (hi << 8 | lo) == n - 1 and check == hi ^ lo ^ 0x55
            start = i + 6
            end = start + 3 * n
        else:
            assert data[i:i + 2] == b"\xc9\xda" and struct.unpack(">H", data[i + 2:i + 4])[0] == 3 * n
            start = i + 4
            end = start + 3 * n
            assert data[end:end + 1] == b"\x36"
            end += 1
        rgb = np.frombuffer(data[start:start + 3 * n], np.uint8).reshape(n, 3)
        assert (rgb == rgb[:, :1]).all()  # white: R = G = B
        out.append(rgb[:, 0].copy())
        i = end
    return out


@pytest.mark.parametrize("name", ["adalight", "tpm2"])
def test_8bit_protocols_write_the_exact_bytes(name):
    n = 5
    wanted = [np.linspace(0, 1, n), np.full(n, 0.5), np.array([1.0, 0.0, 1.0, 0.0, 0.9])]
    master, slave = os.openpty()
    os.set_blocking(master, False)
    got = bytearray()
    try:
        driver = BacklightDriver(open_transport(os.ttyname(slave)), make_protocol(name, n), n, max_per_led=0.9,
                                 keepalive_s=60.0)
        assert not driver.acknowledged
        driver.latch()  # a no-op for 8-bit protocols
        for f in wanted:
            driver.submit(f)
            assert driver.flush(5.0)
        driver.close()
        got += drain(master)
    finally:
        os.close(slave)
        os.close(master)
    reference = make_protocol(name, n)
    reference.limit(1.0, 0.9)  # the driver gives its protocol the caps (no 8-bit LED above floor(0.9 · 255))
    expected = b"".join(reference.frame(power_cap(f, n, max_per_led=0.9), 0) for f in wanted) + reference.blank(0)
    assert bytes(got) == expected
    decoded = decode_8bit(name, bytes(got), n)
    assert len(decoded) == 4 and not decoded[-1].any()
    assert decoded[0].tolist() == [0, 64, 128, 191, 229]  # level × 255; the last LED clipped at 0.9


def test_8bit_keepalive_re_sends_the_last_frame():
    t = open_transport("virtual")
    with BacklightDriver(t, make_protocol("adalight", 3), 3, keepalive_s=0.02) as driver:
        driver.submit(np.full(3, 1.0))
        assert driver.flush(5.0)
        for _ in range(200):
            if driver.stats.keepalives >= 2:
                break
            threading.Event().wait(0.01)
        assert driver.stats.keepalives >= 2
    assert t.writes[1] == t.writes[0] == b"Ada\x00\x02\x57" + b"\xff" * 9


def test_write_timeouts_are_counted_not_fatal():
    n = 4096  # a 12 kB TPM2 frame: more than the pty holds when nobody reads it
    master, slave = os.openpty()
    try:
        transport = open_transport(os.ttyname(slave), write_timeout=0.02)
        with BacklightDriver(transport, make_protocol("tpm2", n), n, keepalive_s=60.0) as driver:
            for _ in range(3):
                driver.submit(np.full(n, 0.5))
                assert driver.flush(5.0)
            stats = driver.stats
        assert stats.write_timeouts >= 1 and "timed out" in stats.last_error
    finally:
        os.close(slave)
        os.close(master)


def test_native_over_virtual_records_capped_frames():
    t = open_transport("virtual")
    with BacklightDriver(t, make_protocol("native", N), N, max_total=0.5) as driver:
        driver.submit(np.ones(N))
        assert driver.flush(5.0)
    frame = t.writes[0]
    assert frame[:2] == SYNC and frame[2] == TYPE_FRAME
    size = struct.unpack_from("<H", frame, 5)[0]
    assert crc16_ccitt(frame[2:7 + size]) == struct.unpack_from("<H", frame, 7 + size)[0]
    levels = np.frombuffer(frame[10:7 + size], "<u2")
    assert len(levels) == N and int(levels.sum()) <= 0.5 * 65535 * N and levels.min() == levels.max()
