"""Network LED controllers (udp://): DDP, DRGB, DNRGB and TPM2.NET streams caught by receivers written here from
the protocol documents (WLED's "UDP Realtime" page, 3waylabs' DDP, TPM2.NET), WLED's realtime timeout, and the
serial baud rates (a real pty's termios speed). Only 127.0.0.1."""

from __future__ import annotations

import json
import os
import socket
import termios
import threading
import time
from pathlib import Path

import cv2
import numpy as np
import pytest
from hwdisplay.drivers.backlight.driver import BacklightDriver, open_driver
from hwdisplay.drivers.backlight.protocol import make_protocol
from hwdisplay.drivers.backlight.transport import TransportLost, open_transport, parse_transport_url
from hwdisplay.drivers.prototype import load_prototype
from ptys import drain

from hwdisplay.cli import main
from hwdisplay.errors import DeviceError, InputError
from hwdisplay.hdr_play import check_play_options, open_backlight

LEDS = 1000  # over WLED's 490 DRGB LEDs, DDP's 480 and TPM2.NET's 170 per packet


def pattern(count: int) -> tuple[np.ndarray, bytes]:
    """Levels in 0…1 that are exact 8-bit values (v / 255 ↔ 16-bit v × 257: no dither error) and their R G B."""
    values = (np.arange(count) * 7 + 3) % 256
    return values / 255, np.repeat(values.astype(np.uint8), 3).tobytes()


class Receiver:
    """A UDP socket on 127.0.0.1 that keeps every datagram it gets."""

    def __init__(self):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.port = self.sock.getsockname()[1]
        self.url = f"udp://127.0.0.1:{self.port}"

    def take(self, count: int, timeout: float = 5.0) -> list[bytes]:
        self.sock.settimeout(timeout)
        return [self.sock.recv(65535) for _ in range(count)]

    def rest(self, quiet_s: float = 0.5) -> list[bytes]:
        """Every datagram that comes until none has come for ``quiet_s``."""
        self.sock.settimeout(quiet_s)
        out = []
        try:
            while True:
                out.append(self.sock.recv(65535))
        except TimeoutError:
            return out

    def close(self) -> None:
        self.sock.close()


@pytest.fixture
def receiver():
    r = Receiver()
    yield r
    r.close()


def send_one_frame(url: str, protocol: str, count: int) -> bytes:
    """Open a driver on ``url``, submit the pattern frame, wait until it is written; returns its R G B."""
    levels, rgb = pattern(count)
    driver = open_driver(url, protocol, count)
    try:
        driver.submit(levels)
        assert driver.flush(2.0)
    finally:
        driver.close()
    return rgb


# ---- DDP (3waylabs.com/ddp): 10-byte header, big-endian; data type RGB 8-bit = 0b00_001_011 -------------------

def ddp_parse(packet: bytes) -> dict:
    flags, seq, dtype, dest = packet[0], packet[1], packet[2], packet[3]
    offset = int.from_bytes(packet[4:8], "big")
    length = int.from_bytes(packet[8:10], "big")
    return {"version": flags >> 6, "push": bool(flags & 0x01), "seq": seq & 0x0F, "type": dtype, "id": dest,
            "offset": offset, "length": length, "data": packet[10:]}


def test_ddp_stream_of_1000_leds_is_three_packets_with_push_on_the_last(receiver):
    rgb = send_one_frame(receiver.url, "ddp", LEDS)
    packets = receiver.take(3)
    parsed = [ddp_parse(p) for p in packets]
    assert [(p["offset"], p["length"]) for p in parsed] == [(0, 1440), (1440, 1440), (2880, 120)]
    assert [p["push"] for p in parsed] == [False, False, True]
    assert all(p["version"] == 1 and p["type"] == 0x0B and p["id"] == 1 for p in parsed)
    assert [p["seq"] for p in parsed] == [1, 2, 3]
    assert b"".join(p["data"] for p in parsed) == rgb
    assert packets == [bytes([0x40, 1, 0x0B, 1, 0, 0, 0, 0, 0x05, 0xA0]) + rgb[:1440],
                       bytes([0x40, 2, 0x0B, 1, 0, 0, 0x05, 0xA0, 0x05, 0xA0]) + rgb[1440:2880],
                       bytes([0x41, 3, 0x0B, 1, 0, 0, 0x0B, 0x40, 0x00, 0x78]) + rgb[2880:]]
    later = [ddp_parse(packet) for packet in receiver.rest()]  # keep-alive re-sends, if any, and the blank of close()
    assert len(later) % 3 == 0 and [p["push"] for p in later[-3:]] == [False, False, True]
    frames = [b"".join(p["data"] for p in later[i:i + 3]) for i in range(0, len(later), 3)]
    assert frames[-1] == bytes(3 * LEDS) and all(f == rgb for f in frames[:-1])
    assert [p["seq"] for p in later] == [(3 + i) % 15 + 1 for i in range(len(later))]  # 1 … 15, per packet


