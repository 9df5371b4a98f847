"""HDR playback on the virtual panel with the backlight emulator (the firmware core on a pty) or a bare pty:
the LCD shows the result's LCD frames, the LEDs its levels (after the power cap), in order, blank at the end."""

from __future__ import annotations

import json
import os
import time
import warnings
from pathlib import Path

import numpy as np
import pytest
from hwdisplay.drivers.backlight.driver import power_cap
from hwdisplay.drivers.backlight.emulator import DeviceEmulator
from hwdisplay.drivers.backlight.protocol import make_protocol
from hwdisplay.drivers.calibration import PanelCalibration
from hwdisplay.drivers.hdr_loop import frame_hold
from ptys import drain

from hwdisplay.errors import DeviceError, InputError
from hwdisplay.hdr_play import open_backlight, play_result, read_hdr_result
from hwdisplay.io.images import write_png_levels

W, H = 64, 36
GRID = (4, 2)
K = GRID[0] * GRID[1]
F = 3
CAP = 0.5


def write_hdr_result(out: Path, frames: int = F, size: tuple[int, int] = (W, H), grid: tuple[int, int] = GRID,
                     leds: int | None = None, seed: int = 0) -> tuple[list[np.ndarray], np.ndarray]:
    """A small HDR result in `hdr synth`'s format; returns (LCD uint16 levels per frame, LED levels)."""
    rng = np.random.default_rng(seed)
    k = grid[0] * grid[1] if leds is None else leds
    (out / "lcd").mkdir(parents=True)
    lcd = []
    for f in range(frames):
        levels = np.rint(rng.uniform(0, 1, (size[1], size[0], 3)) * 65535).astype(np.uint16)
        write_png_levels(out / "lcd" / f"lcd_{f:03d}.png", levels)
        lcd.append(levels)
    levels = np.round(rng.uniform(0.2, 1.0, (frames, k)), 6)
    levels[:, 0] = (np.arange(frames) + 1) / 10  # LED 0 names the frame
    np.savetxt(out / "leds.csv", levels, delimiter=",", fmt="%.6f")
    (out / "result.json").write_text(json.dumps({"display": "hdr", "frames": frames, "led_grid": list(grid),
                                                 "lcd_size": list(size), "psnr_db": 30.0}))
    return lcd, levels


def write_prototype(path: Path, url: str, protocol: str = "native", leds: tuple[int, int] = GRID) -> Path:
    path.write_text(f"""
name = "hdr test"
[[panels]]
name = "lcd"
resolution = [{W}, {H}]
refresh_hz = 60

[backlight]
url = "{url}"
protocol = "{protocol}"
leds = [{leds[0]}, {leds[1]}]
max_total = {CAP}
max_per_led = 0.9
""")
    return path


@pytest.fixture
def result(tmp_path):
    out = tmp_path / "result"
    lcd, leds = write_hdr_result(out)
    return out, lcd, leds


def test_frame_hold():
    assert frame_hold(60, None) == 1 and frame_hold(60, 20) == 3 and frame_hold(60, 24) == 2
    assert frame_hold(60, 200) == 1
    with pytest.raises(InputError, match="^frame_rate must be"):
        frame_hold(60, 0)


