"""One result schema for every kind of result (issue 16, item 6): each kind written and read back with its
``format_version``, the ``hwdisplay`` version and the command line that made it; a record of the previous
release (no header: format version 0) still reads and plays; a newer ``format_version`` is refused in one line
naming the field and both versions; a later kind of result is one :class:`ResultKind` registered."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from hwdisplay import __version__
from hwdisplay.cli import main
from hwdisplay.errors import InputError
from hwdisplay.io import record as records
from hwdisplay.io.record import FORMAT_VERSION, KINDS, ResultKind, open_result, read_record, record_kind

SCENE = "builtin:planes?views_y=3&views_x=3&height=8&width=8"
MOVING = "builtin:moving?frames=2&views_y=3&views_x=3&height=8&width=12"
HDR_STILL = "builtin:hdr?height=8&width=8"
HDR_MOVING = "builtin:comet?frames=2&height=8&width=16"
HEADER = ("format_version", "kind", "hwdisplay_version", "command_line")


def argvs(root: Path) -> dict[str, list[str]]:
    """The command line that makes each kind of result (an HDR still and an HDR animation apart)."""
    return {
        "light-field": ["synth", "--scene", SCENE, "--out", str(root / "light-field"), "--quiet",
                        "--max-iterations", "1", "--samples-per-iteration", "200"],
        "animation": ["animate", "--scene", MOVING, "--out", str(root / "animation"), "--quiet",
                      "--max-iterations", "1", "--samples-per-iteration", "200"],
        "hdr": ["hdr", "synth", HDR_STILL, "--leds", "2x2", "--method", "greedy", "--quiet", "--out",
                str(root / "hdr")],
        "hdr-animation": ["hdr", "synth", HDR_MOVING, "--leds", "4x2", "--method", "greedy", "--quiet", "--out",
                          str(root / "hdr-animation")],
    }


@pytest.fixture(scope="module")
def written(tmp_path_factory) -> dict[str, tuple[Path, list[str]]]:
    """Every kind of result, each written by its command line: name -> (directory, argv)."""
    root = tmp_path_factory.mktemp("kinds")
    made = {}
    for name, argv in argvs(root).items():
        assert main(argv) == 0, name
        made[name] = (root / name, argv)
    return made


def kind_of(name: str) -> str:
    return "hdr" if name.startswith("hdr") else name


def record_files(result: Path) -> list[Path]:
    """The records of a result directory: its own and, for an animation, each frame's."""
    return [result / "result.json", *sorted((result / "frames").glob("*/result.json"))]


@pytest.mark.parametrize("name", ["light-field", "animation", "hdr", "hdr-animation"])
def test_each_kind_is_read_back_with_its_format_version_version_and_command_line(written, name):
    result, argv = written[name]
    for path in record_files(result):
        record = read_record(path.parent)
        assert list(record)[:4] == list(HEADER)
        assert record["format_version"] == FORMAT_VERSION == 1 and record["hwdisplay_version"] == __version__
        assert record["command_line"] == ["hwdisplay", *argv]
        assert record["kind"] == ("light-field" if path.parent != result else kind_of(name))
    assert record_kind(read_record(result), result) == kind_of(name)
    stored = open_result(result)  # through the kind's own reader
    if kind_of(name) == "hdr":
        assert stored.frames == (2 if name == "hdr-animation" else 1) and stored.meta["kind"] == "hdr"
    else:
        assert stored.frames == (2 if name == "animation" else 1) and stored.names == ["front", "back"]


def strip_headers(result: Path, target: Path) -> Path:
    """A copy of ``result`` as the previous release wrote it: no header in any record (format version 0)."""
    shutil.copytree(result, target)
    for path in record_files(target):
        record = json.loads(path.read_text())
        path.write_text(json.dumps({k: v for k, v in record.items() if k not in HEADER}))
    return target


@pytest.mark.parametrize("name", ["light-field", "animation", "hdr-animation"])
def test_a_result_of_the_previous_release_still_reads_and_plays(written, tmp_path, name, capsys):
    result, _ = written[name]
    old = strip_headers(result, tmp_path / "old")
    assert "format_version" not in json.loads((old / "result.json").read_text())
    assert record_kind(read_record(old), old) == kind_of(name)  # told by display and folders
    if kind_of(name) == "hdr":
        new, was = open_result(result), open_result(old)
        assert np.array_equal(new.leds, was.leds)
        assert all(np.array_equal(a, b) for a, b in zip(new.lcd, was.lcd, strict=True))
        assert main(["hdr", "play", str(old), "--virtual", "--frames", "2"]) == 0
    else:
        new, was = open_result(result), open_result(old)
        assert all(np.array_equal(new.layers[n], was.layers[n]) for n in new.names)
        assert main(["play", str(old), "--virtual", "--frames", "2", "--clock", "simulated",
                     *(["--observe"] if name == "light-field" else [])]) == 0
    assert "virtual" in capsys.readouterr().out


def one_line_error(capsys, argv: list[str]) -> str:
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "Traceback" not in err, err
    return err


def set_field(path: Path, **fields: object) -> None:
    record = json.loads(path.read_text())
    path.write_text(json.dumps({**record, **fields}))


@pytest.mark.parametrize("name, where", [("light-field", "result.json"), ("animation", "result.json"),
                                         ("animation", "frames/001/result.json"), ("hdr", "result.json")])
