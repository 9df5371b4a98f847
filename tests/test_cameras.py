"""Cameras for calibration (issue 20, item 3): uvc through a fake VideoCapture, folder, the virtual rig."""

from __future__ import annotations

import sys
from pathlib import Path

import cv2
import numpy as np
import pytest
from hwdisplay.drivers.cameras import ExposureError, open_camera
from hwdisplay.drivers.cameras import bench as bench_module
from hwdisplay.drivers.cameras.bench import Bench
from hwdisplay.drivers.cameras.folder import FolderCamera
from hwdisplay.drivers.cameras.uvc import V4L2_MANUAL_EXPOSURE, UvcCamera
from hwdisplay.drivers.cameras.virtual import VirtualCamera
from hwdisplay.drivers.prototype import load_prototype

from benchmarks.rigs import panels
from hwdisplay.errors import DeviceError, InputError
from hwdisplay.rig import load_rig

PROTOTYPE = panels("camera test", resolution=(64, 48), pitch_mm=0.5, positions_mm=(0.0, 4.0))

RIG = """
[camera]
resolution = [96, 72]
focal_px = 200.0
position_mm = [0.0, 0.0, -100.0]
exposure = {exposure}
supersample = 2
seed = 1
[panels.back]
offset_px = [3.0, 0.0]
"""


class FakeCapture:
    """cv2.VideoCapture's surface: frames of value 10, 20, 30, … (8-bit BGR), properties recorded."""

    def __init__(self, index: int, opened: bool = True, value: int | None = None) -> None:
        self.opened, self.value, self.reads, self.props, self.released = opened, value, 0, {}, False

    def isOpened(self) -> bool:  # noqa: N802 (OpenCV's name)
        return self.opened

    def set(self, prop: int, value: float) -> bool:
        self.props[prop] = value
        return True

    def get(self, prop: int) -> float:
        return self.props.get(prop, 0.0)

    def read(self):
        self.reads += 1
        level = self.value if self.value is not None else 10 * self.reads
        return True, np.full((4, 6, 3), level, dtype=np.uint8)

    def release(self) -> None:
        self.released = True


def files(tmp_path: Path, exposure: float = 0.8) -> tuple[Path, Path]:
    (tmp_path / "proto.toml").write_text(PROTOTYPE)
    (tmp_path / "rig.toml").write_text(RIG.format(exposure=exposure))
    return tmp_path / "proto.toml", tmp_path / "rig.toml"


def test_uvc_turns_auto_exposure_off_drops_warmup_and_averages():
    made = []
    camera = UvcCamera(0, frames=4, warmup=3, exposure=50.0, capture=lambda i: made.append(FakeCapture(i)) or made[-1])
    with camera:
        image = camera.grab("flat")
        fake = made[0]
        assert fake.props[cv2.CAP_PROP_AUTO_EXPOSURE] == V4L2_MANUAL_EXPOSURE
        assert fake.props[cv2.CAP_PROP_EXPOSURE] == 50.0
        assert fake.reads == 7  # 3 dropped, 4 averaged
        camera.exposure = 200.0  # bracketing sets it on the device at once
        assert fake.props[cv2.CAP_PROP_EXPOSURE] == 200.0 and camera.exposure == 200.0
    assert fake.released
    # frames 4..7 of values 40, 50, 60, 70: their mean
    np.testing.assert_allclose(image, 55 / 255, rtol=1e-6)
    assert image.shape == (4, 6, 3) and image.dtype == np.float32


def test_uvc_saturated_and_dark_captures_say_which_way_to_change_the_exposure():
    for value, word in ((255, "decrease the exposure"), (2, "increase the exposure")):
        camera = UvcCamera(1, frames=2, warmup=0, capture=lambda i, v=value: FakeCapture(i, value=v))
        assert camera.exposure is None
        with camera, pytest.raises(ExposureError) as caught:
            assert camera.exposure is None  # the device reports none: the response step cannot bracket
            camera.capture("board")
        message = str(caught.value)
        assert word in message and "'board'" in message and "uvc:1" in message and "\n" not in message


def test_a_camera_that_cannot_be_opened_is_a_device_error_before_any_pattern_is_shown(tmp_path, monkeypatch):
    proto, _ = files(tmp_path)
    outputs = []
    monkeypatch.setattr(bench_module, "VirtualOutput", lambda *a, **k: outputs.append(a))
    camera = UvcCamera(7, capture=lambda i: FakeCapture(i, opened=False))
    with pytest.raises(DeviceError, match="uvc:7: cannot be opened"):
        Bench(load_prototype(proto), camera, virtual=True).open()
    assert outputs == []  # no panel was opened, so nothing was shown


def test_folder_camera_times_out_naming_the_file(tmp_path):
    camera = FolderCamera(tmp_path / "cam", timeout_s=0.2, poll_s=0.02)
    camera.open()
    camera.shown("geometry-front", {"front": np.zeros((4, 4, 3), np.uint16)}, None)
    assert (tmp_path / "cam/patterns/geometry-front/front.png").is_file()
    with pytest.raises(DeviceError) as caught:
        camera.grab("geometry-front")
    assert str(tmp_path / "cam/captures/geometry-front.png") in str(caught.value) and "timed out" in str(caught.value)


