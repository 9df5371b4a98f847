"""Animations (Eq. 10): filtered beats independent at frame transitions, on the built-in animated scene
and on a folder of numbered light-field folders; playback across frame boundaries; extremes; bad input."""

import json
from pathlib import Path

import numpy as np
import pytest
from hwdisplay.drivers.calibration import PanelCalibration
from hwdisplay.drivers.sequence import read_result_layers

from hwdisplay.animation import FrameScene, animate
from hwdisplay.cli import main
from hwdisplay.displays.dual_layer import DualLayerDisplay
from hwdisplay.errors import InputError
from hwdisplay.io.images import read_png_levels, write_png
from hwdisplay.scenes import open_scene
from hwdisplay.scenes.sequence import open_sequence
from hwdisplay.synthesis import SynthesisOptions
from hwdisplay.temporal import TemporalFilter

STILL = 3.0
OPTIONS = dict(method="adaptive", samples_per_iteration=2000, solver_iterations=20, max_iterations=40, seed=0)


def solve(frames, temporal, target_psnr=25.0, spec="box", depths=None, max_iterations=40):
    options = SynthesisOptions(target_psnr=target_psnr, **{**OPTIONS, "max_iterations": max_iterations})
    return animate(frames, options, temporal, TemporalFilter.parse(spec, 3),
                   lambda s: DualLayerDisplay.for_scene(s, depths, seed=0), still_weight=STILL).metrics


def compare(frames_of, **kwargs):
    independent, filtered = solve(frames_of(), "independent", **kwargs), solve(frames_of(), "filtered", **kwargs)
    gain = filtered["worst_transition_psnr_db"] - independent["worst_transition_psnr_db"]
    still_gap = np.mean(filtered["still_frame_psnr_db"]) - np.mean(independent["still_frame_psnr_db"])
    return independent, filtered, gain, still_gap


def test_filtered_beats_independent_at_transitions_on_the_builtin_scene():
    """5 frames of builtin:moving (9x9 views of 48x32 px), box filter over M = 3: measured +0.52 dB at
    the worst transition, stills +0.20 dB; rays per frame 19.8 % for the first frame, then 10.1, 7.0,
    11.4, 8.5 % (independent) and 15.9, 7.0, 11.5, 8.5 % (filtered): the warm starts."""
    independent, filtered, gain, still_gap = compare(lambda: open_sequence("builtin:moving?frames=5"))
    assert gain > 0.3, (independent["transition_psnr_db"], filtered["transition_psnr_db"])
    assert abs(still_gap) < 0.3
    for metrics in (independent, filtered):
        first, *later = metrics["rays_rendered_fraction"]
        assert max(later) < 0.85 * first, metrics["rays_rendered_fraction"]
    assert filtered["temporal_model"] == [False, True, True, True, True]
    assert all(np.isfinite(filtered["subframe_psnr_db"]))