# ---- WLED realtime (kno.wled.ge/interfaces/udp-realtime): byte 0 protocol, byte 1 timeout seconds ----------------

def test_dnrgb_stream_of_1000_leds_starts_packets_489_leds_apart(receiver):
    rgb = send_one_frame(receiver.url, "dnrgb", LEDS)
    packets = receiver.take(3)
    assert packets == [bytes([4, 1, 0x00, 0x00]) + rgb[:3 * 489],
                       bytes([4, 1, 0x01, 0xE9]) + rgb[3 * 489:3 * 978],
                       bytes([4, 1, 0x03, 0xD2]) + rgb[3 * 978:]]


@pytest.mark.parametrize("count", [490, LEDS])
def test_drgb_carries_490_leds_and_a_longer_frame_goes_as_dnrgb(receiver, count):
    rgb = send_one_frame(receiver.url, "drgb", count)
    if count == 490:
        assert receiver.take(1) == [bytes([2, 1]) + rgb]
    else:
        packets = receiver.take(3)
        assert [p[0] for p in packets] == [4, 4, 4]
        leds = bytearray(3 * count)
        for p in packets:  # as WLED places them: from the 16-bit start index
            start = int.from_bytes(p[2:4], "big")
            leds[3 * start:3 * start + len(p) - 4] = p[4:]
        assert bytes(leds) == rgb


# ---- TPM2.NET: 0x9C, 0xDA, size (hi, lo), packet number (from 1), packet count, data, 0x36 -------------------------

def test_tpm2net_stream_is_numbered_packets(receiver):
    rgb = send_one_frame(receiver.url, "tpm2net", 400)
    packets = receiver.take(3)
    assert [p[:6] for p in packets] == [bytes([0x9C, 0xDA, 0x01, 0xFE, 1, 3]), bytes([0x9C, 0xDA, 0x01, 0xFE, 2, 3]),
                                        bytes([0x9C, 0xDA, 0x00, 0xB4, 3, 3])]
    assert all(p[-1] == 0x36 and len(p) == 7 + int.from_bytes(p[2:4], "big") for p in packets)
    assert b"".join(p[6:-1] for p in packets) == rgb


# ---- E1.31 (ANSI E1.31-2016, sACN): root layer 0-37, framing layer 38-114, DMP layer 115-125, then the slots -------

def e131_parse(packet: bytes) -> dict:
    def flags_length(offset: int) -> tuple[int, int]:
        word = int.from_bytes(packet[offset:offset + 2], "big")
        return word >> 12, word & 0x0FFF

    assert packet[0:4] == bytes([0x00, 0x10, 0x00, 0x00]) and packet[4:16] == b"ASC-E1.17\0\0\0"
    for offset in (16, 38, 115):  # every layer: flags 0x7, then the length from that field to the end
        assert flags_length(offset) == (0x7, len(packet) - offset)
    assert packet[18:22] == bytes([0, 0, 0, 4]) and packet[40:44] == bytes([0, 0, 0, 2])  # root, framing vectors
    assert packet[117:119] == bytes([0x02, 0xA1]) and packet[119:123] == bytes([0, 0, 0, 1])  # DMP set property
    count = int.from_bytes(packet[123:125], "big")
    assert packet[125] == 0 and count == len(packet) - 125  # start code 0, then count - 1 slots
    return {"cid": packet[22:38], "source": packet[44:108].rstrip(b"\0"), "priority": packet[108],
            "sequence": packet[111], "options": packet[112], "universe": int.from_bytes(packet[113:115], "big"),
            "slots": packet[126:]}


