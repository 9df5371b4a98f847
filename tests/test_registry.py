"""The display registry (hwdisplay/registry.py): every entry resolves, the command line is built from it, and a
display added as one module and one entry (tests/toy_display.py) runs synth -> play (virtual panel) -> observe
through the real command line."""

from __future__ import annotations

import dataclasses
import json
import re
from pathlib import Path

import numpy as np
import pytest
import toy_display

from hwdisplay import operators, registry
from hwdisplay.cli import build_parser, main
from hwdisplay.displays.base import DisplayModel
from hwdisplay.errors import InputError
from hwdisplay.io.images import read_png_levels
from hwdisplay.registry import DisplayEntry, DisplayOptions, option

ROOT = Path(__file__).resolve().parents[1]
SCENE = "builtin:planes?views_y=3&views_x=3&height=24&width=32"


@pytest.fixture
def toy():
    """The toy display registered for one test."""
    registry.register(toy_display.ENTRY)
    try:
        yield toy_display.ENTRY
    finally:
        registry.unregister(toy_display.NAME)


def _subparser(name: str):
    parser = build_parser()
    return next(a for a in parser._actions if a.dest == "command").choices[name]


@pytest.mark.parametrize("name", registry.names(None))
def test_every_entry_resolves_to_a_model_of_its_name_and_its_hooks(name):
    entry = registry.get(name)
    model = entry.get("model")
    assert issubclass(model, DisplayModel) and model.name == name
    assert callable(entry.get("writer")) and callable(entry.get("reader"))
    if entry.kind == "light-field":
        assert dataclasses.is_dataclass(entry.get("options")) and issubclass(entry.get("options"), DisplayOptions)
        for hook in ("construct", "geometry", "layer_names", "observer"):
            assert callable(entry.get(hook)), hook
        assert (ROOT / "shaders" / entry.shader).is_file()
        assert entry.get("layer_bytes") is None or entry.get("layer_bytes")(10, 2, 3, 4) > 0


def test_synth_offers_every_light_field_display_and_every_option_field_with_its_help():
    synth = _subparser("synth")
    display = next(a for a in synth._actions if a.dest == "display")
    assert tuple(display.choices) == registry.names() == ("dual-layer", "multilayer", "pixel-sharing")
    actions = {a.dest: a for a in synth._actions}
    for entry in registry.entries():
        for f in dataclasses.fields(entry.get("options")):
            assert actions[f.name].default == f.default and actions[f.name].help == f.metadata["help"], f.name
            assert actions[f.name].option_strings == [f"--{f.name.replace('_', '-')}"]


def test_a_malformed_value_of_an_option_field_is_one_line_naming_it(capsys):
    with pytest.raises(SystemExit) as exit_:
        main(["synth", "--scene", SCENE, "--out", "x", "--layer-depths", "1,b"])
    assert exit_.value.code == 2
    assert "argument --layer-depths: expected comma-separated numbers D1,D2,…, got '1,b'" in capsys.readouterr().err


def test_an_unknown_or_twice_registered_display_is_refused_by_name(toy):
    with pytest.raises(InputError, match=r"display must be one of dual-layer, multilayer, pixel-sharing, hdr, "
                                         r"toy-layer, got 'nope'"):
        registry.get("nope")
    with pytest.raises(InputError, match="display must be one of hdr, got 'dual-layer'"):
        registry.get("dual-layer", "hdr")
    with pytest.raises(ValueError, match="registered already"):
        registry.register(toy_display.ENTRY)


def test_two_displays_declaring_one_option_differently_are_refused():
    @dataclasses.dataclass
    class Clash(DisplayOptions):
        layer_scale: float = option(2.0, "another layer scale")

    registry.register(DisplayEntry("clash", toy_display.ToyDisplay, Clash))
    try:
        with pytest.raises(ValueError, match="declares option --layer-scale unlike another display"):
            registry.command_options(("dual-layer", "clash"))
    finally:
        registry.unregister("clash")


