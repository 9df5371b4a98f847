"""Prototype files and calibration profiles: the documented example loads, bad files are one clear line."""

from pathlib import Path

import numpy as np
import pytest

from drivers.calibration import PanelCalibration
from drivers.prototype import load_prototype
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
    ("[a]\ngamma = -1\n", "gamma must be positive"),
    ("[a]\ngamma = 2.2\nlut = 'x.csv'\n", "gamma or lut, not both"),
    ("[a]\nlut = 'x.csv'\n", "x.csv: LUT file not found"),
    ("[a]\nhomography = [[1, 0], [0, 1]]\n", "finite 3x3"),
    ("[a]\nhomography = [[0, 0, 0], [0, 0, 0], [0, 0, 1]]\n", "singular"),
    ("[a]\ndither = 'random'\n", "dither must be one of ordered, none"),
    ("[a]\nwarp = 1\n", "unknown key\\(s\\) warp"),
    ("[b]\ngamma = 2\n", "names panel\\(s\\) b"),
])
def test_bad_calibration_profiles(tmp_path, profile, message):
    write(tmp_path, profile, "profile.toml")
    with pytest.raises(InputError, match=message):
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
