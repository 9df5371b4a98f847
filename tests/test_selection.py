"""Layer placement, rank and layer count chosen on the early samples (issue 18, hwdisplay/selection.py): the
rules as result.json records them, the choice against a poor placement at the same budget, the early rays
reused by the run, and the refusals."""

from __future__ import annotations

import json

import numpy as np
import pytest

from hwdisplay.cli import main
from hwdisplay.displays.dual_layer import DualLayerDisplay
from hwdisplay.scenes import open_scene
from hwdisplay.scenes.depth import DepthRange, least_span
from hwdisplay.selection import AUTO_LAYERS, AUTO_RANKS, MARGIN_DB, choose_display, placements, widest_tie
from hwdisplay.synthesis import SynthesisOptions, synthesize

SCENE = "builtin:planes?views_y=7&views_x=7&height=32&width=48&depth=0.8"


def synth(tmp_path, capsys, *args: str, scene: str = SCENE) -> tuple[dict, list[str]]:
    """``hwdisplay synth`` on ``scene`` at a quarter of the rays; its record and standard output lines (the
    record is all that is read: no previews written)."""
    out = tmp_path / "out"
    assert main(["synth", "--scene", scene, "--out", str(out), "--quiet", "--ray-budget", "0.25", "--evaluate",
                 "final", "--no-previews", *args]) == 0
    return json.loads((out / "result.json").read_text()), capsys.readouterr().out.splitlines()


def chosen_count(candidates: list[dict], what: str) -> int:
    """The documented rule on the last round's estimates: the smallest count within the margin of the next."""
    last = {c[what]: c["estimates_db"][-1] for c in candidates}
    counts = sorted(last)
    return next((m for m, bigger in zip(counts, counts[1:], strict=False) if last[bigger] - last[m] < MARGIN_DB),
                counts[-1])


def widest_within_noise(last: list[dict]) -> dict:
    """The documented rule on the last round's estimates: of the candidates whose estimate is within the standard
    error of its difference from the leader's, the widest pair (the higher estimate among equal gaps)."""
    lead = max(last, key=lambda c: c["estimates_db"][-1])
    tied = [c for c in last if lead["estimates_db"][-1] - c["estimates_db"][-1]
            < np.hypot(lead["standard_errors_db"][-1], c["standard_errors_db"][-1])]
    return max(tied, key=lambda c: (c["layer_depths"][0] - c["layer_depths"][1], c["estimates_db"][-1]))


def test_the_placement_is_chosen_by_successive_halving_and_beats_a_poor_one(tmp_path, capsys):
    record, out = synth(tmp_path, capsys)
    placement = record["layer_placement"]
    assert record["depth_range"] == [0.8, -0.8] and record["depth_range_source"] == "scene"
    assert record["layer_depths_source"] == "chosen"
    candidates = placement["candidates"]
    assert [c["layer_depths"] for c in candidates] == [list(p) for p in placements(DepthRange(0.8, -0.8, "scene"),
                                                                                   open_scene(SCENE).lattice)]
    rounds = placement["rays_per_round"]
    assert len(rounds) == 2 and rounds[1] == 2 * rounds[0]
    survivors = [c for c in candidates if len(c["estimates_db"]) == 2]
    first = sorted(candidates, key=lambda c: -c["estimates_db"][0])[:3]
    assert survivors == [c for c in candidates if c in first]  # the best third went on
    assert record["display_config"]["layer_depths"] == widest_within_noise(survivors)["layer_depths"]
    assert out[0].startswith("hwdisplay synth: content depth range 0.8,-0.8 px/view (scene); layers ")
    poor, _ = synth(tmp_path, capsys, "--layer-depths=0.4,-0.4")  # the middle half of the range: 5 dB worse
    assert poor["layer_depths_source"] == "option" and poor["rays_rendered"] == record["rays_rendered"]
    assert record["psnr_db"] > poor["psnr_db"] + 3


def test_a_tie_on_the_early_rays_goes_to_the_wider_pair_which_wins_at_the_budget(tmp_path, capsys):
    """builtin:planes at ±0.8 px per view step, 9 × 9 views of 48 × 64 px (``benchmarks.placement``'s folder, here
    from the scene): on the early rays the narrow (0, -0.8) leads the extremes (0.8, -0.8) within the noise; the run
    takes the wider pair, and at a quarter of the rays it beats the early leader given as ``--layer-depths``
    (measured: 24.09 against 23.50 dB)."""
    scene = "builtin:planes?views_y=9&views_x=9&height=48&width=64&depth=0.8"
    record, _ = synth(tmp_path, capsys, scene=scene)
    last = [c for c in record["layer_placement"]["candidates"] if len(c["estimates_db"]) == 2]
    leader = max(last, key=lambda c: c["estimates_db"][-1])["layer_depths"]
    chosen = record["display_config"]["layer_depths"]
    assert chosen == widest_within_noise(last)["layer_depths"] == [0.8, -0.8] and leader == [0.0, -0.8]
    given, _ = synth(tmp_path, capsys, f"--layer-depths={leader[0]},{leader[1]}", scene=scene)
    assert record["psnr_db"] > given["psnr_db"] + 0.3


