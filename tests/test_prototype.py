"""Prototype files and calibration profiles: the documented example loads, bad files are one clear line."""

import warnings
from pathlib import Path

import numpy as np
import pytest
from hwdisplay.drivers.calibration import PanelCalibration
from hwdisplay.drivers.prototype import load_prototype

from hwdisplay.errors import InputError

EXAMPLE = Path(__file__).resolve().parents[1] / "calibration" / "example-prototype.toml"

PANEL = """
[[panels]]
name = "{name}"
resolution = [64, 48]
refresh_hz = {hz}
"""


def write(tmp_path, text, name="p.toml"):
    path = tmp_path / name
    path.write_text(text)
    return path


def test_the_documented_example_loads():
    p = load_prototype(EXAMPLE)
    assert [s.name for s in p.panels] == ["front", "back"] and p.layout == "span" and p.refresh_hz == 120
    front, back = p.panels
    assert front.monitor == "DP-1" and front.resolution == (1920, 1080) and back.position_mm == 6.0
    assert not front.calibration.identity_lut and front.calibration.identity_warp
    assert back.calibration.homography[0, 2] == 1.5 and not back.calibration.identity_lut
    assert p.backlight is None
    assert front.calibration.lut[0, -1] == 65535 and front.calibration.lut[0, 0] == 0


def test_defaults_are_identity(tmp_path):
    p = load_prototype(write(tmp_path, PANEL.format(name="front", hz=60)))
    cal = p.panels[0].calibration
    assert cal.identity_lut and cal.identity_warp and cal.bits == 8 and cal.dither == "ordered"


@pytest.mark.parametrize("text, message", [
    ("layout = 'grid'\n" + PANEL.format(name="a", hz=60), "layout must be one of span, windows"),
    ("name = 'x'\n", "needs at least one \\[\\[panels\\]\\]"),
    (PANEL.format(name="a", hz=60) + PANEL.format(name="a", hz=60), "panel names must be unique"),
    (PANEL.format(name="a", hz=60) + PANEL.format(name="b", hz=120), "share one refresh rate"),
    (PANEL.format(name="a", hz=-1), "refresh_hz must be positive"),
    (PANEL.format(name="a", hz=0.001), "refresh_hz must be 1-1000 Hz, got 0.001"),
    (PANEL.format(name="a", hz=5000), "refresh_hz must be 1-1000 Hz"),
    ("[[panels]]\nname = 'a'\nresolution = [0, 5]\n", "resolution must be two positive integers"),
    ("[[panels]]\nname = 'a'\nresolution = [8, 8]\nbit_depth = 10\n", "bit_depth must be an integer 1-8"),
    ("[[panels]]\nname = 'a'\nresolution = [8, 8]\nbrightness = 3\n", "unknown key\\(s\\) brightness"),
    ("[[panels]]\nname = 'a'\n", "missing 'resolution'"),
    ("panels = [\n", "not valid TOML"),
    ("calibration = 'nope.toml'\n" + PANEL.format(name="a", hz=60), "nope.toml: calibration profile not found"),
])
def test_bad_prototype_files(tmp_path, text, message):
    with pytest.raises(InputError, match=message):
        load_prototype(write(tmp_path, text))


