"""``hwdisplay play``, ``dryrun`` and ``demo`` on the virtual panel: what was recorded is what was sent."""

import json
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest
from hwdisplay.drivers.calibration import PanelCalibration
from hwdisplay.drivers.sequence import read_result_layers
from undrawn import not_drawn

from hwdisplay import plots
from hwdisplay.cli import main
from hwdisplay.errors import DeviceError
from hwdisplay.io.images import read_png_levels

SCENE = "builtin:planes?views_y=5&views_x=5&height=24&width=32"
ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def result(tmp_path_factory):
    out = tmp_path_factory.mktemp("play") / "result"
    assert main(["synth", "--scene", SCENE, "--out", str(out), "--quiet", "--rank", "3", "--samples-per-iteration",
                 "600", "--max-iterations", "4", "--evaluate", "final", "--no-previews"]) == 0  # play reads none
    return out


def test_play_virtual_records_exactly_the_sent_subframes(result, tmp_path, capsys):
    record = tmp_path / "record"
    assert main(["play", str(result), "--virtual", "--frames", "3", "--record", str(record),
                 "--clock", "simulated", "--timing", str(tmp_path / "timing.json")]) == 0
    index = json.loads((record / "index.json").read_text())
    assert [(e["frame"], e["subframe"]) for e in index] == [(0, m) for _ in range(3) for m in range(3)]
    sequence = read_result_layers(result)
    identity = PanelCalibration()
    for entry in index:
        for name in ("front", "back"):
            shown = read_png_levels(record / f"{name}_{entry['flip']:06d}.png")
            sent = sequence.get(name, entry["frame"], entry["subframe"])
            np.testing.assert_array_equal(shown, identity.scanout(sent, sent.shape[:2]))
    timing = json.loads((tmp_path / "timing.json").read_text())
    assert timing["frames"] == 9 and timing["dropped"] == 0 and timing["refresh_hz"] == 60
    assert "9 flips at 60 Hz, 0 dropped" in capsys.readouterr().out


@pytest.mark.drawn  # its figures drawn (tests/undrawn.py)
def test_play_virtual_observe_reports_perceived_psnr(result, capsys):
    assert main(["play", str(result), "--virtual", "--frames", "1", "--observe", "--clock", "simulated"]) == 0
    observed = json.loads((result / "observer.json").read_text())
    expected = json.loads((result / "result.json").read_text())["psnr_db"]
    assert abs(observed["psnr_db"] - expected) < 0.1
    assert np.shape(observed["view_psnr_db"]) == (5, 5)
    assert (result / "view_psnr.png").is_file() and (result / "timing.json").is_file()
    assert "virtual observer on the 8-bit panels" in capsys.readouterr().out


def test_play_with_a_prototype_on_the_virtual_panel(result, tmp_path):
    """A prototype of 6-bit, 120 Hz panels: what the virtual panels scan out is the 6-bit reference scanout
    of the sent subframes (64 levels, dithered), and the timing record has the prototype's rate."""
    h, w = json.loads((result / "result.json").read_text())["display_config"]["layer_shape"]
    proto = tmp_path / "p.toml"
    proto.write_text("".join(f"[[panels]]\nname = '{n}'\nresolution = [{w}, {h}]\nrefresh_hz = 120\nbit_depth = 6\n"
                             for n in ("front", "back")))
    record = tmp_path / "record"
    assert main(["play", str(result), "--virtual", "--prototype", str(proto), "--frames", "2", "--record",
                 str(record), "--clock", "simulated", "--timing", str(tmp_path / "t.json")]) == 0
    assert json.loads((tmp_path / "t.json").read_text())["refresh_hz"] == 120
    sequence = read_result_layers(result)
    six = PanelCalibration(bits=6)
    index = json.loads((record / "index.json").read_text())
    assert len(index) == 2 * 3
    for entry in index:
        for name in ("front", "back"):
            shown = read_png_levels(record / f"{name}_{entry['flip']:06d}.png")
            sent = sequence.get(name, entry["frame"], entry["subframe"])
            np.testing.assert_array_equal(shown, six.scanout(sent, sent.shape[:2]))
            assert np.unique(shown).size <= 64


