"""Camera in the loop on the virtual rig: ``hwdisplay verify`` and ``hwdisplay refine`` on a dual-layer result.

Two 320 x 240 panels 6 mm apart (0.2715 mm pitch, [viewing] 500 mm, 24° x 24°), a dual-layer result of
``builtin:planes`` at 5 x 5 views, rank 2, made with ``synth --prototype``; a distorted, noisy, gamma-encoding
512 x 384 camera 400 mm in front of the panels. Rigs:

* ``misregistered``: the back panel 2.5, -1.5 px off and turned 0.3°, of true gamma 2.5; verified through the
  profile a lab would type in (gamma 2.2, no warp: *uncalibrated*) and through ``calibrate --steps
  geometry,response`` (*calibrated*);
* ``ideal``: no misplacement, the true gamma 2.2 known;
* ``defects``: ideal placement, but a blur of 0.8 px between the layers and a leak of 1 % the model lacks:
  ``refine`` (3 rounds) at two positions 20 mm left and right of the axis; camera PSNR before and after at
  those, and at a held-out position 12 mm above the axis.

``python -m benchmarks.camera_loop``.
"""

from __future__ import annotations

import json
import tempfile
from pathlib import Path

from benchmarks.common import machine, table
from benchmarks.rigs import VIEWING, camera, panels  # the camera tests' rig too (tests/test_verify.py)
from hwdisplay.cli import main

PROTOTYPE = panels("camera loop benchmark", VIEWING)  # two 320 x 240 panels 6 mm apart
BACK = {"ideal": "[panels.back]\ngamma = 2.2\n",
        "misregistered": "[panels.back]\noffset_px = [2.5, -1.5]\nrotation_deg = 0.3\ngamma = 2.5\n",
        "defects": "[panels.back]\ngamma = 2.2\n[defects]\nscatter_sigma_px = 0.8\nleakage = 0.01\n"}
CAPTURED = ([20.0, 0.0, -400.0], [-20.0, 0.0, -400.0])
HELD_OUT = [0.0, -12.0, -400.0]


def _rig(folder: Path, kind: str, position: list[float]) -> Path:
    path = folder / f"{kind}-{'_'.join(f'{v:g}' for v in position)}.toml"
    path.write_text(camera(position_mm=position) + "[panels.front]\ngamma = 2.2\n" + BACK[kind])
    return path


def _verify(folder: Path, result: str, rig: Path, profile: Path) -> float:
    out = folder / f"verify-{result}-{rig.stem}-{profile.stem}"
    assert main(["verify", str(folder / result), "--prototype", str(folder / "proto.toml"), "--camera",
                 f"virtual:{rig}", "--profile", str(profile), "--out", str(out)]) == 0
    return json.loads((out / "verify.json").read_text())["camera_psnr_db"]


def run(folder: Path) -> tuple[list[list[object]], list[list[object]]]:
    """The verify and the refine tables' rows."""
    (folder / "proto.toml").write_text(PROTOTYPE)
    assumed = folder / "assumed.toml"
    assumed.write_text("[front]\ngamma = 2.2\n[back]\ngamma = 2.2\n")
    assert main(["synth", "--scene", "builtin:planes?views_y=5&views_x=5", "--prototype", str(folder / "proto.toml"),
                 "--out", str(folder / "result"), "--rank", "2", "--max-iterations", "10", "--quiet"]) == 0
    mis = _rig(folder, "misregistered", CAPTURED[0])
    assert main(["calibrate", "--prototype", str(folder / "proto.toml"), "--camera", f"virtual:{mis}", "--out",
                 str(folder / "lab.toml"), "--steps", "geometry,response"]) == 0
    verify_rows = [["misregistered, gamma 2.5", f"{_verify(folder, 'result', mis, assumed):.2f}",
                    f"{_verify(folder, 'result', mis, folder / 'lab.toml'):.2f}",
                    f"{_verify(folder, 'result', _rig(folder, 'ideal', CAPTURED[0]), assumed):.2f}"]]
    defects = _rig(folder, "defects", CAPTURED[0])
    positions = [a for p in CAPTURED for a in ("--position", ",".join(f"{v:g}" for v in p))]
    assert main(["refine", str(folder / "result"), "--prototype", str(folder / "proto.toml"), "--camera",
                 f"virtual:{defects}", "--profile", str(assumed), "--out", str(folder / "refined"), "--rounds", "3",
                 *positions]) == 0
    refine_rows = []
    for label, position in (("captured", CAPTURED[0]), ("captured", CAPTURED[1]), ("held out", HELD_OUT)):
        rig = _rig(folder, "defects", position)
        before, after = _verify(folder, "result", rig, assumed), _verify(folder, "refined", rig, assumed)
        refine_rows.append([f"{label} {position}", f"{before:.2f}", f"{after:.2f}", f"{after - before:+.2f}"])
    return verify_rows, refine_rows


def main_benchmark() -> None:
    """Print both tables."""
    with tempfile.TemporaryDirectory() as tmp:
        verify_rows, refine_rows = run(Path(tmp))
    print(f"camera in the loop on the virtual rig ({machine()})\n")
    print(table(["rig", "uncalibrated dB", "calibrated dB", "ideal rig dB"], verify_rows))
    print()
    print(table(["defects rig, refine at the captured positions", "open loop dB", "refined dB", "gain"],
                refine_rows))


if __name__ == "__main__":
    main_benchmark()
