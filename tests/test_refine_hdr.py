"""Camera-in-the-loop refinement of an HDR prototype (issue 20, item 6): the virtual rig's true PSF is wider than
the modelled one; refining the LCD from what the camera sees gains at least 1 dB at the captured positions and
loses nothing at a held-out one."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from hwdisplay.drivers.cameras import open_camera
from hwdisplay.drivers.cameras.bench import Bench
from hwdisplay.drivers.prototype import load_prototype
from test_calibrate_backlight import PROTOTYPE as BACKLIGHT_PROTOTYPE

from hwdisplay.displays.hdr import HDRDisplay
from hwdisplay.hdr import make_backlight
from hwdisplay.refine_hdr import poses_at, refine_hdr, verify_hdr

# the backlight test's prototype (a 160x120 LCD over 8x6 LEDs modelled with sigma 1.0), its LCD of gamma 2.2
PROTOTYPE = f'calibration = "profile.toml"\n{BACKLIGHT_PROTOTYPE}'

RIG = """
[camera]
resolution = [480, 360]
focal_px = 1500.0
position_mm = [15.0, 0.0, -300.0]
read_noise = 0.001
shot_noise = 0.002
bit_depth = 12
exposure = 0.9
supersample = 2
seed = 5
[panels.lcd]
gamma = 2.2
[backlight]
psf_sigma = 1.5
"""

CAPTURED = [(15.0, 0.0, -300.0), (-15.0, 5.0, -300.0)]
HELD_OUT = [(0.0, -10.0, -300.0)]


def target(height: int, width: int) -> np.ndarray:
    """A seeded HDR scene: three bright blobs over a dim gradient, 0.02-1 in display units."""
    rng = np.random.default_rng(7)
    yy, xx = np.mgrid[0:height, 0:width].astype(np.float64)
    image = 0.05 + 0.15 * xx / width
    for cx, cy, r in zip(rng.uniform(30, width - 30, 3), rng.uniform(25, height - 25, 3), rng.uniform(8, 14, 3),
                         strict=True):
        image += 0.8 * np.exp(-((xx - cx) ** 2 + (yy - cy) ** 2) / (2 * r * r))
    return np.repeat(np.clip(image, 0.02, 1.0)[..., None], 3, axis=2)


@pytest.mark.parametrize("leds", [True, False], ids=["leds-and-lcd", "lcd-only"])
def test_refine_hdr_with_a_wider_psf_than_modelled(tmp_path: Path, leds: bool):
    (tmp_path / "hdr.toml").write_text(PROTOTYPE)
    (tmp_path / "profile.toml").write_text("[lcd]\ngamma = 2.2\n")
    (tmp_path / "rig.toml").write_text(RIG)
    prototype = load_prototype(tmp_path / "hdr.toml")
    spec, lcd = prototype.backlight, prototype.lcd
    model = make_backlight(lcd.height, lcd.width, spec.leds, spec.psf_sigma)
    display = HDRDisplay(target(lcd.height, lcd.width), model, leakage=spec.leakage, lcd_bits=8)
    with Bench(prototype, open_camera(f"virtual:{tmp_path / 'rig.toml'}")) as bench:
        poses = poses_at(bench, CAPTURED + HELD_OUT, square_px=16)
        before = verify_hdr(bench, display, CAPTURED + HELD_OUT, poses, "open-loop")
        history = refine_hdr(bench, display, CAPTURED, poses[: len(CAPTURED)], rounds=4, leds=leds)
        after = verify_hdr(bench, display, CAPTURED + HELD_OUT, poses, "refined")
    gain = np.subtract(after, before)
    print(f"camera PSNR open loop {np.round(before, 2)}, refined {np.round(after, 2)} dB (captured, captured, "
          f"held out); loss per round {np.round(history.loss, 3)}")
    assert np.all(gain[: len(CAPTURED)] >= 1.0)
    assert gain[-1] >= -0.1


def test_hdr_result_verified_and_refined_into_a_normal_result(tmp_path: Path, capsys, monkeypatch):
    from hwdisplay.cli import main
    from hwdisplay.io.exr import write_exr
    from hwdisplay.io.hdr_results import read_hdr_result
    from hwdisplay.io.record import read_record
    from hwdisplay.verify_hdr import is_hdr_result

    monkeypatch.chdir(tmp_path)
    (tmp_path / "hdr.toml").write_text(PROTOTYPE)
    (tmp_path / "profile.toml").write_text("[lcd]\ngamma = 2.2\n")
    (tmp_path / "rig.toml").write_text(RIG)
    write_exr(tmp_path / "scene.exr", target(120, 160).astype(np.float32))
    assert main(["hdr", "synth", "scene.exr", "--prototype", "hdr.toml", "--out", "result", "--method", "greedy",
                 "--exposure", "1", "--quiet"]) == 0
    capsys.readouterr()
    assert is_hdr_result(tmp_path / "result")
    camera = ["--prototype", "hdr.toml", "--camera", "virtual:rig.toml", "--square-px", "16"]
    assert main(["verify", "result", *camera, "--out", "verify"]) == 0
    record = json.loads((tmp_path / "verify" / "verify.json").read_text())
    assert (tmp_path / "verify" / "error.png").is_file()
    positions = [arg for p in CAPTURED for arg in ("--position", ",".join(map(str, p)))]
    assert main(["refine", "result", *camera, "--out", "refined", "--rounds", "3", *positions]) == 0
    assert "camera PSNR" in capsys.readouterr().out
    psnr = np.asarray(read_record(tmp_path / "refined")["refine"]["camera_psnr_db"])
    print(f"verify {record['camera_psnr_db']} dB; refine per round {psnr.round(2).tolist()}")
    assert abs(psnr[0, 0] - record["camera_psnr_db"]) < 0.2  # the same open-loop result, seen from the same place
    assert np.all(psnr[-1] >= psnr[0] + 1.0)
    result = read_hdr_result(tmp_path / "refined")  # a normal HDR result, hdr play's input
    assert result.frames == 1 and result.lcd_size == (160, 120)