def test_e131_stream_of_1000_leds_is_six_universes(receiver):
    rgb = send_one_frame(receiver.url, "e131", LEDS)
    parsed = [e131_parse(p) for p in receiver.take(6)]
    assert [p["universe"] for p in parsed] == [1, 2, 3, 4, 5, 6]
    assert [len(p["slots"]) for p in parsed] == [510] * 5 + [450]
    assert b"".join(p["slots"] for p in parsed) == rgb
    assert {(p["source"], p["priority"], p["sequence"], p["options"], p["cid"]) for p in parsed} == {
        (b"hwdisplay", 100, 1, 0, parsed[0]["cid"])}
    assert parsed[0]["cid"] != bytes(16)
    later = [e131_parse(packet) for packet in receiver.rest()]  # keep-alive re-sends, if any, and the blank of close()
    frames = [later[i:i + 6] for i in range(0, len(later), 6)]
    assert frames and all(len(f) == 6 for f in frames)
    assert [{p["sequence"] for p in f} for f in frames] == [{2 + i} for i in range(len(frames))]  # one per frame
    assert b"".join(p["slots"] for p in frames[-1]) == bytes(3 * LEDS)
    assert all(b"".join(p["slots"] for p in f) == rgb for f in frames[:-1])


# ---- WLED's realtime timeout -------------------------------------------------------------------------------------

class WledEmulator:
    """WLED's realtime receiver as "UDP Realtime" documents it: DRGB (2) sets the LEDs from the first, DNRGB (4)
    from a 16-bit start index; when no packet came for byte 1's seconds it returns to its own state (255: never)."""

    def __init__(self, count: int, own: bytes = b"\x07\x07\x07"):
        self.own = own * count
        self.leds = bytearray(self.own)
        self.events: list[tuple] = []  # ("packet", timeout byte, LEDs after it) and ("revert", LEDs)
        self._until: float | None = None
        self._stop = threading.Event()
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.01)
        self.url = f"udp://127.0.0.1:{self.sock.getsockname()[1]}"
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                packet = self.sock.recv(65535)
            except TimeoutError:
                packet = None
            now = time.monotonic()
            if packet:
                start, data = (0, packet[2:]) if packet[0] == 2 else (int.from_bytes(packet[2:4], "big"), packet[4:])
                data = data[:max(0, len(self.leds) - 3 * start)]
                self.leds[3 * start:3 * start + len(data)] = data
                self._until = None if packet[1] == 255 else now + packet[1]
                self.events.append(("packet", packet[1], bytes(self.leds)))
            elif self._until is not None and now > self._until:
                self._until = None
                self.leds[:] = self.own
                self.events.append(("revert", bytes(self.leds)))

    def close(self) -> None:
        self._stop.set()
        self._thread.join()
        self.sock.close()


def test_wled_keeps_the_frame_while_the_host_runs_and_reverts_when_it_stops():
    emulator = WledEmulator(8)
    try:
        levels, rgb = pattern(8)
        driver = open_driver(emulator.url, "drgb", 8)  # WLED timeout 1 s: keep-alive re-sends every 0.25 s
        driver.submit(levels)
        time.sleep(2.5)  # 2.5 timeouts with no new frame
        assert driver.stats.keepalives >= 2
        driver.close()  # a keep-alive may still land between the sleep and the close: counted with the frames
        deadline = time.monotonic() + 5.0
        while not any(e[0] == "revert" for e in emulator.events) and time.monotonic() < deadline:
            time.sleep(0.05)
        running, after = emulator.events[:-2], emulator.events[-2:]
        assert len(running) >= 3 and all(e == ("packet", 1, rgb) for e in running)  # held by its re-sends, not reverted
        assert after == [("packet", 1, bytes(24)), ("revert", emulator.own)]  # blanked, then WLED's own state
    finally:
        emulator.close()


def test_the_timeout_byte_is_the_keepalive_in_whole_seconds():
    assert make_protocol("drgb", 4).frame(np.zeros(4, np.uint16), 0).packets[0][:2] == bytes([2, 1])
    for keepalive_ms, byte in ((1, 1), (1000, 1), (1001, 2), (2500, 3), (10**9, 254)):
        wled = type(make_protocol("dnrgb", 4))(4, keepalive_ms=keepalive_ms)
        assert wled.frame(np.zeros(4, np.uint16), 0)[:2] == bytes([4, byte])
        assert wled.keepalive_interval_s == byte / 4


