"""The ``hwdisplay`` command: outputs of a run, help texts, and one-line errors for bad input."""

import json
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

from hwdisplay.cli import main
from hwdisplay.errors import InputError
from hwdisplay.io.images import read_exr, read_png, write_exr
from hwdisplay.metrics import psnr
from hwdisplay.scenes import open_scene

HISTORY_KEYS = {"iteration", "rays_rendered", "rays_used", "psnr_estimate_db", "psnr_db", "elapsed_s"}
SCENE = "builtin:planes?views_y=3&views_x=3&height=16&width=20"


def synth(tmp_path, *extra, scene=SCENE):
    out = tmp_path / "result"
    code = main(["synth", "--scene", scene, "--out", str(out), "--quiet", "--samples-per-iteration", "300",
                 "--max-iterations", "3", *extra])
    return code, out


@pytest.mark.drawn  # its figures drawn (tests/undrawn.py)
def test_synth_writes_a_complete_result(tmp_path):
    code, out = synth(tmp_path, "--evaluate", "--rank", "2")
    assert code == 0
    result = json.loads((out / "result.json").read_text())
    for key in ("display", "method", "scene", "seed", "rays_total", "rays_rendered", "rays_used", "psnr_db",
                "psnr_estimate_db", "wall_s", "render_s", "sample_s", "optimize_s", "iterations", "history"):
        assert key in result
    assert result["display"] == "dual-layer" and result["method"] == "adaptive" and result["scene"] == SCENE
    assert len(result["history"]) == result["iterations"] == 3
    assert all(HISTORY_KEYS <= set(h) for h in result["history"])
    assert result["psnr_db"] > 5
    layers = {p.name for p in (out / "layers").iterdir()}
    assert layers == {f"{n}_{m:02d}.{e}" for n in ("front", "back") for m in range(2) for e in ("png", "exr")} | {
        "layers.exr"}  # the multi-part EXR of every layer beside the per-subframe files
    png, exr = read_png(out / "layers" / "front_01.png"), read_exr(out / "layers" / "front_01.exr")
    h, w = result["display_config"]["layer_shape"]
    assert exr.shape == (h, w, 3) and exr.min() >= 0 and exr.max() <= 1
    raw = cv2.imread(str(out / "layers" / "front_01.png"), cv2.IMREAD_UNCHANGED)
    assert raw.dtype == np.uint16 and png.shape == exr.shape
    assert np.abs(raw[..., ::-1] / 65535.0 - exr).max() <= 0.5 / 65535 + 1e-6  # linear values, 16 bits
    assert len(list((out / "views").glob("perceived_*.png"))) == 5
    assert len(list((out / "views").glob("target_*.png"))) == 5
    for plot in ("density.png", "convergence.png"):
        assert cv2.imread(str(out / plot)).shape[0] > 100
    assert not list(tmp_path.glob(".result.*"))  # no temporary directories left


def test_rerun_replaces_a_result_atomically(tmp_path):
    synth(tmp_path)
    code, out = synth(tmp_path, "--method", "uniform")
    assert code == 0 and json.loads((out / "result.json").read_text())["method"] == "uniform"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["result"]


@pytest.mark.drawn  # its figures drawn (tests/undrawn.py)
def test_2d_slice_writes_epipolar_images(tmp_path):
    """A 2D slice's views are epipolar images, views × pixels: the target's is the scaled scene (rows shift
    from view to view), and the perceived one against it gives the recorded PSNR (to 8-bit rounding)."""
    spec = "builtin:slice2d?views=16&width=40"
    code, out = synth(tmp_path, "--evaluate", scene=spec)
    assert code == 0
    record = json.loads((out / "result.json").read_text())
    perceived, target = (read_png(out / "views" / f"{k}_epi.png") for k in ("perceived", "target"))
    assert perceived.shape == target.shape == (16, 40, 3)
    scene = open_scene(spec)
    want = scene.reference(np.arange(scene.lattice.size)).reshape(16, 40, 3) * record["target_scale"]
    np.testing.assert_allclose(target, want, atol=0.01)
    assert not np.allclose(target[0], target[-1], atol=0.05)  # the views see the planes shifted
    assert psnr(perceived.reshape(-1, 3), target.reshape(-1, 3)) == pytest.approx(record["psnr_db"], abs=0.3)