def test_the_last_rounds_tie_goes_to_the_wider_pair_and_the_leader_always_counts():
    narrow, wide, wider = ((0.0, -0.8), 18.06, 0.31), ((0.8, -0.8), 17.72, 0.32), ((1.2, -0.4), 15.0, 0.3)
    assert widest_tie([narrow, wide, wider]) == 1  # 0.34 dB apart, within √(0.31² + 0.32²) = 0.45
    assert widest_tie([(narrow[0], 18.06, 0.1), (wide[0], 17.72, 0.1), wider]) == 0  # 0.34 > 0.14: the leader
    assert widest_tie([(narrow[0], 18.0, float("nan")), (wide[0], 18.0, float("nan"))]) == 0  # no error: no tie
    assert widest_tie([(narrow[0], float("inf"), float("nan")), (wide[0], 30.0, 0.0)]) == 0  # an exact fit leads


def test_rank_auto_takes_the_smallest_rank_within_the_margin(tmp_path, capsys):
    record, out = synth(tmp_path, capsys, "--rank", "auto")
    choice = record["rank_choice"]
    assert [c["rank"] for c in choice["candidates"]] == list(AUTO_RANKS)
    assert record["display_config"]["rank"] == choice["rank"] == chosen_count(choice["candidates"], "rank")
    assert np.all(np.diff(choice["rays_per_round"]) > 0)
    assert f"rank {choice['rank']} chosen of 1-6" in out[0]


def test_layers_auto_spreads_the_chosen_count_over_the_chosen_placement(tmp_path, capsys):
    record, _ = synth(tmp_path, capsys, "--display", "multilayer", "--layers", "auto", "--sart-subsets", "4",
                      scene="builtin:planes?views_y=5&views_x=5&height=24&width=32&depth=0.8")
    choice = record["layers_choice"]
    assert [c["layers"] for c in choice["candidates"]] == list(AUTO_LAYERS)
    depths = record["display_config"]["layer_depths"]
    assert len(depths) == choice["layers"] == chosen_count(choice["candidates"], "layers")
    assert np.allclose(depths, np.linspace(depths[0], depths[-1], len(depths)))


def test_the_rays_rendered_for_the_choice_are_the_runs_first_samples():
    scene = open_scene(SCENE)

    def make(depths, rank):
        return DualLayerDisplay(scene.lattice, rank, tuple(depths))

    chosen = choose_display(scene, make, None, None, "auto", 20, 0)
    early = chosen.display.initial_samples()
    assert early.size and early.size == scene.rays_rendered  # every ray rendered so far, none twice
    result = synthesize(scene, chosen.display, SynthesisOptions(ray_budget=0.25, seed=0))
    assert np.isin(early, result.sample_index).all()
    assert scene.rays_rendered == int(0.25 * scene.lattice.size)


@pytest.mark.parametrize("argv, message", [
    (["animate", "--scene", "builtin:moving?frames=2", "--rank", "auto"],
     "hwdisplay animate: error: --rank auto and --layers auto apply to synth and dryrun; animate takes --rank M"),
    (["synth", "--scene", SCENE, "--display", "multilayer", "--layers", "auto", "--layer-depths=0.5,-0.5"],
     "hwdisplay synth: error: --layers auto chooses the number of layers: give --layers N with --layer-depths, or "
     "leave --layer-depths out"),
])
def test_auto_where_it_does_not_apply_is_one_line_exit_2(tmp_path, capsys, argv, message):
    code = main([*argv, "--out", str(tmp_path / "out"), "--quiet"])
    assert code == 2 and capsys.readouterr().err.splitlines() == [message]
    assert not (tmp_path / "out").exists()


def test_a_rank_that_is_neither_a_number_nor_auto_is_an_option_error(tmp_path, capsys):
    with pytest.raises(SystemExit) as exit_:
        main(["synth", "--scene", SCENE, "--out", str(tmp_path / "out"), "--rank", "many"])
    assert exit_.value.code == 2 and capsys.readouterr().err.splitlines() == [
        "hwdisplay synth: error: argument --rank: expected an integer or auto, got 'many' (see hwdisplay synth --help)"]


def test_the_least_span_comes_down_to_two_pixels_of_parallax_so_a_wide_baseline_gets_its_planes(tmp_path, capsys):
    """``builtin:slice2d`` (256 views, planes at ±0.05 px per view step): the candidates' least span is 2 px
    between the outermost views, 2/255 px per view step (0.25 up to 9 views), so the content's extremes are a
    candidate and ``full`` without ``--layer-depths`` comes within 0.1 dB of the layers given at them (with a
    least span of 0.25 at any view count it chose 0.0625 px per view step, 1.6 px off at the outer views: 21.26
    against 28.82 dB)."""
    assert least_span(open_scene(SCENE).lattice) == 0.25
    assert least_span(open_scene("builtin:slice2d").lattice) == pytest.approx(2 / 255)
    def full(name: str, *args: str) -> dict:
        assert main(["synth", "--scene", "builtin:slice2d", "--method", "full", "--out", str(tmp_path / name),
                     "--quiet", "--evaluate", "final", "--no-previews", *args]) == 0
        return json.loads((tmp_path / name / "result.json").read_text())

    chosen, given = full("chosen"), full("given", "--layer-depths=0.05,-0.05")
    assert [0.05, -0.05] in [c["layer_depths"] for c in chosen["layer_placement"]["candidates"]]
    assert chosen["psnr_db"] > given["psnr_db"] - 0.1 and given["psnr_db"] > 28, (chosen["psnr_db"], given["psnr_db"])