def test_a_newer_format_version_is_refused_naming_the_field_and_both_versions(written, tmp_path, capsys, name,
                                                                             where):
    copy = shutil.copytree(written[name][0], tmp_path / "r")
    set_field(copy / where, format_version=FORMAT_VERSION + 1, hwdisplay_version="9.0.0")
    before = sorted(p.relative_to(copy) for p in copy.rglob("*"))
    play = ["hdr", "play"] if name == "hdr" else ["play"]
    err = one_line_error(capsys, [*play, str(copy), "--virtual", "--frames", "1"])
    assert err == (f"hwdisplay {' '.join(play)}: error: {copy / where}: format_version is {FORMAT_VERSION + 1} "
                   f"(written by hwdisplay 9.0.0), but this hwdisplay {__version__} reads format_version up to "
                   f"{FORMAT_VERSION}: upgrade hwdisplay to read it")
    assert sorted(p.relative_to(copy) for p in copy.rglob("*")) == before  # nothing played, nothing written


@pytest.mark.parametrize("fields, message", [
    ({"format_version": "1"}, 'format_version must be an integer >= 0, got "1"'),
    ({"format_version": True}, "format_version must be an integer >= 0, got true"),
    ({"format_version": -1}, "format_version must be an integer >= 0, got -1"),
    ({"kind": "hologram"}, 'kind must be one of light-field, animation, hdr, got "hologram"'),
    ({"hwdisplay_version": 1}, "hwdisplay_version must be a string, got 1"),
    ({"command_line": "hwdisplay synth"}, 'command_line must be a list of strings or null, got "hwdisplay synth"'),
    ({"command_line": ["hwdisplay", 2]}, 'command_line must be a list of strings or null, got ["hwdisplay", 2]'),
])
def test_a_malformed_header_is_refused_naming_the_field(written, tmp_path, fields, message):
    copy = shutil.copytree(written["light-field"][0], tmp_path / "r")
    set_field(copy / "result.json", **fields)
    with pytest.raises(InputError) as error:
        open_result(copy)
    assert str(error.value) == f"{copy / 'result.json'}: {message}"


@pytest.mark.parametrize("name, kind", [("light-field", "hdr"), ("light-field", "animation"), ("hdr", "light-field")])
def test_a_kind_its_fields_are_not_is_refused_before_playing(written, tmp_path, capsys, name, kind):
    copy = shutil.copytree(written[name][0], tmp_path / "r")
    set_field(copy / "result.json", kind=kind)
    play = ["hdr", "play"] if name == "hdr" else ["play"]
    err = one_line_error(capsys, [*play, str(copy), "--virtual", "--frames", "1"])
    prefix = f"hwdisplay {' '.join(play)}: error: {copy / 'result.json'}: "
    if kind == "animation":  # read as an animation: it has no frames
        assert err == prefix + "frames must be an integer >= 1, got null"
    else:
        assert err == prefix + f"kind is {kind!r}, but its fields are a {name} result's (the record was changed?)"


def test_the_library_records_the_callers_command_line_or_none(tmp_path):
    from hwdisplay.displays.dual_layer import DualLayerDisplay
    from hwdisplay.io.results import write_result
    from hwdisplay.scenes import open_scene
    from hwdisplay.synthesis import SynthesisOptions, synthesize

    scene = open_scene(SCENE)
    result = synthesize(scene, DualLayerDisplay.for_scene(scene, seed=0),
                        SynthesisOptions(samples_per_iteration=200, max_iterations=1, seed=0))
    write_result(result, tmp_path / "api")
    write_result(result, tmp_path / "notebook", command_line=("notebook.ipynb", "cell 3"))
    assert read_record(tmp_path / "api")["command_line"] is None
    assert read_record(tmp_path / "notebook")["command_line"] == ["notebook.ipynb", "cell 3"]
    header = records.write_record(tmp_path, "hdr", {"kind": "light-field", "format_version": 0, "frames": 1})
    assert header["kind"] == "hdr" and header["format_version"] == FORMAT_VERSION  # the header wins
    with pytest.raises(InputError, match="kind must be one of light-field, animation, hdr, got 'hologram'"):
        records.write_record(tmp_path, "hologram", {})


def read_toy(result_dir: Path) -> dict:
    """The reader of the toy kind: its record, checked."""
    record = read_record(result_dir)
    KINDS["toy"].check(record, Path(result_dir) / "result.json")
    return record


def write_toy(out: Path, value: int, command_line: list[str] | None = None) -> dict:
    """The writer of the toy kind: one number in its record."""
    out.mkdir()
    return records.write_record(out, "toy", {"value": value}, command_line)


def check_toy(record: dict, path: Path) -> int:
    if not isinstance(record.get("value"), int):
        raise InputError(f"{path}: value must be an integer, got {record.get('value')!r}")
    return record["value"]


@pytest.fixture
def toy_kind():
    kind = records.register_kind(ResultKind("toy", check_toy, f"{__name__}:write_toy", f"{__name__}:read_toy"))
    yield kind
    del KINDS["toy"]


def test_a_later_kind_is_one_registration_and_reads_through_the_same_reader(toy_kind, tmp_path):
    toy_kind.write(tmp_path / "t", 7, ["hwdisplay", "toy"])
    assert records.result_kind("toy") is toy_kind
    record = open_result(tmp_path / "t")
    assert record["value"] == 7 and record["kind"] == "toy" and record["command_line"] == ["hwdisplay", "toy"]
    set_field(tmp_path / "t" / "result.json", value="seven")
    with pytest.raises(InputError, match="value must be an integer"):
        open_result(tmp_path / "t")
    with pytest.raises(ValueError, match="a result kind 'toy' is registered already"):
        records.register_kind(ResultKind("toy", check_toy, "elsewhere:write", "elsewhere:read"))