@pytest.mark.parametrize("profile, message", [
    ("[a]\ngamma = -1\n", "gamma must be a number from 0.1 to 10, or three"),
    ("[a]\ngamma = true\n", "gamma must be a number .* got True"),
    ("[a]\ngamma = '2.2'\n", "gamma must be a number .* got '2.2'"),
    ("[a]\ngamma = 1e308\n", "gamma must be a number"),
    ("[a]\ngamma = 1e-300\n", "gamma must be a number"),
    ("[a]\ngamma = [2.2, 2.2]\n", "or three of them \\(r, g, b\\), got \\[2.2, 2.2\\]"),
    ("[a]\ngamma = 2.2\nlut = 'x.csv'\n", "gamma or lut, not both"),
    ("[a]\nlut = 'x.csv'\n", "x.csv: file not found"),
    ("[a]\nhomography = [[1, 0], [0, 1]]\n", "finite 3x3"),
    ("[a]\nhomography = [[0, 0, 0], [0, 0, 0], [0, 0, 1]]\n", "singular"),
    ("[a]\nhomography = [[1, 0, 0], [0, 1, 0], [0.1, 0, -1]]\n", r"\[a\]\.homography: .* through infinity"),
    ("[a]\ndither = 'random'\n", "dither must be one of ordered, none"),
    ("[a]\nwarp = 1\n", "unknown key\\(s\\) warp"),
    ("[b]\ngamma = 2\n", "names panel\\(s\\) b"),
])
def test_bad_calibration_profiles(tmp_path, profile, message):
    write(tmp_path, profile, "profile.toml")
    with pytest.raises(InputError, match=message):
        load_prototype(write(tmp_path, "calibration = 'profile.toml'\n" + PANEL.format(name="a", hz=60)))


def test_a_homography_that_shows_nothing_of_the_layer_warns(tmp_path):
    """A warp that moves the whole panel off the image it shows (a translation by 10^6 pixels) is allowed
    but warned about when the prototype is read; a plain shift of a few pixels is not."""
    write(tmp_path, "[a]\nhomography = [[1, 0, 1e6], [0, 1, 0], [0, 0, 1]]\n", "profile.toml")
    with pytest.warns(UserWarning, match=r"\[a\]\.homography: .* outside the image it shows"):
        load_prototype(write(tmp_path, "calibration = 'profile.toml'\n" + PANEL.format(name="a", hz=60)))
    write(tmp_path, "[a]\nhomography = [[1, 0, 3], [0, 1, -2], [0, 0, 1]]\n", "profile.toml")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        load_prototype(write(tmp_path, "calibration = 'profile.toml'\n" + PANEL.format(name="a", hz=60)))


def test_lut_tables_must_be_monotone(tmp_path):
    write(tmp_path, "0\n0.6\n0.5\n1\n", "lut.csv")
    write(tmp_path, "[a]\nlut = 'lut.csv'\n", "profile.toml")
    with pytest.raises(InputError, match="non-decreasing"):
        load_prototype(write(tmp_path, "calibration = 'profile.toml'\n" + PANEL.format(name="a", hz=60)))


def test_check_layers_names_both_sizes(tmp_path):
    p = load_prototype(write(tmp_path, PANEL.format(name="front", hz=60)))
    p.check_layers({"front": (48, 64)})
    with pytest.raises(InputError, match="'front' is 64x48 but the result's front layer is 60x40"):
        p.check_layers({"front": (40, 60)})
    with pytest.raises(InputError, match="shows no layer of the result"):
        p.check_layers({"back": (48, 64)})


def test_calibration_rejects_bad_values():
    with pytest.raises(InputError, match="bit_depth must be 1-8"):
        PanelCalibration(bits=9)
    with pytest.raises(InputError, match="non-decreasing"):
        PanelCalibration(lut=np.tile(np.arange(65536, dtype=np.uint16)[::-1], (3, 1)))


# ---- the [backlight] table (HDR) -------------------------------------------------------------------------

HDR_EXAMPLE = Path(__file__).resolve().parents[1] / "calibration" / "example-hdr-prototype.toml"
LCD = "[[panels]]\nname = 'lcd'\nresolution = [64, 36]\nrefresh_hz = 60\n"


def hdr_file(tmp_path, backlight: str, panels: str = LCD):
    return write(tmp_path, panels + "\n[backlight]\n" + backlight)


def test_the_documented_hdr_example_loads():
    p = load_prototype(HDR_EXAMPLE)
    b = p.backlight
    assert [s.name for s in p.panels] == ["lcd"] and p.lcd.resolution == (1920, 1080) and p.refresh_hz == 60
    assert b.url == "serial:///dev/ttyACM0" and b.protocol == "native" and b.leds == (32, 18)
    assert (b.columns, b.rows, b.led_count) == (32, 18, 576)
    assert b.psf == "gaussian" and b.psf_path is None and b.psf_kernel() is None and b.psf_sigma == 1.0
    assert (b.leakage, b.peak_nits, b.max_total, b.max_per_led, b.lcd) == (0.001, 4000.0, 0.6, 1.0, "lcd")