def test_native_backlight_and_virtual_lcd_change_together(result, tmp_path):
    out, lcd, leds = result
    scanned = []
    with DeviceEmulator(K) as emu:
        proto = write_prototype(tmp_path / "p.toml", emu.path)
        report = play_result(out, proto, virtual=True, frame_rate=20,
                             on_flip=lambda flip: scanned.append((flip.frame, flip.first, flip.scanned["lcd"].copy())))
        assert emu.wait_for(lambda: emu.blanked, 2.0)
        shown = [f.levels for f in emu.frames]
        blanks = [b.reason for b in emu.blanks]
    # the LCD: every flip shows its frame's image (8-bit scan-out of the 16-bit levels, identity calibration)
    identity = PanelCalibration()
    assert [(f, first) for f, first, _ in scanned] == [(f, i == 0) for f in range(F) for i in range(3)]
    for f, _, image in scanned:
        np.testing.assert_array_equal(image, identity.scanout(lcd[f], (H, W)))
    # the LEDs: each frame once, in order, the exact 16-bit levels after the power cap
    expected = [power_cap(row, K, CAP, 0.9) for row in leds]
    assert len(shown) == F and all(np.array_equal(s, e) for s, e in zip(shown, expected, strict=True))
    assert all(int(s.astype(np.int64).sum()) <= int(CAP * 65535 * K) and s.max() <= int(0.9 * 65535) for s in shown)
    assert any(int(np.rint(row * 65535).sum()) > CAP * 65535 * K for row in leds)  # the cap did act
    assert blanks[-1] == "blank"  # closing the driver blanked the LEDs
    # the report
    assert report.frames_shown == F and report.flips == 3 * F and report.hold == 3 and report.frame_index == [0, 1, 2]
    assert all(np.array_equal(a, b) for a, b in zip(report.levels, leds, strict=True))
    assert all(np.array_equal(a, b) for a, b in zip(report.drive, expected, strict=True))
    s = report.driver_stats
    assert (s.submitted, s.acknowledged, s.dropped) == (F, F, 0) and s.capped >= 1
    assert "3 frame(s)" in report.text() and report.backend in ("osmesa", "egl")


@pytest.mark.parametrize("replug", [False, True])
def test_a_backlight_lost_mid_run_is_reported(result, tmp_path, capsys, replug):
    """The emulated backlight is unplugged during ``hdr play`` (and, in one case, plugged back in): the
    summary says how long the LCD was shown without its LEDs; a link still lost at the end is a device error
    (exit 1), one that came back a one-line warning (exit 0)."""
    import threading

    from hwdisplay.cli import main

    out, _, _ = result
    with DeviceEmulator(K, directory=tmp_path) as emu:
        proto = write_prototype(tmp_path / "p.toml", emu.path)
        def cable() -> None:  # pulled once the LEDs have shown a few frames; back 0.3 s later
            emu.wait_frames(3, 10.0)
            emu.unplug()
            if replug:
                time.sleep(0.3)
                emu.replug()

        threads = [threading.Thread(target=cable)]
        for t in threads:
            t.start()
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            code = main(["hdr", "play", str(out), "--prototype", str(proto), "--virtual", "--frame-rate", "20",
                         "--frames", "48"])
        for t in threads:
            t.join()
    captured = capsys.readouterr()
    assert "the backlight link was lost 1 time(s)" in captured.out
    # the driver's log lines are one-line warnings too: lost, and (replugged) re-opened
    assert "hwdisplay: warning: backlight at serial" in captured.err and " lost (" in captured.err
    if replug:
        assert code == 0 and "1 reconnect(s)" in captured.out and "re-opened after" in captured.err
        assert [str(w.message).split(":")[0] for w in caught] == [
            "the backlight link was lost 1 time(s) during playback"]
    else:
        assert code == 1 and "still lost at the end" in captured.out and not caught
        assert "device error: the backlight was lost and not back when playback ended" in captured.err
    assert all(line.startswith("hwdisplay") for line in captured.err.splitlines())


def test_an_unreachable_serial_port_fails_before_any_frame(result, tmp_path):
    out, _, _ = result
    proto = write_prototype(tmp_path / "p.toml", "serial:///dev/ttyDOESNOTEXIST")
    flips = []
    with pytest.raises(DeviceError, match="/dev/ttyDOESNOTEXIST"):
        play_result(out, proto, virtual=True, on_flip=flips.append)
    assert flips == []


def test_a_result_with_another_led_count_is_an_input_error(tmp_path):
    out = tmp_path / "result"
    write_hdr_result(out, grid=(3, 2))
    proto = write_prototype(tmp_path / "p.toml", "virtual")
    with pytest.raises(InputError, match=r"backlight has 8 LEDs \(4 x 2\) but the result has 6 LEDs"):
        play_result(out, proto, virtual=True)