@pytest.mark.parametrize(("protocol", "seconds"), [("drgb", 0), ("drgb", 7), ("dnrgb", 30), ("drgb", 255)])
def test_the_timeout_byte_is_set_on_the_address(receiver, protocol, seconds):
    """``udp://HOST:PORT?timeout=S`` sets WLED's timeout byte (0 … 255 seconds, "UDP Realtime"), as sent."""
    send_one_frame(f"{receiver.url}?timeout={seconds}", protocol, 4)
    packet = receiver.take(1)[0]
    assert packet[:2] == bytes([2 if protocol == "drgb" else 4, seconds])
    keepalive = make_protocol(protocol, 4, f"{receiver.url}?timeout={seconds}").keepalive_interval_s
    assert keepalive == (seconds if 0 < seconds < 255 else 1) / 4  # 0 and 255: the keep-alive's own (1 s)


@pytest.mark.parametrize(("url", "protocol", "message"), [
    ("?timeout=256", "drgb", "?timeout=S, WLED's realtime timeout in whole seconds 0 … 255 (255: never), not "
                             "?timeout=256"),
    ("?timeout=-1", "drgb", "not ?timeout=-1"),
    ("?timeout=1.5", "dnrgb", "not ?timeout=1.5"),
    ("?retries=3", "drgb", "udp:// takes one option, ?timeout=S"),
    ("?timeout=5", "ddp", "option timeout is WLED's realtime timeout byte (protocols drgb, dnrgb); protocol 'ddp'"),
])
def test_a_bad_timeout_on_the_address_names_the_option(receiver, url, protocol, message):
    with pytest.raises(InputError) as error:
        open_driver(receiver.url + url, protocol, 4)
    assert message in str(error.value) and "timeout" in str(error.value)
    with pytest.raises(InputError, match="timeout"):  # hdr play's check, before anything is solved
        check_play_options(None, receiver.url + url, protocol)
    assert receiver.rest(0.1) == []  # nothing was sent


# ---- the UDP transport and the URL -------------------------------------------------------------------------------

def test_udp_urls_are_parsed():
    address = parse_transport_url(" udp://127.0.0.1:21324 ")
    assert (address.kind, address.host, address.udp_port) == ("udp", "127.0.0.1", 21324)
    assert parse_transport_url("udp://[::1]:4048").host == "::1"
    for bad in ("udp://127.0.0.1", "udp://127.0.0.1:0", "udp://127.0.0.1:70000", "udp://:4048",
                "udp://127.0.0.1?timeout=1"):
        with pytest.raises(InputError, match=r"udp://host:port with a port in 1…65535 \(WLED 21324"):
            parse_transport_url(bad)
    with pytest.raises(InputError, match=r"udp:// takes one option, \?timeout=S, .* not \?x=1"):
        parse_transport_url("udp://127.0.0.1:4048?x=1")
    assert parse_transport_url("udp://[::1]:4048?timeout=9").timeout_s == 9


def test_a_send_error_is_a_device_error_naming_the_address(receiver):
    transport = open_transport(receiver.url)
    assert not transport.replies and transport.read() == b""
    with pytest.raises(TransportLost, match=rf"backlight {receiver.url}: cannot send to UDP 127\.0\.0\.1:"
                                            rf"{receiver.port} \(.*[Mm]essage too long"):
        transport.write(bytes(70000))  # over UDP's 65507-byte limit
    transport.close()
    with pytest.raises(DeviceError, match="is closed"):
        transport.write(b"x")


def test_nothing_listening_is_not_an_error():
    probe = Receiver()
    url = probe.url
    probe.close()  # nobody on that port now: ICMP port unreachable, which UDP does not report
    driver = BacklightDriver(open_transport(url), make_protocol("ddp", 4))
    for _ in range(3):
        driver.submit(np.full(4, 0.5))
        assert driver.flush(2.0)
    driver.close()
    assert driver.stats.sent >= 1 and driver.stats.disconnects == 0


@pytest.mark.parametrize(("url", "protocol", "message"), [
    ("udp://127.0.0.1:4048", "adalight",
     "--backlight: backlight URL 'udp://127.0.0.1:4048' is UDP: the protocol must be one of ddp, drgb, dnrgb, "
     "tpm2net, e131, not 'adalight'"),
    ("loop://", "ddp", "--backlight: backlight protocol 'ddp' is sent over UDP: the URL must be udp://HOST:PORT "
                       "(port 4048 by custom), not 'loop://'"),
])
def test_a_protocol_its_transport_cannot_carry_is_one_line(tmp_path, capsys, url, protocol, message):
    code = main(["hdr", "play", str(tmp_path / "no-result"), "--virtual", "--backlight", url, "--protocol", protocol])
    err = capsys.readouterr().err
    assert code == 2 and err.endswith(f"error: {message}\n") and err.count("\n") == 1