def run_bad(capsys, args):
    code = main(args)
    err = capsys.readouterr().err.strip()
    return code, err


def test_bad_playback_input_is_one_line_before_any_output(result, tmp_path, capsys):
    broken = tmp_path / "broken"
    broken.mkdir()
    (broken / "result.json").write_text((result / "result.json").read_text())
    (broken / "layers").mkdir()
    for p in (result / "layers").glob("*.png"):
        if p.name != "back_02.png":
            (broken / "layers" / p.name).write_bytes(p.read_bytes())
    record = tmp_path / "rec"
    code, err = run_bad(capsys, ["play", str(broken), "--virtual", "--record", str(record)])
    assert code == 2 and "back_02.png: subframe 2 of layer 'back' is missing" in err and "\n" not in err
    assert not record.exists()

    proto = tmp_path / "p.toml"
    proto.write_text("[[panels]]\nname = 'front'\nresolution = [10, 10]\n")
    code, err = run_bad(capsys, ["play", str(result), "--virtual", "--prototype", str(proto)])
    assert code == 2 and "'front' is 10x10 but the result's front layer is" in err

    code, err = run_bad(capsys, ["play", str(result)])
    assert code == 2 and "--prototype FILE" in err and "--virtual" in err
    code, err = run_bad(capsys, ["play", str(tmp_path / "nothing"), "--virtual"])
    assert code == 2 and "result directory not found" in err
    (tmp_path / "full").mkdir()
    (tmp_path / "full" / "x").write_text("")
    code, err = run_bad(capsys, ["play", str(result), "--virtual", "--record", str(tmp_path / "full")])
    assert code == 2 and "not an empty directory" in err
    code, err = run_bad(capsys, ["play", str(result), "--virtual", "--frames", "0"])
    assert code == 2 and "--frames must be at least 1" in err


def test_dryrun_reports_and_checks_the_prototype_before_work(tmp_path, capsys):
    out = tmp_path / "dry"
    assert main(["dryrun", "--scene", SCENE, "--out", str(out), "--quiet", "--samples-per-iteration", "600",
                 "--max-iterations", "3", "--frames", "2", "--clock", "simulated"]) == 0
    observed = json.loads((out / "observer.json").read_text())
    assert abs(observed["psnr_db"] - observed["numpy_psnr_db"]) < 0.1
    assert json.loads((out / "timing.json").read_text())["frames"] == 6
    proto = tmp_path / "p.toml"
    proto.write_text("[[panels]]\nname = 'front'\nresolution = [10, 10]\n")
    capsys.readouterr()
    code, err = run_bad(capsys, ["dryrun", "--scene", SCENE, "--out", str(tmp_path / "dry2"), "--quiet",
                                 "--prototype", str(proto)])
    assert code == 2 and "10x10" in err and not (tmp_path / "dry2").exists()


@pytest.mark.drawn  # its figures drawn (tests/undrawn.py)
def test_demo_ends_with_a_virtual_playback(tmp_path, capsys, monkeypatch):
    assert main(["demo", "--scene", SCENE, "--out", str(tmp_path / "demo"), "--quiet"]) == 0
    out = capsys.readouterr().out
    assert "virtual panel (" in out and "virtual observer on the 8-bit panels" in out
    assert json.loads((tmp_path / "demo" / "adaptive" / "timing.json").read_text())["frames"] == 30
    table = json.loads((tmp_path / "demo" / "demo.json").read_text())
    assert [(r["run"], r["method"], r["sampler"]) for r in table["runs"]] == [
        ("adaptive", "adaptive", "metropolis"), ("adaptive-stratified", "adaptive", "stratified"),
        ("uniform", "uniform", None)]
    adaptive, stratified, uniform = table["runs"]
    assert adaptive["rays_rendered_percent"] == pytest.approx(uniform["rays_rendered_percent"], abs=0.5)
    assert stratified["rays_rendered_percent"] == uniform["rays_rendered_percent"]
    assert stratified["iterations"] == uniform["iterations"]  # the same batches: as many solves
    options = json.loads((tmp_path / "demo" / "adaptive-stratified" / "result.json").read_text())["options"]
    assert options["sampler"] == "stratified"
    assert (tmp_path / "demo" / "convergence.png").is_file()  # the three runs and the uniform PSNR line
    # the second run replaces its own: the same files, its figures not drawn (their drawing is most of a demo's CPU)
    monkeypatch.setattr(plots, "_save", not_drawn)
    assert main(["demo", "--scene", SCENE, "--out", str(tmp_path / "demo"), "--quiet"]) == 0
    assert sorted(p.name for p in tmp_path.iterdir()) == ["demo"]


