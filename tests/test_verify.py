"""hwdisplay verify on the virtual rig (issue 20, item 5): a dual-layer result shown on a misregistered rig with
the wrong assumed gamma, on the same rig calibrated, and on an ideal rig; the camera PSNR of each."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from benchmarks.rigs import VIEWING, camera, panels
from hwdisplay.cli import main

PROTOTYPE = panels("verify test", VIEWING)  # two 320 x 240 panels 6 mm apart
# a distorted, noisy, gamma-encoding camera 20 mm off axis, 400 mm in front (about 1.3 camera px per panel px)
CAMERA = camera() + "[panels.front]\ngamma = 2.2\n"
IDEAL = CAMERA + "[panels.back]\ngamma = 2.2\n"
MISREGISTERED = CAMERA + "[panels.back]\noffset_px = [2.5, -1.5]\nrotation_deg = 0.3\ngamma = 2.5\n"
ASSUMED = "[front]\ngamma = 2.2\n[back]\ngamma = 2.2\n"  # what a lab would type in: 2.2 and no warp


def make_bench(folder: Path) -> Path:
    """``folder`` with the prototype, the assumed profile and a dual-layer result made for the prototype: the
    session fixture ``bench`` (tests/conftest.py) that this module and test_refine.py share (each test writes
    files of its own names beside them)."""
    (folder / "proto.toml").write_text(PROTOTYPE)
    (folder / "assumed.toml").write_text(ASSUMED)
    assert main(["synth", "--scene", "builtin:planes?views_y=5&views_x=5", "--prototype", str(folder / "proto.toml"),
                 "--out", str(folder / "result"), "--rank", "2", "--ray-budget", "0.11", "--quiet",
                 "--no-previews"]) == 0  # verify and refine read its layers and result.json, not its previews
    return folder


def verify(folder: Path, rig: str, profile: Path, name: str, result: str = "result") -> dict:
    (folder / f"{name}.toml").write_text(rig)
    out = folder / f"verify-{name}"
    assert main(["verify", str(folder / result), "--prototype", str(folder / "proto.toml"), "--camera",
                 f"virtual:{folder / f'{name}.toml'}", "--profile", str(profile), "--out", str(out)]) == 0
    return json.loads((out / "verify.json").read_text())


def test_calibrated_beats_uncalibrated_and_comes_within_a_db_of_an_ideal_rig(bench, capsys):
    uncalibrated = verify(bench, MISREGISTERED, bench / "assumed.toml", "uncalibrated")
    ideal = verify(bench, IDEAL, bench / "assumed.toml", "ideal")
    (bench / "misregistered.toml").write_text(MISREGISTERED)
    assert main(["calibrate", "--prototype", str(bench / "proto.toml"), "--camera",
                 f"virtual:{bench / 'misregistered.toml'}", "--out", str(bench / "lab.toml"), "--steps",
                 "geometry,response"]) == 0
    calibrated = verify(bench, MISREGISTERED, bench / "lab.toml", "calibrated")
    assert "camera PSNR" in capsys.readouterr().out
    u, c, i = (r["camera_psnr_db"] for r in (uncalibrated, calibrated, ideal))
    assert u + 3 < c, (u, c)
    assert c > i - 1.0, (c, i)
    assert i > 20  # the dual-layer display itself is seen
    for record in (uncalibrated, calibrated, ideal):
        assert 1.0 < record["radiometric_scale"] < 1.6  # about 1 / exposure: the capture's scale, fitted
        assert record["target_fraction_seen"] > 0.95
        assert np.linalg.norm(np.subtract(record["camera_position_mm"], [20, 0, -400])) < 5
    assert "homography warp" in calibrated["panels"][1]["calibration"]
    for image in ("captured.png", "seen.png", "target.png", "error.png"):
        assert (bench / "verify-calibrated" / image).is_file()


def test_a_camera_that_cannot_be_opened_is_a_device_error_before_anything_is_shown(bench, capsys, monkeypatch):
    from hwdisplay.drivers.cameras import bench as bench_module

    shown = []
    monkeypatch.setattr(bench_module, "VirtualOutput", lambda *a, **k: shown.append(a))
    status = main(["verify", str(bench / "result"), "--prototype", str(bench / "proto.toml"), "--camera", "uvc:97",
                   "--virtual", "--out", str(bench / "never")])
    assert status == 1 and "device error" in capsys.readouterr().err and shown == []
    assert not (bench / "never").exists()


def test_a_result_made_without_a_prototype_is_refused(bench, tmp_path, capsys):
    assert main(["synth", "--scene", "builtin:planes?views_y=3&views_x=3&height=20&width=20", "--out",
                 str(tmp_path / "plain"), "--rank", "1", "--max-iterations", "1", "--quiet"]) == 0
    (tmp_path / "rig.toml").write_text(IDEAL)
    assert main(["verify", str(tmp_path / "plain"), "--prototype", str(bench / "proto.toml"), "--camera",
                 f"virtual:{tmp_path / 'rig.toml'}"]) == 2
    assert "made without --prototype" in capsys.readouterr().err