def write_hci(folder, scene, frame, invert=False):
    """One frame of ``scene`` as an HCI light-field folder (8-bit sRGB PNGs + parameters.cfg)."""
    folder.mkdir(parents=True)
    lat = FrameScene(scene, frame).lattice
    views = FrameScene(scene, frame)
    (folder / "parameters.cfg").write_text(f"[extrinsics]\nnum_cams_x = {lat.views_x}\nnum_cams_y = {lat.views_y}\n")
    for v in range(lat.views):
        image = views.reference(lat.view_indices(0, v // lat.views_x, v % lat.views_x)).reshape(lat.height,
                                                                                                 lat.width, 3)
        write_png(folder / f"input_Cam{v:03d}.png", 1 - image if invert else image, bits=8, srgb=True)


@pytest.fixture(scope="module")
def folders(tmp_path_factory):
    root = tmp_path_factory.mktemp("sequence") / "walk"
    scene = open_scene("builtin:moving?frames=4&views_y=7&views_x=7&height=24&width=40&speed=0.03")
    for n in range(4):
        write_hci(root / f"frame_{n:02d}", scene, n)
    return root


def test_filtered_beats_independent_on_numbered_light_field_folders(folders):
    """4 frames of 7x7 views of 40x24 px as HCI folders (8-bit sRGB), the same work per frame (6 iterations):
    measured +0.41 dB at the worst transition, stills -0.04 dB."""
    # folders know no depths: the layers go where the frames' planes are (as --layer-depths would put them)
    independent, filtered, gain, still_gap = compare(lambda: open_sequence(str(folders)), target_psnr=None,
                                                     depths=(0.3, -0.3), max_iterations=6)
    assert gain > 0.2, (independent["transition_psnr_db"], filtered["transition_psnr_db"])
    assert abs(still_gap) < 0.3


def test_one_frame_and_a_cut_are_finite_and_bounded(tmp_path):
    single = solve(open_sequence("builtin:moving?frames=1&views_y=5&views_x=5&height=16&width=24"), "filtered")
    assert single["transition_psnr_db"] == [] and single["worst_transition_psnr_db"] is None
    scene = open_scene("builtin:moving?frames=2&views_y=5&views_x=5&height=16&width=24")
    write_hci(tmp_path / "cut" / "f0", scene, 0)
    write_hci(tmp_path / "cut" / "f1", scene, 1, invert=True)  # a frame completely unlike the previous one
    frames = open_sequence(str(tmp_path / "cut"))
    options = SynthesisOptions(target_psnr=22.0, **OPTIONS)
    animation = animate(frames, options, "filtered", TemporalFilter.parse("box", 3),
                        lambda s: DualLayerDisplay.for_scene(s, seed=0))
    assert all(np.isfinite(animation.metrics["subframe_psnr_db"]))
    for record in animation.frames:
        assert all(np.all(np.isfinite(v) & (v >= 0) & (v <= 1)) for v in record.display.layers().values())


@pytest.mark.drawn  # its figures drawn (tests/undrawn.py)
def test_animate_writes_frames_and_plays_them_without_gaps(tmp_path, capsys):
    out, record = tmp_path / "anim", tmp_path / "rec"
    assert main(["animate", "--scene", "builtin:moving?frames=3&views_y=5&views_x=5&height=16&width=24",
                 "--out", str(out), "--quiet", "--samples-per-iteration", "800", "--max-iterations", "4"]) == 0
    summary = json.loads((out / "result.json").read_text())
    assert summary["frames"] == 3 and summary["temporal"] == "filtered" and summary["filter"] == "box"
    assert len(summary["metrics"]["transition_psnr_db"]) == 2 and len(summary["metrics"]["subframe_psnr_db"]) == 9
    assert (out / "perceived.png").is_file() and sorted(p.name for p in (out / "frames").iterdir()) == \
        ["000", "001", "002"]
    assert "worst transition" in capsys.readouterr().out
    assert main(["play", str(out), "--virtual", "--frames", "6", "--record", str(record), "--clock", "simulated"]) == 0
    index = json.loads((record / "index.json").read_text())
    assert [(e["frame"], e["subframe"]) for e in index] == [(k // 3 % 3, k % 3) for k in range(18)]
    sequence, identity = read_result_layers(out), PanelCalibration()
    for e in index:
        for name in ("front", "back"):
            sent = sequence.get(name, e["frame"], e["subframe"])
            np.testing.assert_array_equal(read_png_levels(record / f"{name}_{e['flip']:06d}.png"),
                                          identity.scanout(sent, sent.shape[:2]))
    timing = json.loads((out / "timing.json").read_text())
    assert timing["frames"] == 18 and timing["dropped"] == 0
    mapped = read_result_layers(out, memory_limit=0)  # a long animation: memory-mapped, the same subframes
    assert isinstance(mapped.layers["front"], np.memmap)
    assert all(np.array_equal(mapped.layers[n], sequence.layers[n]) for n in sequence.names)
    storage = Path(mapped.storage.name)
    del mapped
    assert not storage.exists()


def test_bad_sequences_are_clear_errors_before_any_work(tmp_path, capsys):
    small = open_scene("builtin:moving?frames=2&views_y=3&views_x=3&height=8&width=8")
    other = open_scene("builtin:moving?frames=1&views_y=3&views_x=3&height=8&width=10")
    fewer = open_scene("builtin:moving?frames=1&views_y=2&views_x=3&height=8&width=8")
    cases = {"size": (other, "frame_01", "has 3x3 views of 10x8 px"), "views": (fewer, "frame_01", "2x3 views"),
             "gap": (small, "frame_03", "gap: no frame 1")}
    for label, (second, name, message) in cases.items():
        root = tmp_path / label
        write_hci(root / "frame_00", small, 0)
        write_hci(root / name, second, 0)
        with pytest.raises(InputError, match=message):
            open_sequence(str(root))
        out = tmp_path / f"out-{label}"
        assert main(["animate", "--scene", str(root), "--out", str(out), "--quiet"]) == 2
        assert message.split(":")[0] in capsys.readouterr().err and not out.exists()
    with pytest.raises(InputError, match="no numbered frame folders"):
        open_sequence(str(tmp_path))
    linked = tmp_path / "linked"
    write_hci(linked / "frame_00", small, 0)
    write_hci(linked / "frame_01", small, 0)
    (linked / "frame_02").symlink_to(tmp_path / "nowhere")  # would have been skipped: a shorter animation
    with pytest.raises(InputError, match="frame_02 is a broken link"):
        open_sequence(str(linked))
    assert main(["animate", "--scene", "builtin:moving", "--out", str(tmp_path / "o"), "--filter", "box:0"]) == 2


@pytest.mark.parametrize("spec", ["box:1", "exp:1e-30"])
def test_a_filter_that_reaches_no_earlier_frame_is_solved(tmp_path, spec):
    """``box:1`` or a tiny ``exp`` sees only the current subframe: the carry of earlier frames is zero at
    every subframe time (and the still row), where ``box:5`` carries something; the command line runs."""
    assert TemporalFilter.parse(spec, 3).frames_reached(3) == 0
    scene = "builtin:moving?frames=2&views_y=3&views_x=3&height=16&width=16"
    options = SynthesisOptions(method="adaptive", samples_per_iteration=500, max_iterations=2, seed=0)
    carried = {}
    for name in (spec, "box:5"):
        run = animate(open_sequence(scene), options, "filtered", TemporalFilter.parse(name, 3),
                      lambda s: DualLayerDisplay.for_scene(s, seed=0))
        display = run.frames[1].display
        index = np.arange(display.lattice.size)
        carried[name] = display.carry(index)
        assert carried[name].shape == (index.size, 4, 3)
    assert np.all(carried[spec] == 0) and carried["box:5"][:, 0].max() > 0.05
    out = tmp_path / "anim"
    assert main(["animate", "--scene", scene, "--out", str(out), "--max-iterations", "2", "--quiet", "--filter",
                 spec]) == 0
    metrics = json.loads((out / "result.json").read_text())["metrics"]
    assert metrics["temporal_model"] == [False, True]
    assert all(np.isfinite(metrics["subframe_psnr_db"])) and len(metrics["subframe_psnr_db"]) == 6


def test_long_filters_are_refused_before_any_work(tmp_path, capsys):
    for spec in ("exp:1e9", "box:1000000000"):
        out = tmp_path / "o"
        assert main(["animate", "--scene", "builtin:moving", "--out", str(out), "--filter", spec]) == 2
        assert "--filter" in capsys.readouterr().err and not out.exists()


@pytest.mark.parametrize("option", ["still_weight", "warm_prior"])
@pytest.mark.parametrize("value", [np.inf, np.nan, -1.0])
def test_animate_refuses_weights_that_are_not_finite(option, value):
    frames = open_sequence("builtin:moving?frames=2&views_y=3&views_x=3&height=8&width=8")
    with pytest.raises(InputError, match=f"^{option} must be") as error:
        animate(frames, SynthesisOptions(**OPTIONS), "filtered", TemporalFilter.parse("box", 3),
                lambda s: DualLayerDisplay.for_scene(s, seed=0), **{option: value})
    assert error.value.fields == (option,)  # animate writes it as --still-weight, --warm-prior


def test_an_animation_needs_a_display_with_a_temporal_model():
    from hwdisplay.animation import LayerPrior, TemporalModel
    from hwdisplay.displays.multilayer import MultilayerDisplay

    frames = open_sequence("builtin:moving?frames=2&views_y=3&views_x=3&height=8&width=8")
    dual = DualLayerDisplay.for_scene(frames[0], seed=0)
    assert isinstance(dual, TemporalModel) and isinstance(dual, LayerPrior)
    assert not isinstance(MultilayerDisplay.for_scene(frames[0], 2), TemporalModel)
    with pytest.raises(InputError, match="multilayer display has no temporal model"):
        animate(frames, SynthesisOptions(**OPTIONS), "independent", TemporalFilter.parse("box", 3),
                lambda s: MultilayerDisplay.for_scene(s, 2))
    assert frames[0].rays_rendered == 0  # refused before any work


class _TemporalToyUpdates:
    """The toy's multiplicative updates on the frame's effective target under Eq. 10 (one subframe, M = 1):
    ``Σ_i r_i ‖l - C_i - w_i A ξ‖²`` is ``(Σ_i r_i w_i²) ‖A ξ - l'‖²`` plus a constant, with
    ``l' = Σ_i r_i w_i (l - C_i) / Σ_i r_i w_i²`` (clipped at 0, where the layer cannot reach)."""

    def set_samples(self, index, target, weights=None):
        super().set_samples(index, target, weights)
        display = self.display
        if display.time_weights is not None and target is not None:
            rw = display.row_weights * display.time_weights
            carried = display.carry(np.asarray(index))  # (rays, T, channels)
            effective = np.einsum("t,ntc->nc", rw, np.asarray(target, dtype=np.float64)[:, None] - carried)
            self.target = np.maximum(effective / np.sum(rw * display.time_weights), 0.0)
        return self


def _temporal_toy():
    """The registry's toy display (tests/toy_display.py) given a temporal model of one subframe per frame."""
    import toy_display

    updates = type("TemporalToyUpdates", (_TemporalToyUpdates, toy_display.ToyUpdates), {})

    class TemporalToy(toy_display.ToyDisplay):
        rank = 1
        solver = updates
        time_weights = row_weights = carry = None

        def subframes(self, index):
            return self.forward(index)[:, None, :]

        def set_temporal(self, weights, carry, row_weights=None):
            weights = np.asarray(weights, dtype=np.float64)
            assert weights.shape[1] == 1
            self.time_weights, self.carry = weights[:, 0], carry
            self.row_weights = np.ones(weights.shape[0]) if row_weights is None else np.asarray(row_weights, float)

    return TemporalToy


def test_an_animation_runs_on_any_display_with_a_temporal_model_not_only_the_dual_layer():
    """The toy display of tests/toy_display.py with one subframe per frame and Eq. 10's solve: the one frame
    loop ties its frames as it ties the dual-layer display's (the earlier frames' carry under an exp filter),
    and the filtered frames are seen better at every transition than the independent ones (measured: 19.75,
    18.17, 17.91 dB independent, 19.90, 18.38, 18.15 dB filtered)."""
    from hwdisplay.animation import LayerPrior, TemporalModel

    toy = _temporal_toy()
    frames_of = lambda: open_sequence("builtin:moving?frames=4&speed=0.1&views_y=3&views_x=3&height=16&width=24")  # noqa: E731
    assert isinstance(toy(frames_of()[0].lattice), TemporalModel)
    assert not isinstance(toy(frames_of()[0].lattice), LayerPrior)  # no warm-start prior: not needed
    options = SynthesisOptions(target_psnr=40.0, method="full", solver_iterations=20, max_iterations=6, seed=0)
    filt = TemporalFilter.parse("exp:0.02", 1)  # at 180 subframes/s it reaches earlier frames
    runs = {temporal: animate(frames_of(), options, temporal, filt, lambda s: toy(s.lattice)).metrics
            for temporal in ("independent", "filtered")}
    assert runs["independent"]["temporal_model"] == [False] * 4
    assert runs["filtered"]["temporal_model"] == [False, True, True, True]
    for metrics in runs.values():
        assert np.all(np.isfinite(metrics["subframe_psnr_db"])) and len(metrics["subframe_psnr_db"]) == 4
    gain = np.subtract(runs["filtered"]["transition_psnr_db"], runs["independent"]["transition_psnr_db"])
    assert np.all(gain > 0.05) and gain.mean() > 0.1, gain