@pytest.mark.parametrize("args, message", [
    (["--scene", "builtin:nope"], "unknown built-in scene"),
    (["--scene", "builtin:planes?bogus=1"], "unknown option 'bogus'"),
    (["--scene", "builtin:planes?height=8&height=16"], "option 'height' given twice"),
    (["--scene", "/no/such/folder"], "/no/such/folder"),
    (["--ray-budget", "3"], "--ray-budget"),
    (["--rank", "0"], "--rank"),
    (["--samples-per-iteration", "0"], "--samples-per-iteration"),
    (["--layer-scale", "-1"], "--layer-scale"),
    (["--epsilon", "-1"], "--epsilon"),
    (["--seed", "-1"], "--seed"),
    (["--restart-below", "2"], "--restart-below"),
    (["--validation-rays", "100000"], "--validation-rays"),
    (["--ray-budget", "1e-9"], "--ray-budget"),
    (["--method", "full", "--ray-budget", "0.5"], "full renders every ray"),
    (["--target-psnr", "30", "--validation-rays", "1"], "--target-psnr needs at least 2 validation rays"),
    (["--layer-depths=1e12,0"], "--layer-depths"),
    (["--scene", "/no/such/folder"], "no such file or folder"),
    (["--sampler", "stratified", "--method", "uniform"], "adaptive's sampler"),
    (["--sampler", "stratified", "--uniform-share", "2"], "--uniform-share"),
    (["--prototype", "/no/such/proto.toml"], "error: --prototype /no/such/proto.toml: file not found"),
])
def test_bad_input_is_one_line_exit_2_and_nothing_written(tmp_path, capsys, args, message):
    out = tmp_path / "out"
    argv = ["synth", "--scene", SCENE, "--out", str(out), "--quiet", *args]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert message in err and len(err.splitlines()) == 1 and "Traceback" not in err
    assert list(tmp_path.iterdir()) == []