def test_demo_with_a_bad_scene_writes_nothing(tmp_path, capsys):
    code, err = run_bad(capsys, ["demo", "--scene", "builtin:nope", "--out", str(tmp_path / "demo"), "--quiet"])
    assert code == 2 and "builtin:nope" in err and list(tmp_path.iterdir()) == []


def test_shaders_ship_in_a_non_editable_install(tmp_path):
    """Build the wheel, install it into a bare directory and load every shader from there."""
    wheel_dir, target, source = tmp_path / "wheel", tmp_path / "site", tmp_path / "source"
    shutil.copytree(ROOT, source, ignore=shutil.ignore_patterns(".venv", ".git", "build", "*.egg-info", "__pycache__",
                                                                 "hwdisplay-demo", "benchmarks"))
    subprocess.run([sys.executable, "-m", "pip", "wheel", "-q", "--no-deps", "--no-build-isolation", "-w",
                    str(wheel_dir), str(source)], check=True, capture_output=True)
    wheel = next(wheel_dir.glob("hwdisplay-*.whl"))
    names = zipfile.ZipFile(wheel).namelist()
    assert {"hwdisplay/shaders/panel.vert", "hwdisplay/shaders/panel.frag",
            "hwdisplay/shaders/observer.frag"} <= set(names)
    assert not any(n.startswith(("shaders/", "drivers/")) for n in names)  # no global import names
    subprocess.run([sys.executable, "-m", "pip", "install", "-q", "--no-deps", "--no-compile", "--target", str(target),
                    str(wheel)], check=True, capture_output=True)  # as make install: modules compile on import
    code = "from hwdisplay import shaders; import sys; assert shaders.__file__.startswith(sys.argv[1]); " \
           "print(sum(len(shaders.source(n)) for n in shaders.SOURCES))"
    done = subprocess.run([sys.executable, "-c", code, str(target)], cwd=tmp_path, capture_output=True, text=True,
                          env={"PYTHONPATH": str(target), "PATH": "/usr/bin:/bin"})
    assert done.returncode == 0, done.stderr
    assert int(done.stdout) > 2000


def _copy_result(result, where):
    shutil.copytree(result, where)
    return where


def test_timing_never_overwrites_another_file(result, tmp_path, capsys):
    mine = tmp_path / "notes.txt"
    mine.write_text("mine")
    for target, message in ((mine, "not a timing record"), (tmp_path, "is a directory"),
                            (tmp_path / "gone" / "timing.json", "does not exist"),
                            (Path("/proc/timing.json"), "cannot write in /proc")):  # found before playing
        code, err = run_bad(capsys, ["play", str(result), "--virtual", "--frames", "1", "--timing", str(target),
                                     "--record", str(tmp_path / "rec")])
        assert code == 2 and message in err and len(err.splitlines()) == 1
    assert mine.read_text() == "mine" and not (tmp_path / "rec").exists()
    (tmp_path / "timing.json").write_text("{}")  # the name alone does not make a timing record
    code, err = run_bad(capsys, ["play", str(result), "--virtual", "--timing", str(tmp_path / "timing.json")])
    assert code == 2 and "not a timing record" in err
    again = tmp_path / "t1.json"  # an earlier record, under any name, is replaced
    for _ in range(2):
        assert main(["play", str(result), "--virtual", "--frames", "1", "--clock", "simulated",
                     "--timing", str(again)]) == 0


