"""The geometry step of calibration on the virtual rig (issue 20, item 2): misplacement found, parallax apart."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest
from hwdisplay.drivers.cameras.bench import Bench
from hwdisplay.drivers.cameras.virtual import VirtualCamera
from hwdisplay.drivers.prototype import load_prototype

from benchmarks.rigs import camera, panels, table
from hwdisplay.calibrate.geometry import calibrate_geometry, corner_distance, trace_to_panel
from hwdisplay.errors import InputError

PROTOTYPE = panels("geometry test")  # two 320 x 240 panels 6 mm apart

# A distorted, noisy, gamma-encoding camera 20 mm off axis, 300 mm in front; the back panel misplaced.
RIG = camera(resolution=[640, 480], focal_px=1400.0, distortion=[-0.1, 0.02, 0.0, 0.0, 0.0],
             position_mm=[20.0, 0.0, -300.0], look_at_mm=[0.0, 0.0, 0.0], black_level=0.02, read_noise=0.003,
             shot_noise=0.005, bit_depth=10, supersample=4, blur_px=0.8) \
    + table("panels.back", {"offset_px": [2.5, -1.5], "rotation_deg": 0.3})


def write(tmp_path: Path, rig: str = RIG) -> tuple[Path, Path]:
    (tmp_path / "proto.toml").write_text(PROTOTYPE)
    (tmp_path / "rig.toml").write_text(rig)
    return tmp_path / "proto.toml", tmp_path / "rig.toml"


def test_misplaced_back_panel_is_recovered_within_a_third_of_a_pixel(tmp_path):
    proto, rig = write(tmp_path)
    prototype = load_prototype(proto)
    camera = VirtualCamera(rig)
    with Bench(prototype, camera) as bench:
        result = calibrate_geometry(bench, prototype)
    size = (320, 240)
    back, front = result.panels["back"], result.panels["front"]
    truth = camera.rig.truth("back").misplacement(size)
    assert back.corner_error_px(truth, size) < 0.3
    assert corner_distance(truth, np.eye(3), size) > 2.5  # the misplacement is a few pixels
    np.testing.assert_allclose(back.homography, back.fitted)
    # the front defines the frame: its own fit is the identity within 0.3 px, and it is written as the identity
    assert front.corner_error_px(np.eye(3), size) < 0.3
    np.testing.assert_array_equal(front.homography, np.eye(3))
    assert back.markers == 44 and back.markers_seen >= 40 and back.corners >= 60
    assert result.reprojection_px < 0.3
    assert np.linalg.norm(result.camera_position_mm - [20.0, 0.0, -300.0]) < 3.0
    # the known separation's parallax, not misplacement: the back corners taken as if on the front's plane are
    # off by the 20 mm offset's parallax of 6 mm, 20 / 300 * 6 / 0.2715 = 1.5 px
    flat = dataclasses.replace(prototype.panel("back"), position_mm=0.0)
    intrinsics = camera.intrinsics
    seen = result.captures["geometry-back"]
    assert seen.shape == (480, 640, 3) and "geometry-back-negative" in result.captures
    centre = np.array([[320.0, 240.0]])
    shift = trace_to_panel(prototype.panel("back"), centre, intrinsics, result.rotation, result.translation) \
        - trace_to_panel(flat, centre, intrinsics, result.rotation, result.translation)
    assert 1.2 < abs(shift[0, 0]) < 1.8
    json.dumps(result.report())


def test_a_board_not_found_names_the_panel_and_the_markers_seen(tmp_path):
    defocused = RIG.replace("blur_px = 0.8", "blur_px = 5.0").replace("[640, 480]", "[320, 240]") \
        .replace("1400.0", "700.0").replace("supersample = 4", "supersample = 1")
    proto, rig = write(tmp_path, defocused)
    prototype = load_prototype(proto)
    with Bench(prototype, VirtualCamera(rig)) as bench, pytest.raises(InputError) as caught:
        calibrate_geometry(bench, prototype)
    message = str(caught.value)
    assert "panel 'front'" in message and "of its 44 markers seen" in message and "\n" not in message


def test_calibrate_command_writes_the_profile_play_reads(tmp_path, capsys):
    from hwdisplay.cli import main

    quick = RIG.replace("[640, 480]", "[480, 360]").replace("1400.0", "1050.0").replace("supersample = 4",
                                                                                       "supersample = 3")
    proto, rig = write(tmp_path, quick)
    out = tmp_path / "lab" / "profile.toml"
    out.parent.mkdir()
    assert main(["calibrate", "--prototype", str(proto), "--camera", f"virtual:{rig}", "--out", str(out),
                 "--keep-captures", "--steps", "geometry"]) == 0
    assert "wrote" in capsys.readouterr().out
    report = json.loads(out.with_suffix(".report.json").read_text())
    assert report["geometry"]["reprojection_px"] < 0.5 and report["steps"] == ["geometry"]
    assert (tmp_path / "lab" / "profile-captures" / "geometry-back.png").is_file()
    # the prototype, pointed at the profile, now warps the back panel by the measured M
    (tmp_path / "calibrated.toml").write_text(f'calibration = "lab/profile.toml"\n{PROTOTYPE}')
    calibrated = load_prototype(tmp_path / "calibrated.toml")
    truth = VirtualCamera(rig).rig.truth("back").misplacement((320, 240))
    assert corner_distance(calibrated.panel("back").calibration.homography, truth, (320, 240)) < 0.4
    assert calibrated.panel("front").calibration.identity_warp


def test_calibrate_command_refuses_a_camera_it_cannot_open_before_showing_anything(tmp_path, capsys, monkeypatch):
    from hwdisplay.drivers.cameras import bench

    from hwdisplay.cli import main

    proto, _ = write(tmp_path)
    shown = []
    monkeypatch.setattr(bench, "VirtualOutput", lambda *a, **k: shown.append(a))
    status = main(["calibrate", "--prototype", str(proto), "--camera", "uvc:97", "--virtual", "--out",
                   str(tmp_path / "p.toml")])
    err = capsys.readouterr().err
    assert status == 1 and "device error" in err and "uvc:97: cannot be opened" in err
    assert shown == [] and not (tmp_path / "p.toml").exists()
    assert main(["calibrate", "--prototype", str(proto), "--camera", "uvc:0", "--steps", "geometry,backlight",
                 "--out", str(tmp_path / "p.toml")]) == 2
    assert "--steps backlight" in (err := capsys.readouterr().err) and "has no [backlight] table" in err
    assert main(["calibrate", "--prototype", str(proto), "--camera", "uvc:97", "--out",
                 str(tmp_path / "no" / "p.toml")]) == 2
    assert "does not exist" in capsys.readouterr().err and shown == []
    assert main(["calibrate", "--prototype", str(proto), "--camera", f"folder:{tmp_path / 'cam'}", "--virtual",
                 "--steps", "geometry,response", "--out", str(tmp_path / "p.toml")]) == 2
    assert "cannot set its exposure" in capsys.readouterr().err and shown == []
