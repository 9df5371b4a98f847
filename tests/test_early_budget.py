"""The layer placement's early rays within a ray budget (issue 23, hwdisplay/selection.py): with a budget they take
at most ``EARLY_BUDGET_SHARE`` of it, so the residual-driven sampler has rays of its own to place; without one, or
where the cap does not bind, the placement is what it was."""

from __future__ import annotations

import json

import numpy as np
import pytest

from benchmarks.placement import write_hci
from hwdisplay import selection
from hwdisplay.cli import main
from hwdisplay.displays.dual_layer import DualLayerDisplay
from hwdisplay.displays.multilayer import MultilayerDisplay
from hwdisplay.scenes import open_scene
from hwdisplay.selection import (
    EARLY_BUDGET_SHARE,
    capped_rounds,
    choose_display,
    first_round_rays,
    holdout_size,
    placement_rounds,
)
from hwdisplay.synthesis import SynthesisOptions, synthesize

SCENE = "builtin:planes?views_y=7&views_x=7&height=32&width=48&depth=0.8"


def stack(budget: float | None, seed: int = 0) -> tuple[selection.Chosen, object]:
    """A 4-layer stack placed on ``SCENE`` for a run of ``budget`` (``None``: no budget), and the scene."""
    scene = open_scene(SCENE)
    chosen = choose_display(scene, lambda depths, n: MultilayerDisplay(scene.lattice, tuple(depths)), 4, None, 4,
                            20, seed, ray_budget=budget)
    return chosen, scene


def test_rounds_and_cap_follow_the_documented_rule() -> None:
    assert [placement_rounds(n) for n in (1, 2, 3, 4, 5, 6, 8, 9, 26, 27)] == [1, 1, 1, 1, 1, 2, 2, 2, 3, 3]
    assert capped_rounds(2000, 2048, None, 2) == (2000, 2048)
    assert capped_rounds(2000, 2048, 100_000, 2) == (2000, 2048)  # room enough: not capped
    room = int(EARLY_BUDGET_SHARE * 10_000)
    assert capped_rounds(2000, 2048, 10_000, 2) == ((room - 2048) // 2, 2048)
    room = int(EARLY_BUDGET_SHARE * 3763)  # the held-out rays take at most half the share
    assert capped_rounds(2000, 2048, 3763, 2) == ((room - room // 2) // 2, room // 2)
    assert capped_rounds(2000, 2048, 3, 2) == (1, 1)
    assert capped_rounds(2000, 2048, 10_000, 2, reserved=5000) == ((5000 - 2048) // 2, 2048)  # share room: kept
    assert capped_rounds(2000, 2048, 1128, 2, reserved=752) == ((376 - 188) // 2, 188)  # the validation's room
    assert capped_rounds(2000, 2048, 7526, 2, reserved=376, spent=1716) == ((2047 - 1023) // 2, 1023)  # a range's


def test_the_rays_of_an_estimated_depth_range_count_in_the_placements_share(tmp_path) -> None:
    """A folder of 7 × 7 views of 32 × 24 px (its range estimated from its views) at 20 % of the rays: the range
    estimate's rays, the placement's last round and its held-out rays together take at most half the budget
    (uncapped by the estimate's, 14.6 % of the rays of a 20 % budget)."""
    folder = write_hci(open_scene("builtin:planes?views_y=7&views_x=7&height=24&width=32&depth=0.3"),
                       tmp_path / "hci")
    scene = open_scene(str(folder))
    chosen = choose_display(scene, lambda depths, rank: DualLayerDisplay(scene.lattice, rank, tuple(depths)), None,
                            None, 3, 20, 0, ray_budget=0.2, reserved=376)
    assert chosen.record["depth_range_source"] == "estimated" and scene.rays_rendered > 0
    assert scene.rays_rendered <= EARLY_BUDGET_SHARE * int(0.2 * scene.lattice.size)
    assert len(chosen.record["layer_placement"]["rays_per_round"]) == 2


def test_a_run_whose_validation_rays_take_most_of_its_budget_stays_within_it(tmp_path) -> None:
    """At 1.5 % of the rays the 1 % of validation rays leave the placement 0.5 %, not half the budget (which
    with them rendered 1316 of a budget of 1128 rays): ``hwdisplay synth``, the stack's placement chosen."""
    out = tmp_path / "out"
    assert main(["synth", "--scene", SCENE, "--out", str(out), "--quiet", "--display", "multilayer", "--layers", "4",
                 "--ray-budget", "0.015", "--max-iterations", "2", "--evaluate", "none", "--no-previews"]) == 0
    record = json.loads((out / "result.json").read_text())
    budget = int(0.015 * open_scene(SCENE).lattice.size)
    assert record["layer_depths_source"] == "chosen" and record["validation_rays"] == 752
    assert record["layer_placement"]["rays_per_round"][-1] + record["validation_rays"] < record["rays_rendered"]
    assert record["rays_rendered"] <= budget


@pytest.mark.parametrize("budget", [0.1, 0.05])
def test_the_placement_takes_at_most_its_share_of_the_budget(budget: float) -> None:
    chosen, scene = stack(budget)
    rays = int(np.floor(budget * scene.lattice.size))
    rounds = chosen.record["layer_placement"]["rays_per_round"]
    assert len(rounds) == 2 and rounds[1] == 2 * rounds[0]
    holdout = min(holdout_size(scene.lattice.size), int(EARLY_BUDGET_SHARE * rays) // 2)
    early = rounds[-1] + holdout
    assert early <= EARLY_BUDGET_SHARE * rays and scene.rays_rendered == early
    assert chosen.display.initial_samples().size == early  # all of them the run's first samples


def test_without_a_budget_or_with_room_the_placement_is_unchanged() -> None:
    free, scene = stack(None)
    roomy, _ = stack(0.5)
    first = first_round_rays(scene)
    for chosen in (free, roomy):
        assert chosen.record["layer_placement"]["rays_per_round"] == [first, 2 * first]
    assert free.record["layer_placement"] == {**roomy.record["layer_placement"],
                                              "seconds": free.record["layer_placement"]["seconds"]}


def test_the_capped_placement_leaves_the_sampler_rays_and_gains_at_10_percent(monkeypatch) -> None:
    """The stack at 10 % of the rays of builtin:planes (7 × 7 views), seed 0: uncapped, the placement's 8 % and the
    validation's 1 % leave the sampler one batch; capped, it places about half the budget by the residual, and the
    run gains (measured: 16.40 → 16.79 dB)."""

    def run(share: float) -> tuple[float, int, int]:
        monkeypatch.setattr(selection, "EARLY_BUDGET_SHARE", share)
        chosen, scene = stack(0.1)
        early = scene.rays_rendered
        result = synthesize(scene, chosen.display, SynthesisOptions(ray_budget=0.1, evaluate="final", seed=0))
        return result.psnr_db, early, scene.rays_rendered

    capped, uncapped = run(EARLY_BUDGET_SHARE), run(1e6)  # 1e6: a share no budget binds
    assert capped[2] == uncapped[2] == int(0.1 * open_scene(SCENE).lattice.size)  # the same budget, spent
    assert capped[1] <= EARLY_BUDGET_SHARE * capped[2] < uncapped[1]
    assert capped[0] > uncapped[0] + 0.2