def test_the_toy_displays_jacobian_is_adjoint_and_its_update_never_increases_the_objective(toy):
    from hwdisplay.scenes import open_scene

    scene = open_scene(SCENE)
    display = registry.get(toy.name).get("construct")(scene, start=0.9)
    index = np.unique(np.random.default_rng(3).integers(0, scene.lattice.size, 300))
    assert operators.adjoint_mismatch(display.linearize(index), seed=1) < 1e-12
    solver = display.default_solver().set_samples(index, scene.reference(index))
    values = [solver.objective()]
    for _ in range(3):
        solver.step()
        values.append(solver.objective())
    assert np.all(np.diff(values) <= 0) and values[-1] < 0.5 * values[0]
    assert 0 <= display.layer.min() and display.layer.max() <= 1


def test_a_toy_display_added_as_one_module_and_one_entry_runs_synth_play_and_observe(toy, tmp_path, capsys):
    out, record = tmp_path / "toy", tmp_path / "frames"
    assert toy.name in _subparser("synth")._option_string_actions["--display"].choices
    assert main(["synth", "--display", toy.name, "--scene", SCENE, "--out", str(out), "--method", "full",
                 "--toy-start", "0.3", "--evaluate", "final", "--quiet"]) == 0
    result = json.loads((out / "result.json").read_text())
    assert result["display"] == toy.name and result["display_config"]["rank"] == 1
    assert result["display_config"]["layer_shape"] == [24, 32] and result["display_config"]["margin"] == [0, 0]
    # one layer at the display plane shows each pixel's mean over the views: the planes' parallax is lost, the
    # picture is not
    assert result["psnr_db"] > 20
    assert main(["play", str(out), "--virtual", "--observe", "--frames", "2", "--clock", "simulated",
                 "--record", str(record)]) == 0
    observed = json.loads((out / "observer.json").read_text())
    assert observed["numpy_psnr_db"] == result["psnr_db"]
    assert abs(observed["psnr_db"] - result["psnr_db"]) < 0.5  # the 8-bit panel against the float layer
    # the virtual panel showed the stored layer: its read-back pixels are the layer's 16-bit levels in 8 bits
    shown = sorted(record.glob("front_*.png"))
    assert len(shown) == 2 and not list(record.glob("back_*.png"))  # 2 frames of 1 subframe, on one panel
    stored = read_png_levels(out / "layers" / "front_00.png").astype(np.float64) / 65535
    panel = read_png_levels(shown[-1]).astype(np.float64) / 255
    assert panel.shape == stored.shape == (24, 32, 3)
    assert np.abs(panel - stored).max() <= 1.5 / 255
    assert "virtual observer on the 8-bit panels" in capsys.readouterr().out


def test_no_module_compares_display_names():
    """Display-specific behaviour is looked up in the registry, not dispatched on the name."""
    pattern = re.compile(r'''(==|!=|\bin)\s*\(?\s*"(dual-layer|multilayer|pixel-sharing)"|'''
                         r'''"(dual-layer|multilayer|pixel-sharing)"\s*(==|!=)|"factor" in display''')
    sources = [path for folder in ("hwdisplay", "drivers") for path in sorted((ROOT / folder).rglob("*.py"))]
    sources += [ROOT / "benchmarks" / name for name in ("common.py", "real_content.py")]  # they make displays
    found = [f"{path.relative_to(ROOT)}:{n}" for path in sources if path.name != "registry.py"
             for n, line in enumerate(path.read_text().splitlines(), 1) if pattern.search(line)]
    assert not found


def test_the_benchmarks_make_each_counted_display_through_the_registry(monkeypatch):
    """``benchmarks.common.make_display``: the registry's model of each display with a count (rank, layers), the
    count and layer depths applied as ``synth --display`` applies them."""
    monkeypatch.syspath_prepend(str(ROOT))  # benchmarks/ is in the checkout only
    from benchmarks.common import make_display
    from hwdisplay.scenes import open_scene

    scene = open_scene("builtin:planes?views_y=3&views_x=3&height=24&width=32")
    counted = [entry for entry in registry.entries() if entry.count is not None]
    assert {entry.name for entry in counted} >= {"dual-layer", "multilayer"}
    for entry in counted:
        depths = (0.4, 0.1, -0.2) if entry.count.layers else (0.4, -0.2)
        display = make_display(scene, entry.name, len(depths) if entry.count.layers else 2, depths)
        assert isinstance(display, entry.get("model")) and display.stack.depths == depths
        assert getattr(display, "layer_count" if entry.count.layers else "rank") == (3 if entry.count.layers else 2)
