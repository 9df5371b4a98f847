"""hwdisplay refine on the virtual rig (issue 20, item 6): a rig with defects the model lacks (a blur between the
layers, a contrast leak); the camera PSNR at the captured positions and at a held-out one."""

from __future__ import annotations

import json

from test_verify import IDEAL, verify  # bench: the session fixture (tests/conftest.py)

from hwdisplay.cli import main
from hwdisplay.io.record import read_record

DEFECTS = IDEAL + "[defects]\nscatter_sigma_px = 0.8\nleakage = 0.01\n"
CAPTURED = [(20.0, 0.0, -400.0), (-20.0, 0.0, -400.0)]
HELD_OUT = DEFECTS.replace("position_mm = [20.0, 0.0, -400.0]", "position_mm = [0.0, -12.0, -400.0]")


def test_refine_gains_a_db_where_it_looked_and_loses_nothing_held_out(bench, capsys):
    (bench / "defects.toml").write_text(DEFECTS)
    positions = [arg for p in CAPTURED for arg in ("--position", ",".join(f"{v:g}" for v in p))]
    assert main(["refine", str(bench / "result"), "--prototype", str(bench / "proto.toml"), "--camera",
                 f"virtual:{bench / 'defects.toml'}", "--profile", str(bench / "assumed.toml"), "--out",
                 str(bench / "refined"), "--rounds", "3", *positions]) == 0
    assert "camera PSNR" in capsys.readouterr().out
    record = read_record(bench / "refined")
    assert record["kind"] == "light-field" and record["display"] == "dual-layer"
    refined = record["refine"]
    assert len(refined["camera_psnr_db"]) == 5 and len(refined["positions_mm"]) == 2
    # the open-loop result, verified at each captured position, is the first measurement
    for n, position in enumerate(CAPTURED):
        rig = DEFECTS.replace("position_mm = [20.0, 0.0, -400.0]", f"position_mm = {list(position)}")
        before = verify(bench, rig, bench / "assumed.toml", f"open-{n}")["camera_psnr_db"]
        after = verify(bench, rig, bench / "assumed.toml", f"refined-{n}", result="refined")["camera_psnr_db"]
        assert after >= before + 1.0, (n, before, after)
    held_before = verify(bench, HELD_OUT, bench / "assumed.toml", "held-open")["camera_psnr_db"]
    held_after = verify(bench, HELD_OUT, bench / "assumed.toml", "held-refined", result="refined")["camera_psnr_db"]
    assert held_after >= held_before - 0.1, (held_before, held_after)
    # a normal result directory: play reads it on the prototype
    timing = ["--virtual", "--frames", "1", "--clock", "simulated", "--timing", str(bench / "timing.json")]
    assert main(["play", str(bench / "refined"), "--prototype", str(bench / "proto.toml"), *timing]) == 0
    json.dumps(refined)


def test_a_camera_that_cannot_move_is_refused_for_several_positions(bench, capsys):
    (bench / "shots").mkdir(exist_ok=True)
    assert main(["refine", str(bench / "result"), "--prototype", str(bench / "proto.toml"), "--camera",
                 f"folder:{bench / 'shots'}", "--virtual", "--out", str(bench / "never"), "--position", "0,0,-400",
                 "--position", "10,0,-400", "--capture-timeout", "0.5"]) == 2
    assert "cannot be moved" in capsys.readouterr().err
    assert not (bench / "never").exists()