def test_a_result_of_another_lcd_size_is_an_input_error(tmp_path):
    out = tmp_path / "result"
    write_hdr_result(out, size=(32, 18))
    proto = write_prototype(tmp_path / "p.toml", "virtual")
    with pytest.raises(InputError, match="'lcd' is 64x36 but the result's LCD frames are 32x18"):
        play_result(out, proto, virtual=True)


def test_not_an_hdr_result(result, tmp_path):
    out, _, _ = result
    (out / "result.json").write_text(json.dumps({"display": "dual_layer", "frames": 1}))
    with pytest.raises(InputError, match="display is 'dual_layer', not 'hdr'"):
        read_hdr_result(out)


def test_a_virtual_backlight_records_the_levels(result, tmp_path):
    out, lcd, leds = result
    proto = write_prototype(tmp_path / "p.toml", "serial:///dev/ttyDOESNOTEXIST")
    report = play_result(out, proto, backlight_url="virtual", virtual=True, frames=5, clock="simulated")
    assert report.driver_stats is None and report.frame_index == [0, 1, 2, 0, 1] and report.flips == 5
    assert all(np.array_equal(a, leds[f]) for a, f in zip(report.levels, report.frame_index, strict=True))
    assert "virtual backlight" in report.text()
    # without a prototype file: one LCD of the result's size and a virtual backlight of its grid
    alone = play_result(out, None, virtual=True, clock="simulated")
    assert alone.frame_index == [0, 1, 2] and alone.driver_stats is None
    with pytest.raises(InputError, match="prototype is needed"):
        play_result(out, None)


def test_adalight_over_a_plain_pty(result, tmp_path):
    out, _, leds = result
    master, slave = os.openpty()
    os.set_blocking(master, False)
    got = bytearray()
    try:
        proto = write_prototype(tmp_path / "p.toml", os.ttyname(slave), protocol="native")
        report = play_result(out, proto, protocol="adalight", virtual=True, frame_rate=20)
        got += drain(master)
    finally:
        os.close(slave)
        os.close(master)
    frames, i = [], 0
    while i < len(got):  # 'Ada', hi, lo, hi ^ lo ^ 0x55, then R G B per LED
        assert got[i:i + 3] == b"Ada"
        hi, lo, check = got[i + 3:i + 6]
        assert (hi << 8 | lo) == K - 1 and check == hi ^ lo ^ 0x55
        rgb = np.frombuffer(bytes(got[i + 6:i + 6 + 3 * K]), np.uint8).reshape(K, 3)
        assert (rgb == rgb[:, :1]).all()  # white LEDs: R = G = B
        frames.append(rgb[:, 0].astype(int))
        i += 6 + 3 * K
    assert len(frames) == F + 1 and not frames[-1].any()  # the frames in order, then blank
    for shown, row in zip(frames, leds, strict=False):
        capped = power_cap(row, K, CAP, 0.9) / 65535 * 255
        assert np.abs(shown - capped).max() <= 1.0  # 8 bits, dithered
    reference = make_protocol("adalight", K)
    expected = b"".join(reference.frame(power_cap(row, K, CAP, 0.9), 0) for row in leds) + reference.blank(0)
    assert bytes(got) == expected
    assert report.driver_stats.sent == F and report.frames_shown == F


def test_open_backlight(tmp_path):
    from hwdisplay.drivers.prototype import load_prototype

    spec = load_prototype(write_prototype(tmp_path / "p.toml", "virtual")).backlight
    assert open_backlight(spec, None, None) is None
    with pytest.raises(InputError, match="protocol must be one of") as error:
        open_backlight(spec, None, "dmx")
    assert error.value.fields == ("protocol",) and "--" not in str(error.value)
    with pytest.raises(DeviceError, match="/dev/ttyDOESNOTEXIST"):
        open_backlight(spec, "/dev/ttyDOESNOTEXIST", None)
    with DeviceEmulator(K + 1) as emu, pytest.raises(DeviceError, match=f"has {K + 1} LEDs"):
        open_backlight(spec, emu.path, None)
    with DeviceEmulator(K) as emu:
        driver = open_backlight(spec, emu.path, None)
        try:
            assert driver.led_count == K and (driver.max_total, driver.max_per_led) == (CAP, 0.9)
        finally:
            driver.close()