def test_prototype_files_that_are_not_text_or_not_finite_or_miss_a_layer(result, tmp_path, capsys):
    h, w = json.loads((result / "result.json").read_text())["display_config"]["layer_shape"]
    binary, infinite, front_only = tmp_path / "b.toml", tmp_path / "i.toml", tmp_path / "f.toml"
    binary.write_bytes(b"\xff\xfe[[panels]]")
    infinite.write_text("".join(f"[[panels]]\nname = '{n}'\nresolution = [{w}, {h}]\nrefresh_hz = inf\n"
                                for n in ("front", "back")))
    front_only.write_text(f"[[panels]]\nname = 'front'\nresolution = [{w}, {h}]\n")
    for proto, message in ((binary, "not a UTF-8 text file"), (infinite, "refresh_hz must be a finite number"),
                           (front_only, "no panel shows the result's layer(s) back")):
        code, err = run_bad(capsys, ["play", str(result), "--virtual", "--prototype", str(proto), "--frames", "1",
                                     "--record", str(tmp_path / "rec")])
        assert code == 2 and message in err and len(err.splitlines()) == 1
    assert not (tmp_path / "rec").exists()


def test_observe_checks_the_result_record_before_playing(result, tmp_path, capsys):
    copy = _copy_result(result, tmp_path / "r")
    summary = json.loads((copy / "result.json").read_text())
    del summary["target_scale"]
    (copy / "result.json").write_text(json.dumps(summary))
    code, err = run_bad(capsys, ["play", str(copy), "--virtual", "--observe", "--frames", "1",
                                 "--record", str(tmp_path / "rec")])
    assert code == 2 and "'target_scale'" in err and not (tmp_path / "rec").exists()


def test_a_dryrun_that_fails_while_playing_leaves_the_earlier_one_whole(tmp_path, capsys, monkeypatch):
    out = tmp_path / "dry"
    args = ["dryrun", "--scene", SCENE, "--out", str(out), "--quiet", "--max-iterations", "2", "--frames", "1"]
    assert main(args) == 0
    before = sorted(p.name for p in out.iterdir())
    assert {"observer.json", "timing.json", "view_psnr.png", "result.json"} <= set(before)

    def fail(*_, **__):
        raise DeviceError("the virtual panel went away")

    monkeypatch.setattr("hwdisplay.playback.play_virtual", fail)
    assert main(args) == 1
    assert sorted(p.name for p in out.iterdir()) == before and sorted(p.name for p in tmp_path.iterdir()) == ["dry"]
    code, err = run_bad(capsys, [*args, "--record", str(out / "rec")])
    assert code == 2 and "--record" in err


def test_result_records_that_disagree_with_their_layers_are_refused(result, tmp_path, capsys):
    for edit, message in (({"rank": 1.7}, "rank must be an integer >= 1"), ({"rank": True}, "rank must be"),
                          ({"layer_shape": [5, 22]}, "layer_shape is 22x5")):
        copy = _copy_result(result, tmp_path / f"r{len(list(tmp_path.iterdir()))}")
        summary = json.loads((copy / "result.json").read_text())
        summary["display_config"].update(edit)
        (copy / "result.json").write_text(json.dumps(summary))
        code, err = run_bad(capsys, ["play", str(copy), "--virtual", "--frames", "1"])
        assert code == 2 and message in err and len(err.splitlines()) == 1


def test_an_empty_lut_file_is_one_line(result, tmp_path, capsys):
    h, w = json.loads((result / "result.json").read_text())["display_config"]["layer_shape"]
    (tmp_path / "empty.csv").write_text("")
    (tmp_path / "profile.toml").write_text("[front]\nlut = 'empty.csv'\n")
    (tmp_path / "p.toml").write_text("calibration = 'profile.toml'\n" + "".join(
        f"[[panels]]\nname = '{n}'\nresolution = [{w}, {h}]\n" for n in ("front", "back")))
    code, err = run_bad(capsys, ["play", str(result), "--virtual", "--prototype", str(tmp_path / "p.toml")])
    assert code == 2 and "empty.csv" in err and len(err.splitlines()) == 1