def test_hdr_play_streams_a_result_over_ddp(tmp_path, capsys, receiver):
    out = tmp_path / "result"
    (out / "lcd").mkdir(parents=True)
    grid = (40, 25)
    frames = [pattern(LEDS)[0], pattern(LEDS)[0][::-1]]
    for f in range(2):  # written with OpenCV and NumPy, not hwdisplay's writers
        assert cv2.imwrite(str(out / "lcd" / f"lcd_{f:03d}.png"), np.full((25, 40, 3), 30000, np.uint16))
    np.savetxt(out / "leds.csv", np.array(frames), delimiter=",", fmt="%.9f")
    (out / "result.json").write_text(json.dumps({"display": "hdr", "frames": 2, "led_grid": list(grid),
                                                 "lcd_size": [40, 25]}))
    assert main(["hdr", "play", str(out), "--virtual", "--backlight", receiver.url, "--protocol", "ddp",
                 "--frame-rate", "20"]) == 0
    shown, leds = [], bytearray(3 * LEDS)
    for p in map(ddp_parse, receiver.rest()):
        leds[p["offset"]:p["offset"] + p["length"]] = p["data"]
        if p["push"] and (not shown or shown[-1] != bytes(leds)):
            shown.append(bytes(leds))
    expected = [np.repeat(np.rint(f * 255).astype(np.uint8), 3).tobytes() for f in frames] + [bytes(3 * LEDS)]
    assert shown == expected  # both frames in order, then the blank at the end


# ---- serial baud rates: the prototype's baudrate, the protocol's customary default, the URL's ?baudrate= -----------

def write_prototype(path: Path, url: str, protocol: str, extra: str = "") -> Path:
    path.write_text(f"""
[[panels]]
name = "lcd"
resolution = [64, 36]
refresh_hz = 60

[backlight]
url = "{url}"
protocol = "{protocol}"
leds = [4, 2]
{extra}
""")
    return path


@pytest.mark.parametrize(("suffix", "extra", "speed"), [
    ("", "", termios.B115200),  # Adalight's customary rate
    ("", "baudrate = 57600", termios.B57600),  # the prototype's
    ("?baudrate=230400", "baudrate = 57600", termios.B230400),  # the URL's wins
])
def test_an_adalight_prototype_opens_its_port_at_its_baud_rate(tmp_path, suffix, extra, speed):
    master, slave = os.openpty()
    try:
        os.set_blocking(master, False)
        spec = load_prototype(write_prototype(tmp_path / "p.toml", os.ttyname(slave) + suffix, "adalight",
                                              extra)).backlight
        driver = open_backlight(spec)
        try:
            attrs = termios.tcgetattr(slave)  # the tty's settings as the port left them
            assert (attrs[4], attrs[5]) == (speed, speed)
            driver.submit(np.full(8, 0.5))
            assert driver.flush(2.0)
            time.sleep(0.05)
            assert drain(master).startswith(bytes([0x41, 0x64, 0x61, 0x00, 0x07, 0x52]))  # 'Ada', 8 LEDs
        finally:
            driver.close()
    finally:
        os.close(slave)
        os.close(master)


def test_native_keeps_its_rate_and_a_bad_baudrate_is_named(tmp_path):
    master, slave = os.openpty()
    try:
        from hwdisplay.drivers.backlight.transport import default_baudrate

        assert default_baudrate("native") == 1_000_000 and default_baudrate("tpm2") == 115_200
        with open_transport(os.ttyname(slave), baudrate=default_baudrate("native")):
            assert termios.tcgetattr(slave)[4] == termios.B1000000
    finally:
        os.close(slave)
        os.close(master)
    for value in ("0", "true", '"fast"', "1.5"):
        with pytest.raises(InputError, match=r"backlight\.baudrate must be a positive integer \(bits per second\)"):
            load_prototype(write_prototype(tmp_path / "p.toml", "virtual", "adalight", f"baudrate = {value}"))
    with pytest.raises(InputError, match=r"a serial port takes one option, \?baudrate=N .*not \?baud=9600"):
        check_play_options(None, backlight_url="/dev/ttyUSB0?baud=9600")