def test_a_result_of_more_leds_than_a_protocol_carries_is_one_line(tmp_path, capsys):
    """An HDR result of 4608 LEDs (hdr synth refuses such a grid now; an older or hand-made result may have
    it) played on a real transport: one line, exit 2, before the port is opened."""
    from hwdisplay.cli import main

    out = tmp_path / "many"
    write_hdr_result(out, frames=1, size=(128, 36), grid=(128, 36))
    assert main(["hdr", "play", str(out), "--virtual", "--backlight", "loop://", "--frames", "1"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "backlight loop://: LED count 4608: must be an integer from 1 to 4096" in err
    with pytest.raises(SystemExit) as exit_:  # an option error of the parser
        main(["hdr", "synth", "builtin:comet?frames=1&height=72&width=128", "--leds", "128x36", "--out",
              str(tmp_path / "o")])
    assert exit_.value.code == 2
    assert "4608 LEDs, more than the 4096 a backlight protocol carries" in capsys.readouterr().err


@pytest.mark.parametrize("error", [RuntimeError("boom"), KeyboardInterrupt()])
def test_an_error_mid_run_blanks_the_leds_and_closes_the_output(result, tmp_path, monkeypatch, error):
    """``play_result`` opened the backlight and the panels, so it closes both when a flip's hook fails:
    the error reaches the caller, the LEDs are blanked by the driver and the output is closed."""
    import hwdisplay.drivers.panels as panels

    import hwdisplay.hdr_play as hdr_play

    out, _, _ = result
    opened: dict[str, object] = {}

    class Watched(panels.VirtualOutput):
        def __init__(self, *args, **kwargs):
            super().__init__(*args, **kwargs)
            opened["output"] = self

    def watched_backlight(*args, **kwargs):
        opened["driver"] = driver = open_backlight(*args, **kwargs)
        return driver

    def fail(flip):
        if flip.index == 1:
            raise error

    monkeypatch.setattr(panels, "VirtualOutput", Watched)
    monkeypatch.setattr(hdr_play, "open_backlight", watched_backlight)
    with DeviceEmulator(K) as emu:
        with pytest.raises(type(error)):
            play_result(out, write_prototype(tmp_path / "p.toml", emu.path), virtual=True, clock="simulated",
                        on_flip=fail)
        assert opened["output"].closed and emu.wait_for(lambda: emu.blanked, 2.0)
        assert emu.blanks[-1].reason == "blank"
        with pytest.raises(DeviceError, match="closed"):
            opened["driver"].submit(np.zeros(K))


@pytest.mark.parametrize("error", [RuntimeError("boom"), KeyboardInterrupt()])
def test_the_hdr_loop_closes_nothing_it_did_not_open(result, tmp_path, error):
    """``play_hdr`` on an output and a driver its caller opened: an error mid-run propagates and leaves both
    open (the LEDs lit, the driver still taking frames) for the caller to close, which blanks the LEDs."""
    from hwdisplay.drivers.backlight.driver import BacklightDriver
    from hwdisplay.drivers.backlight.transport import open_transport
    from hwdisplay.drivers.hdr_loop import play_hdr
    from hwdisplay.drivers.panels import VirtualOutput
    from hwdisplay.drivers.prototype import load_prototype
    from hwdisplay.drivers.timing import VblankClock

    out, _, leds = result
    lcd = [levels / 65535.0 for levels in read_hdr_result(out).lcd]  # float transmittance
    prototype = load_prototype(write_prototype(tmp_path / "p.toml", "virtual"))

    def fail(flip):
        if flip.index == 1:
            raise error

    with DeviceEmulator(K) as emu:
        driver = BacklightDriver(open_transport(emu.path), make_protocol("native", K), K)
        output = VirtualOutput(prototype, 2, VblankClock(60, realtime=False))
        with pytest.raises(type(error)):
            play_hdr(output, lcd, leds, driver, on_flip=fail)
        assert not output.closed
        driver.submit(leds[2])  # still open: the caller's to close, and the LEDs still lit
        assert driver.flush(2.0) and emu.wait_for(lambda: not emu.blanked and emu.frames, 2.0)
        assert not emu.blanks or emu.blanks[-1].time < emu.frames[-1].time
        output.close()
        driver.close()
        assert emu.wait_for(lambda: emu.blanked, 2.0) and emu.blanks[-1].reason == "blank"


@pytest.mark.parametrize("size", [5, [64], [64, 36, 3], [64, "36"], [0, 36], [64, True], "64x36", None])
def test_a_malformed_lcd_size_is_an_input_error(result, size):
    out, _, _ = result
    meta = json.loads((out / "result.json").read_text())
    meta["lcd_size"] = size
    (out / "result.json").write_text(json.dumps(meta))
    if size is None:  # optional
        assert read_hdr_result(out).lcd_size == (W, H)
        return
    with pytest.raises(InputError, match=r"result\.json: lcd_size must be \[width, height\]"):
        read_hdr_result(out)


def test_hdr_play_of_a_malformed_result_exits_2(result, capsys):
    from hwdisplay.cli import main

    out, _, _ = result
    meta = json.loads((out / "result.json").read_text())
    (out / "result.json").write_text(json.dumps({**meta, "lcd_size": 5}))
    assert main(["hdr", "play", str(out), "--virtual"]) == 2
    assert "result.json: lcd_size" in capsys.readouterr().err


@pytest.mark.parametrize("url", ["zzz", "", "usb:xyz", "serial://", "loop://x", "socket://host", "socket://h:0",
                                 "rfc2217://h:70000", "ftp://x"])
def test_bad_backlight_urls_are_refused_before_the_result_is_read(tmp_path, url):
    from hwdisplay.drivers.backlight.transport import open_transport

    with pytest.raises(InputError):  # the transport refuses it too, with the same reasons
        open_transport(url)
    proto = write_prototype(tmp_path / "p.toml", "virtual")
    missing = tmp_path / "no-result"  # reading it would be an error of its own
    with pytest.raises(InputError, match="backlight_url: backlight URL") as error:
        play_result(missing, proto, backlight_url=url, virtual=True)
    assert error.value.fields == ("backlight_url",)  # hdr play writes it as --backlight


@pytest.mark.parametrize(("url", "kind", "port", "vid_pid"), [
    ("virtual", "virtual", "", (0, 0)),
    ("usb", "usb", "", (0x16C0, 0x05DC)),  # the firmware's default VID:PID
    ("usb:1234:abcd", "usb", "", (0x1234, 0xABCD)),
    ("/dev/ttyACM0", "serial", "/dev/ttyACM0", (0, 0)),
    ("COM3", "serial", "COM3", (0, 0)),
    ("serial:///dev/ttyACM0", "serial", "/dev/ttyACM0", (0, 0)),
    ("loop://", "serial", "loop://", (0, 0)),
    ("socket://localhost:5000", "serial", "socket://localhost:5000", (0, 0)),
    (" rfc2217://[::1]:4000 ", "serial", "rfc2217://[::1]:4000", (0, 0)),
])
def test_good_backlight_urls_are_parsed_to_what_is_opened(url, kind, port, vid_pid):
    from hwdisplay.drivers.backlight.transport import parse_transport_url

    address = parse_transport_url(url)
    assert (address.url, address.kind, address.port, (address.vid, address.pid)) == (url.strip(), kind, port, vid_pid)


def test_a_bad_url_in_the_prototype_is_named(result, tmp_path):
    out, _, _ = result
    proto = write_prototype(tmp_path / "p.toml", "zzz")
    with pytest.raises(InputError, match=r"p\.toml \[backlight\]\.url: backlight URL 'zzz'"):
        play_result(out, proto, virtual=True)


@pytest.mark.parametrize("rate", [float("inf"), float("nan"), 0, -5, 1e-320, 1e-4])
def test_frame_rate_must_be_finite_and_positive(result, tmp_path, rate):
    out, _, _ = result
    with pytest.raises(InputError, match="frame_rate"):
        play_result(out, write_prototype(tmp_path / "p.toml", "virtual"), virtual=True, frame_rate=rate)
