"""The response step of calibration on the virtual rig (issue 20, item 2): the inverse response through a
gamma-encoding camera, its response removed by exposure bracketing."""

from __future__ import annotations

import json

import numpy as np
from hwdisplay.drivers.calibration import lut_from_table
from hwdisplay.drivers.prototype import load_prototype
from test_calibrate_geometry import PROTOTYPE, RIG, write

from hwdisplay.calibrate.response import drive_levels, inverse_lut
from hwdisplay.cli import main


def test_inverse_response_within_a_hundredth_of_a_drive_level_through_a_gamma_camera(tmp_path, capsys):
    # the geometry test's camera (response gamma 2.2, noise, distortion), smaller; panels of gamma 2.2 and 2.5
    rig = RIG.replace("[640, 480]", "[480, 360]").replace("1400.0", "1050.0").replace("supersample = 4",
                                                                                      "supersample = 2") \
        .replace("black_level = 0.02", "black_level = 0.0") \
        .replace("[panels.back]", "[panels.front]\ngamma = 2.2\n[panels.back]\ngamma = 2.5")
    proto, rig_path = write(tmp_path, rig)
    out = tmp_path / "profile.toml"
    assert main(["calibrate", "--prototype", str(proto), "--camera", f"virtual:{rig_path}", "--out", str(out),
                 "--keep-captures"]) == 0  # by default every step they support: no backlight, a camera's exposure
    assert "calibrate: steps geometry, response\n" in capsys.readouterr().out
    report = json.loads(out.with_suffix(".report.json").read_text())
    assert report["steps"] == ["geometry", "response"]
    kept = {p.stem for p in (tmp_path / "profile-captures").iterdir()}
    assert {"geometry-front", "geometry-back-negative", "response-flat-0", "response-back-3"} <= kept
    (tmp_path / "calibrated.toml").write_text(f'calibration = "profile.toml"\n{PROTOTYPE}')
    calibrated = load_prototype(tmp_path / "calibrated.toml")
    t = np.linspace(0.02, 1.0, 200)
    for name, gamma in (("front", 2.2), ("back", 2.5)):
        table = np.loadtxt(tmp_path / f"profile-{name}-inverse-response.csv", delimiter=",")
        assert np.all(np.diff(table, axis=0) >= 0)  # monotone
        rows = np.linspace(0.0, 1.0, len(table))
        for c in range(3):
            recovered = np.interp(t, rows, table[:, c])
            rms = float(np.sqrt(np.mean((recovered - t ** (1.0 / gamma)) ** 2)))
            assert rms < 0.01, (name, c, rms)
        assert np.allclose(report["response"][name]["gamma"], gamma, atol=0.05)
        # the profile's LUT is what play applies
        lut = calibrated.panel(name).calibration.lut
        np.testing.assert_array_equal(lut, lut_from_table(tmp_path / f"profile-{name}-inverse-response.csv"))


def test_inverse_lut_of_a_power_law_is_exact_and_monotone():
    drive = drive_levels(8)
    lut, gamma = inverse_lut(drive, drive ** 2.4)
    assert abs(gamma - 2.4) < 1e-9
    grid = np.linspace(0, 1, len(lut))
    np.testing.assert_allclose(lut, grid ** (1 / 2.4), atol=1e-9)
    noisy, _ = inverse_lut(drive, drive ** 2.4 * (1 + 0.02 * np.sin(np.arange(len(drive)) * 3)))
    assert np.all(np.diff(noisy) >= 0)