def test_folder_camera_reads_what_the_capture_command_writes_and_drops_stale_captures(tmp_path):
    source = tmp_path / "shot.png"
    cv2.imwrite(str(source), np.full((5, 7), 128, dtype=np.uint8))
    command = f"{sys.executable} -c \"import shutil, sys; shutil.copy({str(source)!r}, sys.argv[1])\" {{path}}"
    camera = open_camera(f"folder:{tmp_path / 'cam'}", capture_command=command, timeout_s=30)
    camera.open()
    stale = tmp_path / "cam/captures/flat.jpg"
    stale.write_bytes(b"old")
    camera.shown("flat", {"front": np.zeros((4, 4, 3), np.uint16)}, None)
    assert not stale.exists()
    image = camera.capture("flat")
    np.testing.assert_allclose(image, 128 / 255, rtol=1e-6)
    assert image.shape == (5, 7, 3)
    failing = open_camera(f"folder:{tmp_path / 'cam'}", capture_command="false {path}", timeout_s=30)
    with pytest.raises(DeviceError, match="failed with status 1"):
        failing.grab("flat")


def test_camera_specs_are_checked():
    for spec in ("webcam", "uvc:first", "virtual:", "folder"):
        with pytest.raises(InputError, match="^camera ") as error:
            open_camera(spec)
        assert error.value.fields == ("camera",)  # the command line writes it as --camera
    with pytest.raises(InputError, match="capture_command"):
        open_camera("uvc:0", capture_command="gphoto2 {path}")


def test_rig_file_is_checked(tmp_path):
    (tmp_path / "bad.toml").write_text("[camera]\nfocal = 3\n")
    with pytest.raises(InputError, match="unknown key"):
        load_rig(tmp_path / "bad.toml")
    (tmp_path / "bad.toml").write_text("[camera]\nposition_mm = [0, 0, 10]\n")
    with pytest.raises(InputError, match="in front of the panels"):
        load_rig(tmp_path / "bad.toml")
    with pytest.raises(InputError, match="not found"):
        load_rig(tmp_path / "missing.toml")


def test_virtual_camera_sees_the_misplaced_back_panel_and_its_exposure_is_checked(tmp_path):
    proto, rig = files(tmp_path)
    prototype = load_prototype(proto)
    white = {p.name: np.full((p.height, p.width, 3), 65535, np.uint16) for p in prototype.panels}
    with Bench(prototype, VirtualCamera(rig)) as bench:
        image = bench.capture("white", white)
        # on axis, 100 mm away, 200 px focal: camera x sees front pixel x - 16 (lit for x in 16..79) and, 104 mm
        # away, the ideal back pixel q = 1.04 (x - 48) + 32, where the back panel, offset 3 px right, shows its
        # pixel q - 3: lit for x from 20.12 (from 17.23 without the offset) on
        row = image[36, :, 0]
        lit = np.flatnonzero(row > 0.5)
        assert abs(float(row[48]) - 0.8) < 1e-3  # exposure 0.8 through the identity response, no noise
        assert lit[0] == 21 and lit[-1] == 79
        grey = {p.name: np.full((p.height, p.width, 3), 32768, np.uint16) for p in prototype.panels}
        darker = bench.capture("grey", grey, check=False)
        # each panel of gamma 2.2 at drive ~0.5: 0.218 each, 0.047 through both
        assert abs(float(darker[36, 48, 0]) / float(row[48]) - (128 / 255) ** 4.4) < 0.01
        bench.camera.exposure = 5.0
        with pytest.raises(ExposureError, match="decrease the exposure"):
            bench.capture("white", white)
        bench.camera.exposure = 0.01
        with pytest.raises(ExposureError, match="increase the exposure"):
            bench.capture("white", white)


def test_the_rigs_defects_leak_light_and_blur_between_the_layers(tmp_path):
    proto, _ = files(tmp_path)
    prototype = load_prototype(proto)
    half = np.full((48, 64, 3), 65535, np.uint16)
    half[:, 32:] = 0  # the back panel's right half closed
    images = {"front": np.full((48, 64, 3), 65535, np.uint16), "back": half}
    rows = {}
    for name, defects in (("ideal", ""), ("defects", "[defects]\nscatter_sigma_px = 3.0\nleakage = 0.01\n")):
        (tmp_path / f"{name}.toml").write_text(RIG.format(exposure=0.8) + defects)
        with Bench(prototype, VirtualCamera(tmp_path / f"{name}.toml")) as bench:
            bench.capture("half", images, check=False)
            rows[name] = bench.camera.radiance()[36]
    ideal, blurred = rows["ideal"][:, 0], rows["defects"][:, 0]
    assert ideal[70] == 0.0 and 0.009 < blurred[70] < 0.02  # closed: the leak (plus the blur's tail)
    # the edge (back pixel 32, ideal 35 with the offset: camera x 48 + 3 / 1.04 = 50.9) spread by the scatter
    assert np.count_nonzero((ideal > 0.05) & (ideal < 0.95)) <= 2
    assert np.count_nonzero((blurred > 0.05) & (blurred < 0.95)) >= 6
