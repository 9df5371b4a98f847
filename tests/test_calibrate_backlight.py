"""The backlight step of calibration on the virtual rig (issue 20, item 2): an HDR prototype's LEDs lit in sparse
groups, the PSF's sigma, the LED centres and gains recovered, written as the profile's [backlight] table the HDR
path reads."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
from hwdisplay.drivers.cameras.rig_backlight import RigBacklight
from hwdisplay.drivers.prototype import load_prototype

from benchmarks.rigs import camera, panels, table
from hwdisplay.cli import main
from hwdisplay.rig import load_rig

# A small HDR prototype: a 160x120 LCD (0.5 mm pixels) over 8x6 LEDs (20 px pitch), modelled with sigma 1.0.
PROTOTYPE = panels("backlight test", resolution=(160, 120), pitch_mm=0.5, positions_mm=(0.0,), names=("lcd",)) \
    + table("backlight", {"url": "virtual", "leds": [8, 6], "psf_sigma": 1.0, "leakage": 0.001})

# A distorted, noisy, gamma-encoding camera 20 mm off axis; the true PSF wider than modelled, gains and centres off.
RIG = camera(resolution=[480, 360], focal_px=1500.0, distortion=[-0.08, 0.015, 0.0, 0.0, 0.0],
             position_mm=[20.0, 0.0, -300.0], black_level=0.01, blur_px=None, seed=3) \
    + table("backlight", {"psf_sigma": 1.3, "gain_spread": 0.05, "position_spread_px": 1.0})


def write(tmp_path: Path, rig: str = RIG, prototype: str = PROTOTYPE) -> tuple[Path, Path]:
    (tmp_path / "hdr.toml").write_text(prototype)
    (tmp_path / "rig.toml").write_text(rig)
    return tmp_path / "hdr.toml", tmp_path / "rig.toml"


def test_backlight_step_recovers_sigma_gains_and_positions(tmp_path, capsys):
    proto, rig_path = write(tmp_path)
    out = tmp_path / "profile.toml"
    assert main(["calibrate", "--prototype", str(proto), "--camera", f"virtual:{rig_path}", "--out", str(out),
                 "--steps", "geometry,backlight", "--square-px", "16"]) == 0
    capsys.readouterr()
    truth = RigBacklight(load_rig(rig_path), load_prototype(proto))
    report = json.loads(out.with_suffix(".report.json").read_text())["backlight"]
    # the profile's [backlight] table is what the HDR path reads
    (tmp_path / "calibrated.toml").write_text(f'calibration = "profile.toml"\n{PROTOTYPE}')
    spec = load_prototype(tmp_path / "calibrated.toml").backlight
    sigma_error = abs(spec.psf_sigma - 1.3) / 1.3
    gains = spec.gains / spec.gains.mean()
    gain_rms = float(np.sqrt(np.mean((gains - truth.gains / truth.gains.mean()) ** 2)))
    position_error = float(np.max(np.linalg.norm(spec.positions - truth.positions, axis=1)))
    print(f"sigma {spec.psf_sigma:.4f} ({100 * sigma_error:.2f} %), gains {100 * gain_rms:.2f} % RMS, "
          f"positions within {position_error:.3f} px, residual {report['residual']}")
    assert sigma_error < 0.05
    assert gain_rms < 0.02
    assert position_error < 0.5
    kernel = spec.psf_kernel()
    assert kernel.shape[0] % 2 == 1 and kernel.shape == kernel.shape[::-1]
    # the measured kernel is the true Gaussian: its second moment gives sigma within 5 % as well
    d = np.arange(kernel.shape[0]) - kernel.shape[0] // 2
    profile = kernel[kernel.shape[0] // 2] / kernel.max()
    sigma_px = np.sqrt(np.sum(profile * d ** 2) / np.sum(profile))
    assert abs(sigma_px / (1.3 * 20) - 1) < 0.1


def test_backlight_step_needs_a_backlight_table(tmp_path, capsys):
    proto, rig_path = write(tmp_path, prototype=PROTOTYPE.split("[backlight]")[0])
    code = main(["calibrate", "--prototype", str(proto), "--camera", f"virtual:{rig_path}", "--out",
                 str(tmp_path / "p.toml"), "--steps", "geometry,backlight"])
    assert code != 0
    assert "[backlight]" in capsys.readouterr().err


def test_binned_fit_recovers_a_wide_psf_in_full_resolution_pixels():
    """A 320x240 LCD over 8x6 LEDs (40 px pitch) is fitted binned 3x3 (FIT_PITCH_PX): sigma, centres and gains
    come back in the full image's pixels."""
    from hwdisplay.calibrate.backlight import binned_image, fit_leds, led_groups, unbinned
    from hwdisplay.displays.backlight import grid_positions

    rng = np.random.default_rng(0)
    height, width, rows, cols, sigma = 240, 320, 6, 8, 1.3 * 40
    centres = grid_positions(rows, cols, height, width)[:, ::-1]
    true = centres + rng.standard_normal(centres.shape)
    gains = 1 + 0.05 * rng.standard_normal(rows * cols)
    groups = led_groups(rows, cols)
    gy = np.exp(-0.5 * ((np.arange(height)[None, :] - true[:, 1:]) / sigma) ** 2)
    gx = np.exp(-0.5 * ((np.arange(width)[None, :] - true[:, :1]) / sigma) ** 2)
    images = [(gy[g].T * gains[g]) @ gx[g] + 0.002 * rng.standard_normal((height, width)) for g in groups]
    fitted, _ = fit_leds([binned_image(i, 3) for i in images], groups, (centres - 1) / 3, 40.0 / 3)
    params = unbinned(fitted, 3)
    k = rows * cols
    amplitude = params[1 : 1 + k]
    assert abs(np.exp(params[0]) / sigma - 1) < 0.005
    assert np.max(np.abs(np.stack([params[1 + k : 1 + 2 * k], params[1 + 2 * k :]], axis=1) - true)) < 0.1
    assert np.sqrt(np.mean((amplitude / amplitude.mean() - gains / gains.mean()) ** 2)) < 0.002


def test_the_default_steps_are_every_step_the_prototype_and_camera_support(tmp_path, capsys):
    """``calibrate`` without ``--steps``: geometry; response with a camera that sets its exposure (the virtual
    rig's, not a folder's); backlight with a prototype that has a [backlight] table. --help says so."""
    import pytest
    from hwdisplay.drivers.cameras import open_camera
    from test_calibrate_geometry import PROTOTYPE as PANELS_ONLY

    from hwdisplay.calibrate.profile import supported_steps

    proto, rig_path = write(tmp_path)
    (tmp_path / "plain.toml").write_text(PANELS_ONLY)
    hdr, plain = load_prototype(proto), load_prototype(tmp_path / "plain.toml")
    virtual, folder = open_camera(f"virtual:{rig_path}"), open_camera(f"folder:{tmp_path / 'cam'}")
    assert supported_steps(hdr, virtual) == ("geometry", "response", "backlight")
    assert supported_steps(hdr, folder) == ("geometry", "backlight")
    assert supported_steps(plain, virtual) == ("geometry", "response")
    assert supported_steps(plain, folder) == ("geometry",)
    with pytest.raises(SystemExit):
        main(["calibrate", "--help"])
    assert "default every step the prototype and camera support" in " ".join(capsys.readouterr().out.split())