def test_backlight_defaults_and_a_measured_psf(tmp_path):
    from hwdisplay.io.images import write_exr

    kernel = np.zeros((5, 7, 3), np.float32)
    kernel[2, 3] = 1.0
    kernel[1, 3] = 0.5
    write_exr(tmp_path / "psf.exr", kernel)
    b = load_prototype(hdr_file(tmp_path, "leds = [4, 2]\npsf = 'psf.exr'\n")).backlight
    assert (b.url, b.protocol, b.lcd, b.max_total, b.max_per_led) == ("virtual", "native", "lcd", 1.0, 1.0)
    assert b.psf_path == tmp_path / "psf.exr"
    k = b.psf_kernel()
    assert k.shape == (5, 7) and k[2, 3] == 1.0 and k[1, 3] == 0.5
    assert load_prototype(EXAMPLE).backlight is None


@pytest.mark.parametrize("backlight, message", [
    ("leds = [32, 18]\nled_count = 570\n", r"led_count = 570 but leds = \[32, 18\] is 32 x 18 = 576"),
    ("leds = [4, 2]\nbrightness = 1\n", r"unknown key\(s\) brightness"),
    ("leds = [4, 2]\npsf = 'measured.exr'\n", r"psf: file not found: .*measured.exr"),
    ("leds = [4, 2]\nprotocol = 'dmx'\n",
     "protocol must be one of native, adalight, tpm2, ddp, drgb, dnrgb, tpm2net, e131, got 'dmx'"),
    ("url = 'virtual'\n", "missing 'leds'"),
    ("leds = [4]\n", "leds must be two positive integers"),
    ("leds = [65, 2]\n", "more LEDs than the LCD 'lcd' has pixels"),
    ("leds = [4, 2]\nmax_total = 1.5\n", r"max_total must be in \[0, 1\]"),
    ("leds = [4, 2]\nmax_per_led = 'full'\n", "max_per_led must be a number"),
    ("leds = [4, 2]\nleakage = -0.1\n", "leakage must be in"),
    ("leds = [4, 2]\nleakage = 1.0\n", "backlight\\]?.leakage must be in \\[0, 1\\), got 1.0"),
    ("leds = [4, 2]\npsf_sigma = 0\n", "psf_sigma must be positive"),
    ("leds = [4, 2]\nurl = 3\n", "url must be a non-empty string"),
    ("leds = [4, 2]\nlcd = 'front'\n", "lcd must name a panel \\(lcd\\), got 'front'"),
])
def test_bad_backlight_tables(tmp_path, backlight, message):
    path = hdr_file(tmp_path, backlight)
    with pytest.raises(InputError, match=message) as info:
        load_prototype(path)
    assert str(path) in str(info.value)  # the file is named


def test_backlight_lcd_defaults(tmp_path):
    two = PANEL.format(name="front", hz=60) + PANEL.format(name="back", hz=60)
    with pytest.raises(InputError, match="lcd must name a panel \\(front, back\\), got 'lcd'"):
        load_prototype(hdr_file(tmp_path, "leds = [4, 2]\n", two))
    assert load_prototype(hdr_file(tmp_path, "leds = [4, 2]\nlcd = 'back'\n", two)).lcd.name == "back"
    one = PANEL.format(name="only", hz=60)
    assert load_prototype(hdr_file(tmp_path, "leds = [4, 2]\n", one)).backlight.lcd == "only"


def test_bad_measured_psf(tmp_path):
    from hwdisplay.io.images import write_exr

    write_exr(tmp_path / "even.exr", np.ones((4, 5, 3), np.float32))
    with pytest.raises(InputError, match="odd size, got 5x4"):
        load_prototype(hdr_file(tmp_path, "leds = [4, 2]\npsf = 'even.exr'\n"))