def test_bad_exr_target(tmp_path, capsys):
    views = np.full((2 * 4, 3 * 5, 3), 0.5, dtype=np.float32)
    views[3, 4, 1] = np.nan
    path = tmp_path / "lf.exr"
    write_exr(path, views, {"views_y": 2, "views_x": 3})
    assert main(["synth", "--scene", str(path), "--out", str(tmp_path / "out"), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "lf.exr" in err and "NaN" in err
    assert not (tmp_path / "out").exists()


def test_bad_layer_depths_and_unknown_choices_exit_2(tmp_path):
    # a malformed value fails in the parser (SystemExit 2), one the dual-layer display cannot take (one depth;
    # multilayer takes any count) in the display (status 2): the same for the user
    for args in (["--layer-depths", "1"], ["--layer-depths", "a,b"], ["--method", "magic"]):
        try:
            code = main(["synth", "--scene", SCENE, "--out", str(tmp_path / "o"), *args])
        except SystemExit as exit_:
            code = exit_.code
        assert code == 2
    assert not (tmp_path / "o").exists()


def test_console_script_help_and_error_without_traceback(tmp_path):
    exe = Path(sys.executable).with_name("hwdisplay")
    top = subprocess.run([exe, "--help"], capture_output=True, text=True)
    assert top.returncode == 0 and "synth" in top.stdout and "demo" in top.stdout
    helptext = subprocess.run([exe, "synth", "--help"], capture_output=True, text=True).stdout
    for option in ("--scene", "--method", "--rank", "--layer-depths", "--target-psnr", "--ray-budget",
                   "--max-iterations", "--samples-per-iteration", "--solver-iterations", "--seed", "--evaluate"):
        assert option in helptext
    bad = subprocess.run([exe, "synth", "--scene", str(tmp_path / "empty"), "--out", str(tmp_path / "o")],
                         capture_output=True, text=True)
    assert bad.returncode == 2 and "Traceback" not in bad.stderr and str(tmp_path / "empty") in bad.stderr
    debug = subprocess.run([exe, "--debug", "synth", "--scene", "builtin:nope", "--out", str(tmp_path / "o")],
                           capture_output=True, text=True)
    assert debug.returncode != 0 and "Traceback" in debug.stderr


def test_the_parser_loads_no_solver():
    """The argument parser (``--help``, ``--version``, a refused option) is built without SciPy, the numba
    kernels or matplotlib: a command that stops at its options starts in about a third of the time."""
    code = ("import sys; from hwdisplay.cli import build_parser; build_parser(); "
            "print(sorted(m for m in ('numba', 'scipy', 'matplotlib', 'hwdisplay.displays.kernels') "
            "if m in sys.modules))")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert (done.returncode, done.stdout) == (0, "[]\n"), done.stderr


@pytest.mark.parametrize("argv", [["--debug", "hdr", "synth", "NOPE.exr"], ["hdr", "--debug", "synth", "NOPE.exr"],
                                  ["hdr", "synth", "NOPE.exr", "--debug"], ["synth", "--scene", "NOPE", "--debug"]])
def test_debug_shows_the_error_itself_wherever_it_stands(tmp_path, argv):
    """``--debug`` before, between or after the (sub)commands re-raises instead of printing one line."""
    argv = [str(tmp_path / a) if a.startswith("NOPE") else a for a in argv]
    with pytest.raises(InputError, match="NOPE"):
        main([*argv, "--out", str(tmp_path / "o")])


def test_hdr_errors_name_the_hdr_command(tmp_path, capsys):
    assert main(["hdr", "synth", str(tmp_path / "NOPE.exr"), "--out", str(tmp_path / "o")]) == 2
    assert capsys.readouterr().err == f"hwdisplay hdr synth: error: {tmp_path / 'NOPE.exr'}: no such file\n"


@pytest.mark.parametrize("args", [["--layer-depths", "a,b"], ["--method", "magic"], ["--rank", "x"], ["--bogus"],
                                  ["--strata", "4,4,4"], ["--strata", "4,0,4,4"], ["--sampler", "magic"]])
def test_parser_errors_are_one_line(tmp_path, capsys, args):
    with pytest.raises(SystemExit) as exit_:
        main(["synth", "--scene", SCENE, "--out", str(tmp_path / "o"), *args])
    err = capsys.readouterr().err.strip()
    assert exit_.value.code == 2 and len(err.splitlines()) == 1 and err.startswith("hwdisplay") and ": error: " in err


def test_out_never_replaces_a_directory_that_holds_no_result(tmp_path, capsys, monkeypatch):
    precious = tmp_path / "data"
    precious.mkdir()
    (precious / "thesis.txt").write_text("mine")
    monkeypatch.chdir(precious)
    for out in (str(precious), ".", str(tmp_path)):
        assert main(["synth", "--scene", SCENE, "--out", out, "--quiet", "--max-iterations", "1"]) == 2
        assert "--out" in capsys.readouterr().err
    assert (precious / "thesis.txt").read_text() == "mine" and sorted(p.name for p in tmp_path.iterdir()) == ["data"]
    empty = tmp_path / "data" / "empty"
    empty.mkdir()
    assert main(["synth", "--scene", SCENE, "--out", str(empty), "--quiet", "--max-iterations", "1"]) == 0
    assert (empty / "result.json").is_file()


def test_out_in_an_unwritable_place_fails_before_any_work(tmp_path, capsys):
    assert main(["synth", "--scene", SCENE, "--out", "/proc/hwdisplay-out", "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "cannot write in /proc" in err and len(err.strip().splitlines()) == 1


@pytest.mark.drawn  # its figures drawn (tests/undrawn.py)
def test_an_exact_fit_reports_infinite_psnr(tmp_path, capsys):
    path = tmp_path / "black.exr"
    write_exr(path, np.zeros((3 * 4, 3 * 5, 3), dtype=np.float32), {"views_y": 3, "views_x": 3})
    out = tmp_path / "out"
    assert main(["synth", "--scene", str(path), "--method", "full", "--evaluate", "--max-iterations", "3",
                 "--out", str(out), "--quiet"]) == 0
    assert "PSNR inf dB" in capsys.readouterr().out
    result = json.loads((out / "result.json").read_text())
    assert result["psnr_db"] is None and np.all(np.asarray(read_exr(out / "layers" / "front_00.exr")) >= 0)


def test_no_validation_rays_means_no_estimate(tmp_path, capsys):
    code, out = synth(tmp_path, "--validation-rays", "0")
    assert code == 0 and "no estimate" in capsys.readouterr().out
    result = json.loads((out / "result.json").read_text())
    assert result["validation_rays"] == 0 and result["psnr_estimate_db"] is None


def test_huge_hci_grid_is_refused_before_allocating(tmp_path, capsys):
    folder = tmp_path / "hci"
    folder.mkdir()
    (folder / "parameters.cfg").write_text("[extrinsics]\nnum_cams_x = 100000\nnum_cams_y = 100000\n")
    for view in range(2):
        cv2.imwrite(str(folder / f"input_Cam{view:03d}.png"), np.zeros((4, 4, 3), np.uint8))
    assert main(["synth", "--scene", str(folder), "--out", str(tmp_path / "o"), "--quiet"]) == 2
    assert "input_Cam002.png: missing" in capsys.readouterr().err


def test_a_hot_pixel_that_would_darken_the_target_is_warned_about(tmp_path, capsys):
    """In-process: :func:`main` prints its warnings as the console script does (the console script's own
    one-line output is :func:`test_console_script_help_and_error_without_traceback`'s), then hands them on."""
    views = np.full((3 * 16, 3 * 20, 3), 0.5, dtype=np.float32)
    views[5, 7] = 1e4
    path = tmp_path / "hot.exr"
    write_exr(path, views, {"views_y": 3, "views_x": 3})
    with pytest.warns(UserWarning, match="99.9th percentile"):
        code = main(["synth", "--scene", str(path), "--out", str(tmp_path / "o"), "--quiet", "--max-iterations", "1"])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 0 and len(err) == 1 and err[0].startswith("hwdisplay: warning:")
    assert "99.9th percentile" in err[0]
    assert json.loads((tmp_path / "o" / "result.json").read_text())["target_scale"] == pytest.approx(1e-4)


@pytest.mark.parametrize("args, message", [(["--still-weight=inf"], "--still-weight must be finite"),
                                           (["--warm-prior=nan"], "--warm-prior must be finite"),
                                           (["--rank", "0"], "--rank must be at least 1")])
def test_bad_animate_options(tmp_path, capsys, args, message):
    out = tmp_path / "anim"
    assert main(["animate", "--scene", "builtin:moving?frames=2&views_y=3&views_x=3&height=8&width=8", "--out",
                 str(out), "--quiet", *args]) == 2
    err = capsys.readouterr().err.strip()
    assert message in err and len(err.splitlines()) == 1 and not out.exists()


def test_a_folder_without_numbered_frames_is_refused_naming_the_option(tmp_path, capsys):
    """open_sequence's error names the field scene, which animate writes as --scene."""
    (tmp_path / "empty").mkdir()
    assert main(["animate", "--scene", str(tmp_path / "empty"), "--out", str(tmp_path / "anim"), "--quiet"]) == 2
    assert capsys.readouterr().err == (f"hwdisplay animate: error: --scene {tmp_path / 'empty'}: no numbered frame "
                                       "folders (frame_00/, frame_01/, …)\n")
    assert not (tmp_path / "anim").exists()


def test_missing_parent_folders_of_out_are_made_when_the_result_is_written(tmp_path):
    out = tmp_path / "results" / "run1"
    code = main(["synth", "--scene", SCENE, "--out", str(out), "--quiet", "--max-iterations", "1"])
    assert code == 0 and (out / "result.json").is_file()
    (tmp_path / "file").write_text("")
    assert main(["synth", "--scene", SCENE, "--out", str(tmp_path / "file" / "x"), "--quiet"]) == 2


def test_the_stratified_sampler_is_refused_for_a_display_that_does_not_weight_its_samples(tmp_path, capsys):
    out = tmp_path / "out"
    assert main(["synth", "--display", "pixel-sharing", "--scene", "builtin:edges?height=48&width=64",
                 "--sampler", "stratified", "--out", str(out), "--quiet"]) == 2
    err = capsys.readouterr().err.strip()
    assert "--sampler stratified" in err and "pixel-sharing" in err and len(err.splitlines()) == 1
    assert not out.exists()


def test_synth_with_the_stratified_sampler_records_it(tmp_path):
    code, out = synth(tmp_path, "--sampler", "stratified", "--strata", "1,1,4,4", "--uniform-share", "0.5")
    assert code == 0
    options = json.loads((out / "result.json").read_text())["options"]
    assert (options["sampler"], options["strata"], options["uniform_share"]) == ("stratified", [1, 1, 4, 4], 0.5)


@pytest.mark.parametrize("args", [["--layers", "4"], ["--factor", "2"], ["--jumble", "mirror"], ["--sart-subsets", "4"],
                                  ["--print-dpi", "300"], ["--evaluate"], ["--evaluate", "final"],
                                  ["--display", "multilayer"], ["--smoothness", "1"]])
def test_animate_refuses_the_options_it_would_ignore(tmp_path, capsys, args):
    """animate solves dual-layer frames and always measures them: the multilayer and pixel-sharing options,
    ``--evaluate`` and ``--smoothness`` (the frames solve with their own proximal prior) are parser errors (one
    line, exit 2), not silently ignored."""
    out = tmp_path / "anim"
    with pytest.raises(SystemExit) as exit_:
        main(["animate", "--scene", "builtin:moving?frames=2&views_y=3&views_x=3&height=8&width=8", "--out",
              str(out), "--quiet", *args])
    err = capsys.readouterr().err.strip()
    assert exit_.value.code == 2 and len(err.splitlines()) == 1 and args[0] in err and not out.exists()


def test_the_commands_do_not_import_the_command_line():
    """The subcommands' modules stand below :mod:`hwdisplay.cli` (which assembles them): none imports it."""
    import ast

    import hwdisplay.commands

    folder = Path(hwdisplay.commands.__file__).parent
    for path in folder.glob("*.py"):
        for node in ast.walk(ast.parse(path.read_text())):
            names = [a.name for a in node.names] if isinstance(node, ast.Import) else \
                [node.module or ""] if isinstance(node, ast.ImportFrom) else []
            assert not any(n == "hwdisplay.cli" or n.startswith("hwdisplay.cli.") for n in names), path.name


def test_the_library_names_fields_and_the_command_line_writes_their_options():
    """An error of the library names fields (``field=``); the command line writes each as the option of the
    subcommand that sets it, a word of its own only (not inside a path), and keeps the fields through a pickle
    (a render worker's error)."""
    import pickle

    from hwdisplay.cli import build_parser, in_options
    from hwdisplay.errors import DeviceError

    parser = build_parser()

    def written(error, *command):
        return in_options(error, _subparser(parser, command))

    assert written(InputError("ray_budget is a fraction of the rays in (0, 1], got 3", field="ray_budget"),
                   "synth") == "--ray-budget is a fraction of the rays in (0, 1], got 3"
    assert written(InputError("/x/prototype.toml: panel lcd is 8x8 (synthesize with prototype, or fix it)",
                              field="prototype"), "play") == \
        "/x/prototype.toml: panel lcd is 8x8 (synthesize with --prototype, or fix it)"
    twice = InputError("sampler stratified weights its samples; use sampler metropolis", field=("sampler", "sampler"))
    assert written(twice, "synth") == "--sampler stratified weights its samples; use --sampler metropolis"
    assert written(InputError("frames must be at least 1, got 0", field="frames"), "hdr", "play") == \
        "--frames must be at least 1, got 0"
    assert written(InputError("backlight_url: no such port", field="backlight_url"), "hdr", "play") == \
        "--backlight: no such port"
    assert written(DeviceError("no display (use virtual for the panel)", field="virtual"), "play") == \
        "no display (use --virtual for the panel)"
    assert written(InputError("seed must be >= 0", field="seed"), "monitors") == "seed must be >= 0"  # no --seed
    from hwdisplay.errors import FieldsNamed
    from hwdisplay.stops import STOP_FIELDS, STOP_WORDS

    stopped = FieldsNamed(STOP_WORDS["max-iterations"], field=STOP_FIELDS["max-iterations"])  # synth's summary line
    assert str(stopped) == "max_iterations ran out" and written(stopped, "synth") == "--max-iterations ran out"
    again = pickle.loads(pickle.dumps(InputError("layers must be 2-8", field="layers")))
    assert isinstance(again, InputError) and again.fields == ("layers",)


def _subparser(parser, names):
    import argparse

    for name in names:
        parser = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction)).choices[name]
    return parser


def test_the_library_names_no_command_line_options_in_its_errors():
    """Outside the command line (hwdisplay/cli.py, hwdisplay/commands/) an error names fields, never an option:
    no InputError, DeviceError, FieldWarning, memory-budget check or text given to an error-raising helper
    (``read_toml``, ``numbered``) of hwdisplay/ or drivers/ says one of the ``hwdisplay`` options (another
    program's, as in ``ray start --head``, aside); nor do the stop reasons' words (hwdisplay/stops.py) or a plot's
    labels (hwdisplay/plots.py, and what a ``*_plot`` call is given)."""
    import argparse
    import ast
    import re

    import hwdisplay
    from hwdisplay.cli import build_parser

    def options(parser):
        for action in parser._actions:
            if isinstance(action, argparse._SubParsersAction):
                for child in action.choices.values():
                    yield from options(child)
            yield from (o for o in action.option_strings if o.startswith("--"))

    ours = set(options(build_parser()))
    root = Path(hwdisplay.__file__).parent.parent
    option = re.compile(r"(?<![\w-])--[a-z][a-z0-9-]*")
    found = []
    for path in [*(root / "hwdisplay").rglob("*.py"), *(root / "drivers").rglob("*.py")]:
        relative = path.relative_to(root).as_posix()
        if relative == "hwdisplay/cli.py" or relative.startswith("hwdisplay/commands/"):
            continue
        words = relative in ("hwdisplay/stops.py", "hwdisplay/plots.py")  # every string but the docstrings
        tree = ast.parse(path.read_text())
        docstrings = {id(n.value) for n in ast.walk(tree) if isinstance(n, ast.Expr)}
        for node in ast.walk(tree):
            name = getattr(node, "func", None)
            name = getattr(name, "id", getattr(name, "attr", None))
            if words and isinstance(node, ast.Constant) and isinstance(node.value, str) and id(node) not in docstrings:
                said = [node]
            elif isinstance(node, ast.Call) and str(name).endswith("_plot"):
                said = [*node.args, *(k.value for k in node.keywords)]
            elif isinstance(node, ast.Call) and node.args and name in ("InputError", "DeviceError", "FieldWarning",
                                                                        "check_allocation", "read_toml", "numbered"):
                said = node.args  # read_toml's missing, numbered's where: the texts of the errors they raise
            else:
                continue
            text = " ".join(n.value for arg in said for n in ast.walk(arg) if isinstance(n, ast.Constant)
                            and isinstance(n.value, str))
            if ours.intersection(option.findall(text)):
                found.append(f"{relative}:{node.lineno}")
    assert found == [], found


def test_every_field_the_library_names_is_an_option_of_the_command_line():
    """Each ``field="…"`` of hwdisplay/ and drivers/ is the ``dest`` of an option of some subcommand, or in
    :data:`hwdisplay.cli.FIELD_OPTIONS`: the command line can write every field as its option."""
    import argparse
    import ast

    import hwdisplay
    from hwdisplay.cli import FIELD_OPTIONS, build_parser

    def dests(parser):
        for action in parser._actions:
            if isinstance(action, argparse._SubParsersAction):
                for child in action.choices.values():
                    yield from dests(child)
            yield action.dest

    known = set(dests(build_parser())) | set(FIELD_OPTIONS)
    root = Path(hwdisplay.__file__).parent.parent
    named = {}
    for path in [*(root / "hwdisplay").rglob("*.py"), *(root / "drivers").rglob("*.py")]:
        for node in ast.walk(ast.parse(path.read_text())):
            for keyword in getattr(node, "keywords", []) if isinstance(node, ast.Call) else []:
                if keyword.arg == "field":
                    for value in ast.walk(keyword.value):
                        if isinstance(value, ast.Constant) and isinstance(value.value, str):
                            named.setdefault(value.value, f"{path.relative_to(root)}:{node.lineno}")
    assert {field: where for field, where in named.items() if field not in known} == {}


def test_hdr_play_solves_frames_as_hdr_synth_does_with_its_defaults(tmp_path, capsys):
    """``hdr play FRAMES`` solves them first with ``hdr synth``'s defaults (its Settings, no argv made up and
    parsed): the same solution as ``hdr synth`` on the same frames, then played."""
    import re

    spec = "builtin:comet?frames=1&height=36&width=64"
    assert main(["hdr", "synth", spec, "--out", str(tmp_path / "o"), "--quiet"]) == 0
    synthesized = capsys.readouterr().out
    assert main(["hdr", "play", spec, "--virtual", "--frames", "2"]) == 0
    played = capsys.readouterr().out

    def solution(text):  # the summary line without its wall time and what follows it
        return re.sub(r", [\d.]+ s.*", "", text.splitlines()[0])

    assert "; playing it" in played and "hdr play:" in played
    assert solution(played) == solution(synthesized) and "log-luminance PSNR" in solution(played)
