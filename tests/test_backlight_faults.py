"""Byte-stream backlight protocols on a bad link: the device's parser stays in step, the caps hold on the wire,
and every frame the device did not take whole is counted lost (issue 17, items 2 and 9).

The device side here is written from the protocol documents, not from the sender: Adalight and TPM2 parsers as
``drivers/backlight/PROTOCOL.md`` and ``DESIGN.md`` describe them, and for the native protocol the firmware's C
core (``drivers/firmware/hdrled_core.c``, the device's implementation). A seeded link double between the real
driver and that device stalls (a prefix of a write, then a write timeout, as pyserial raises it), drops the
link mid-write (the device behind a bridge keeps its parser state) and, for the native protocol, drops and
corrupts bytes and drops replies.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest
from hwdisplay.drivers.backlight.driver import BacklightDriver
from hwdisplay.drivers.backlight.emulator import Core, DeviceEmulator
from hwdisplay.drivers.backlight.protocol import make_protocol
from hwdisplay.drivers.backlight.transport import Transport, TransportLost, TransportTimeout

K = 4  # LEDs
MAX_PER_LED, MAX_TOTAL = 0.3, 0.25  # 8-bit caps: 76 per LED ('a', 'd' and Adalight's checksum 0x56 are above)
CAP_LED, CAP_TOTAL = int(MAX_PER_LED * 255), int(MAX_TOTAL * 255 * K)
FRAMES = 10_000
REPO = Path(__file__).resolve().parent.parent


def frame_values(count: int, seed: int) -> np.ndarray:
    """(count, K) 8-bit levels in 1 … 60, frame i's first three LEDs encoding i (sums within CAP_TOTAL)."""
    rng = np.random.default_rng(seed)
    v = rng.integers(1, 61, (count, K))
    i = np.arange(count)
    v[:, 0], v[:, 1], v[:, 2] = 1 + i % 60, 1 + (i // 60) % 60, 1 + (i // 3600) % 60
    assert v.sum(axis=1).max() <= CAP_TOTAL
    return v


class FaultyLink(Transport):
    """A link double: every write, by a seeded draw, goes through whole, stalls (a random prefix reaches the device,
    then TransportTimeout) or is cut by a lost link (a random prefix, then TransportLost; ``reopen`` brings the link
    back to the same device, parser state and all). With ``corrupt``/``drop`` per byte and ``drop_reply`` per reply
    packet the bytes that do go through are damaged too (native only: the 8-bit protocols carry no check)."""

    url = "faulty"

    def __init__(self, device, seed: int, stall: float, lost: float, corrupt: float = 0.0, drop: float = 0.0,
                 drop_reply: float = 0.0):
        self.device, self.rng = device, np.random.default_rng(seed)
        self.stall, self.lost, self.corrupt, self.drop, self.drop_reply = stall, lost, corrupt, drop, drop_reply
        self.replies = isinstance(device, NativeDevice)
        self.up = True
        self.stalls = self.cuts = 0

    def write(self, data: bytes) -> None:
        if not self.up:
            raise TransportLost("faulty link is down")
        draw = self.rng.random()
        if draw < self.stall + self.lost:
            self.device.receive(self._damage(data[:int(self.rng.integers(0, len(data)))]))
            if draw < self.stall:
                self.stalls += 1
                self.device.stalled(self.stalls)
                raise TransportTimeout("faulty link stalled")
            self.cuts += 1
            self.up = False
            raise TransportLost("faulty link lost")
        self.device.receive(self._damage(data))

    def _damage(self, data: bytes) -> bytes:
        if not (self.corrupt or self.drop) or not data:
            return data
        a = np.frombuffer(data, np.uint8).copy()
        hit = self.rng.random(a.size) < self.corrupt
        a[hit] ^= (1 << self.rng.integers(0, 8, int(hit.sum()))).astype(np.uint8)
        return a[self.rng.random(a.size) >= self.drop].tobytes()

    def read(self, max_bytes: int = 4096) -> bytes:
        if not self.up:
            raise TransportLost("faulty link is down")
        return self.device.reply(self.rng, self.drop_reply) if self.replies else b""

    def close(self) -> None:
        self.up = False

    def reopen(self) -> None:
        self.up = True

    def describe(self) -> str:
        return "faulty link"


class ByteStreamDevice:
    """An Adalight or TPM2 receiver, parsing byte by byte as the protocol documents describe; ``frames`` holds
    every frame it would show, as its LED bytes (R G B per LED)."""

    def __init__(self, protocol: str):
        self.protocol, self.frames, self.state, self.buf = protocol, [], "scan", bytearray()

    def receive(self, data: bytes) -> None:
        for b in data:
            self._byte(b)

    def stalled(self, count: int) -> None:
        """A stall takes no device time here: the next bytes continue the stream."""

    def _byte(self, b: int) -> None:
        buf = self.buf
        if self.protocol == "adalight":  # 'A' 'd' 'a' hi lo hi^lo^0x55, then 3 × (hi·256 + lo + 1) bytes
            if len(buf) < 3:
                if b == b"Ada"[len(buf)]:
                    buf.append(b)
                else:
                    buf[:] = b"A" if b == 0x41 else b""
                return
            buf.append(b)
            if len(buf) == 6 and buf[5] != buf[3] ^ buf[4] ^ 0x55:
                buf.clear()
            elif len(buf) > 6 and len(buf) == 6 + 3 * (buf[3] * 256 + buf[4] + 1):
                self.frames.append(bytes(buf[6:]))
                buf.clear()
            return
        # tpm2: 0xC9 0xDA size_hi size_lo, size payload bytes, 0x36 (a frame without its end byte is not shown)
        if len(buf) < 2:
            if b == (0xC9, 0xDA)[len(buf)]:
                buf.append(b)
            else:
                buf[:] = b"\xc9" if b == 0xC9 else b""
            return
        buf.append(b)
        if len(buf) >= 4 and len(buf) == 4 + buf[2] * 256 + buf[3] + 1:
            if b == 0x36:
                self.frames.append(bytes(buf[4:-1]))
            buf.clear()


class NativeDevice:
    """The firmware's C core on a simulated millisecond clock (1 ms per write; 60 ms after a stall, past the
    50 ms inter-byte limit, every other time); ``frames`` holds every frame it shows, as 16-bit levels."""

    def __init__(self):
        self.frames: list[np.ndarray] = []
        self.core = Core(K, 500, self._show)
        self.now, self.out = 0, bytearray()

    def _show(self, levels: np.ndarray, seq: int, event: str) -> None:
        if event == "frame":
            self.frames.append(levels)

    def stalled(self, count: int) -> None:
        self.now += 60 * (count % 2)

    def receive(self, data: bytes) -> None:
        self.now += 1
        self.core.tick(self.now)
        self.out += self.core.feed(data, self.now)

    def reply(self, rng: np.random.Generator, drop_reply: float) -> bytes:
        out, i = bytearray(), 0
        while i < len(self.out):  # whole packets, each dropped with probability drop_reply
            size = 7 + int.from_bytes(self.out[i + 5:i + 7], "little") + 2
            if rng.random() >= drop_reply:
                out += self.out[i:i + size]
            i += size
        self.out.clear()
        return bytes(out)


def drive(link: FaultyLink, protocol: str, levels: np.ndarray, latch: bool = True, **kwargs) -> BacklightDriver:
    """Submit every frame and wait for it, then close; the driver (closed) is returned for its stats."""
    driver = BacklightDriver(link, make_protocol(protocol, K), max_total=MAX_TOTAL, max_per_led=MAX_PER_LED,
                             settle_s=0.0, keepalive_s=3600.0, **kwargs)
    for row in levels:
        driver.submit(row, latch=latch)
        if not latch:
            driver.latch()
        assert driver.flush(5.0)
    driver.close()
    return driver


def classify(shown: list[bytes], expected: list[bytes]) -> tuple[set[int], int]:
    """The frames shown whole (indices), and how many shown frames were blanks or a prefix of one frame
    completed with zeros; fails on a frame over a cap or mixing bytes of two frames."""
    index = {e[:9]: i for i, e in enumerate(expected)}  # LEDs 0 … 2 (R G B each) name the frame
    whole, partial = set(), 0
    for got in shown:
        rgb = np.frombuffer(got, np.uint8)
        assert rgb.size == 3 * K, f"a frame of {rgb.size} bytes: the header was read out of step"
        assert rgb.max() <= CAP_LED and int(rgb[::3].sum()) <= CAP_TOTAL, f"over a cap on the wire: {list(rgb)}"
        i = index.get(got[:9])
        if i is not None and got == expected[i]:
            whole.add(i)
            continue
        cut = int(np.argmin(rgb != 0)) if (rgb == 0).any() else rgb.size  # nonzero prefix, then zeros
        assert not rgb[cut:].any(), f"a frame mixing two frames' bytes: {list(rgb)}"
        of = [expected[i]] if cut >= 9 and i is not None else [e for e in expected if cut < 9]
        assert cut == 0 or any(e[:cut] == got[:cut] for e in of), f"bytes of no one frame: {list(rgb)}"
        partial += 1
    return whole, partial


@pytest.mark.parametrize("protocol", ["adalight", "tpm2"])
def test_a_stalling_and_dropping_link_never_puts_a_frame_out_of_step(protocol):
    values = frame_values(FRAMES, seed=17)
    device = ByteStreamDevice(protocol)
    link = FaultyLink(device, seed=2, stall=0.02, lost=0.005)
    driver = drive(link, protocol, values / 255)
    expected = [bytes(np.repeat(v, 3).astype(np.uint8)) for v in values]
    whole, partial = classify(device.frames, expected)
    s = driver.stats
    assert link.stalls > 150 and link.cuts > 30  # the faults did happen
    # Adalight shows a frame cut short completed with zeros; TPM2 drops it (its end byte is a zero)
    assert partial > 50 if protocol == "adalight" else partial == 1  # (and the BLANK at close)
    assert s.submitted == FRAMES and s.superseded == 0
    assert s.shown == len(whole) and s.lost == FRAMES - len(whole) > 0  # the host's count is the device's
    assert s.write_timeouts == link.stalls and s.disconnects == link.cuts and s.resyncs > 0
    assert device.frames[-1] == bytes(3 * K)  # closed: blank


def test_native_on_a_corrupting_link_counts_what_the_device_did_not_show():
    values = frame_values(FRAMES, seed=5)
    device = NativeDevice()
    link = FaultyLink(device, seed=3, stall=0.01, lost=0.002, corrupt=0.002, drop=0.001, drop_reply=0.05)
    driver = drive(link, "native", values / 255, ack_timeout=0.002)
    expected = {tuple(v * 257) for v in values}
    shown = {tuple(int(x) for x in f) for f in device.frames}
    assert shown - {(0,) * K} <= expected  # CRC: never a corrupt or mixed frame
    assert max(max(f) for f in shown) <= int(MAX_PER_LED * 65535)
    s = driver.stats
    assert link.stalls > 10 and s.resent > 100 and device.core.counters()["bad_crc"] > 10
    assert s.submitted == FRAMES and s.shown + s.lost + s.superseded == FRAMES and s.superseded == 0
    # every frame the device did not show is counted lost; beyond them only a frame given up after its re-sends
    # whose last FRAME got through with its ACK lost (the host cannot tell it from one that did not)
    missed = FRAMES - len(shown & expected)
    assert missed <= s.lost <= missed + s.dropped and s.dropped <= 3


def test_native_latched_frames_never_count_a_frame_shown_that_was_not():
    values = frame_values(600, seed=6)
    device = NativeDevice()
    link = FaultyLink(device, seed=4, stall=0.01, lost=0.0, corrupt=0.002, drop=0.001, drop_reply=0.05)
    driver = drive(link, "native", values / 255, latch=False, ack_timeout=0.002)
    shown = {tuple(int(x) for x in f) for f in device.frames} & {tuple(v * 257) for v in values}
    s = driver.stats
    # a LATCH whose ACK was lost may have shown its frame: the host cannot tell, and counts it lost
    assert s.shown <= len(shown) and s.lost >= 600 - len(shown) and s.shown + s.lost == 600
    assert s.lost - (600 - len(shown)) <= 0.1 * 600


HOSTS = textwrap.dedent("""
    import os, signal, sys, time
    import numpy as np
    from hwdisplay.drivers.backlight.driver import open_driver

    def host(path, leds, interval):
        driver, k = open_driver(path, "native", leds), 0
        while True:
            k += 1
            driver.submit(np.full(driver.led_count, (k % 50 + 1) / 64))
            time.sleep(interval)

    signal.signal(signal.SIGCHLD, signal.SIG_IGN)  # a killed host is reaped at once
    leds, interval = int(sys.argv[1]), float(sys.argv[2])
    for line in sys.stdin:  # one line of device paths: one host process forked for each, their pids printed
        pids = []
        for path in line.split():
            pid = os.fork()
            if pid == 0:
                try:
                    host(path, leds, interval)
                finally:
                    os._exit(1)
            pids.append(str(pid))
        print(" ".join(pids), flush=True)
""")


def _gone(pid: int, timeout: float = 5.0) -> bool:
    """Whether process ``pid`` (a host the launcher forked and reaps) is gone within ``timeout`` seconds."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            return True
        time.sleep(0.005)
    return False


def _killed_hosts(launcher: subprocess.Popen, count: int, keepalive_ms: int) -> list[float]:
    """``count`` emulated devices, each driven by its own host process (forked by ``launcher``, which has the
    driver imported), each host killed in turn (staggered): per device the seconds from the last byte it received
    to its keep-alive blank, on the device's clock."""
    devices = [DeviceEmulator(K, keepalive_ms).start() for _ in range(count)]
    pids: list[int] = []
    try:
        launcher.stdin.write(" ".join(d.path for d in devices) + "\n")
        launcher.stdin.flush()
        pids = [int(p) for p in launcher.stdout.readline().split()]
        assert len(pids) == count, launcher.stderr.read() if launcher.poll() is not None else "no hosts"
        for d in devices:
            assert d.wait_frames(2, 30.0), launcher.stderr.read() if launcher.poll() is not None else "no frames"
        killed = []
        for d, pid in zip(devices, pids, strict=True):  # staggered: each kill is its own trial
            assert not d.blanked and not d.blanks  # alive: never blanked while its host ran
            killed.append(time.monotonic())
            os.kill(pid, signal.SIGKILL)
            time.sleep(0.013)
        waits = []
        for d, pid, t in zip(devices, pids, killed, strict=True):
            assert _gone(pid)
            assert d.wait_for(lambda d=d: d.blanked, 2.0)
            assert d.blanks[-1].time > t and d.last_byte_at is not None
            waits.append(d.blanks[-1].time - d.last_byte_at)
            assert [b.reason for b in d.blanks] == ["timeout"] and not d.levels.any()
        return waits
    finally:
        for pid in pids:
            try:
                os.kill(pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
        for d in devices:
            d.close()


def test_a_killed_host_blanks_the_leds_within_the_keepalive_and_a_frame():
    """20 trials, 20 of 20 within the keep-alive and one frame interval. Each is measured on the device's clock,
    from the last byte it received (its host's last frame, sent at most one frame interval before the kill:
    the host sends one every interval, and the LEDs never blanked while it ran) to its keep-alive blank; the
    test process's wall time from the kill would add the scheduling delay of the emulator threads and of the
    other tests on the same cores. Four hosts at a time: 20 Python hosts at once starve each other on 2 cores
    (a host late by the keep-alive is, to its device, a dead one). Each host is its own process, forked by one
    launcher that imported the driver once (20 interpreters importing NumPy cost the suite 7 CPU-seconds)."""
    keepalive_ms, interval = 500, 0.05
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    launcher = subprocess.Popen([sys.executable, "-c", HOSTS, str(K), str(interval)], env=env, text=True,
                                stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    try:
        waits = [w for _ in range(5) for w in _killed_hosts(launcher, 4, keepalive_ms)]
    finally:
        launcher.kill()
        launcher.communicate()
    assert len(waits) == 20
    # not before the keep-alive (1 ms: the device's millisecond clock), and within it and a frame interval
    assert all(keepalive_ms / 1000 - 0.001 <= w <= keepalive_ms / 1000 + interval for w in waits), waits


@pytest.mark.parametrize("max_missed", [None, "1"])
def test_hdr_play_on_a_faulty_link_reports_the_frames_lost_and_fails_past_the_threshold(tmp_path, capsys, max_missed):
    """The audit's link (corrupted and dropped bytes, dropped replies), heavier: frames the device did not show are
    counted lost, not superseded, and past ``--max-missed`` (default 5 %) ``hdr play`` is a device error."""
    from test_hdr_play import K as LEDS
    from test_hdr_play import write_hdr_result, write_prototype

    from hwdisplay.cli import main

    out = tmp_path / "result"
    write_hdr_result(out, frames=6)
    with DeviceEmulator(LEDS, directory=tmp_path, seed=9, corrupt=0.01, drop=0.005, drop_reply=0.3) as emu:
        proto = write_prototype(tmp_path / "p.toml", emu.path)
        code = main(["hdr", "play", str(out), "--prototype", str(proto), "--virtual", "--frames", "60",
                     *(["--max-missed", max_missed] if max_missed else [])])
        shown = len({tuple(f.levels) for f in emu.frames})  # 6 distinct frames, each shown ten times at most
        events = len(emu.frames)
    captured = capsys.readouterr()
    summary = next(line for line in captured.out.splitlines() if line.startswith("hdr play:"))
    host_shown, submitted = (int(x) for x in summary.split("frame(s) sent, ")[1].split(" shown")[0].split(" of "))
    lost = int(summary.split(" shown, ")[1].split(" lost on the link")[0])
    assert submitted == 60 and lost > 3 and host_shown + lost <= 60 and 0 < shown <= 6
    assert host_shown <= events  # never more frames counted shown than the device showed
    errors = captured.err.splitlines()
    if max_missed is None:
        assert code == 1
        assert [e for e in errors if "error" in e] == [
            next(e for e in errors if e.startswith("hwdisplay hdr play: device error: the backlight did not show "))]
        assert "more than --max-missed 0.05" in captured.err
    else:
        assert code == 0 and "device error" not in captured.err


def test_adalight_on_a_pty_whose_reader_pauses_keeps_the_stream_in_step():
    """The audit's case on a real pty: 4096 LEDs (12,294 bytes a frame) and a reader that stops reading, so the
    port's write times out mid-frame (pyserial); what the reader gets once it reads again parses in step."""
    import threading
    import tty

    from hwdisplay.drivers.backlight.transport import open_transport
    from ptys import drain

    leds = 4096
    rng = np.random.default_rng(8)
    values = rng.integers(1, 61, (24, leds))
    values[:, 0] = np.arange(1, 25)
    master, slave = os.openpty()
    tty.setraw(slave)
    os.set_blocking(master, False)
    got, reading, done = bytearray(), threading.Event(), threading.Event()

    def reader() -> None:
        reading.wait()
        while not done.is_set():
            got.extend(drain(master))
            time.sleep(0.002)
        got.extend(drain(master))

    thread = threading.Thread(target=reader)
    thread.start()
    try:
        driver = BacklightDriver(open_transport(os.ttyname(slave), write_timeout=0.05),
                                 make_protocol("adalight", leds), max_total=MAX_TOTAL, max_per_led=MAX_PER_LED,
                                 keepalive_s=3600.0)
        for k, row in enumerate(values):
            if k == 12:
                assert driver.stats.write_timeouts >= 1  # the paused reader stalled a write mid-frame
                reading.set()
            driver.submit(row / 255)
            assert driver.flush(5.0)
        driver.close()
    finally:
        reading.set()
        time.sleep(0.05)
        done.set()
        thread.join()
        os.close(master)
        os.close(slave)
    device = ByteStreamDevice("adalight")
    device.receive(bytes(got))
    for frame in device.frames:  # caps, and no frame mixing two: whole, a prefix completed with zeros, or blank
        rgb = np.frombuffer(frame, np.uint8)
        assert rgb.size == 3 * leds and rgb.max() <= CAP_LED
        i = int(rgb[0]) - 1
        cut = int(np.argmin(rgb != 0)) if (rgb == 0).any() else rgb.size
        assert not rgb[cut:].any() and (cut == 0 or np.array_equal(rgb[:cut], np.repeat(values[i], 3)[:cut]))
    whole = {f[0] - 1 for f in device.frames if f[0] and f == bytes(np.repeat(values[f[0] - 1], 3).astype(np.uint8))}
    s = driver.stats
    assert s.resyncs >= 1 and s.shown == len(whole) and s.lost == 24 - len(whole) >= 1
    assert set(range(12, 24)) <= whole  # once read again, every frame arrives whole


@pytest.mark.parametrize("value", ["2", "-0.1", "nan"])
def test_max_missed_outside_0_1_is_one_line(tmp_path, capsys, value):
    from hwdisplay.cli import main

    assert main(["hdr", "play", str(tmp_path), "--virtual", "--max-missed", value]) == 2
    err = capsys.readouterr().err
    assert err == f"hwdisplay hdr play: error: --max-missed must be a fraction in [0, 1], got {float(value):g}\n"
