"""``--rank auto`` / ``--layers auto`` within a ray budget (hwdisplay/selection.py): the count's dense tiles share
the choices' early room (``EARLY_BUDGET_SHARE`` of the budget) with the layer placement, which takes at most
``PLACEMENT_ROOM_SHARE`` of it where a count is chosen too; the count's rounds grow as before until what is left
is spent, so a budgeted run renders no more than its budget; without a budget, or where the room holds the
count's rounds, the count is chosen as before."""

from __future__ import annotations

import json

import pytest

from benchmarks.placement import FOLDER_SCENE, write_hci
from hwdisplay.cli import main
from hwdisplay.displays.dual_layer import DualLayerDisplay
from hwdisplay.scenes import open_scene
from hwdisplay.selection import (
    COUNT_ROUNDS,
    EARLY_BUDGET_SHARE,
    PLACEMENT_ROOM_SHARE,
    TILE_DENSITY,
    capped_rounds,
    choose_display,
    count_samples,
    holdout_size,
    tiles,
)

SCENE = "builtin:planes?views_y=7&views_x=7&height=32&width=48&depth=0.8"
FOLDER = "builtin:planes?views_y=7&views_x=7&height=24&width=32&depth=0.3"


def dual(scene, budget: float | None, depths: tuple[float, ...] | None = None, reserved: int = 0):
    """``choose_display`` of a dual-layer display of ``--rank auto`` on ``scene`` for a run of ``budget``."""
    return choose_display(scene, lambda d, rank: DualLayerDisplay(scene.lattice, rank, tuple(d)), None, depths,
                          "auto", 20, 0, ray_budget=budget, reserved=reserved)


def test_the_split_follows_the_documented_rule() -> None:
    assert capped_rounds(2000, 2048, 10_000, 2, part=0.5) == ((2500 - 1250) // 2, 1250)
    assert capped_rounds(2000, 2048, 10_000, 2, spent=1000, part=0.5) == ((2000 - 1000) // 2, 1000)
    scene = open_scene(SCENE)
    pool = tiles(scene.lattice)
    free = count_samples(scene, 0, None, 0, 0)
    assert (free.first, free.holdout.size) == (int(TILE_DENSITY * pool.size), holdout_size(pool.size))
    capped = count_samples(scene, 0, 0.1, 752, 1880)  # what a placement of 1880 rays leaves at 10 %
    room = min(int(EARLY_BUDGET_SHARE * 7526), 7526 - 752) - 1880
    assert capped.first == free.first and capped.holdout.size == room // 2
    sizes = [capped.round(r)[0].size for r in range(COUNT_ROUNDS)]
    assert sizes == [room - room // 2] * COUNT_ROUNDS  # round 0 reaches the room: the rounds after keep its rays
    assert [free.round(r)[0].size for r in range(COUNT_ROUNDS)] == [free.first * 2 ** r for r in range(COUNT_ROUNDS)]
    assert set(capped.rays) <= set(pool) and scene.rays_rendered <= pool.size


def test_the_placement_and_the_count_share_the_early_room() -> None:
    """builtin:planes (7 × 7 views) at 10 %: the choices render at most half the budget (before: 7722 rays of a
    budget of 7526), the placement at most its share of that, and the count's tiles get the rest."""
    scene = open_scene(SCENE)
    budget, reserved = int(0.1 * scene.lattice.size), int(0.01 * scene.lattice.size)
    chosen = dual(scene, 0.1, reserved=reserved)
    room = min(int(EARLY_BUDGET_SHARE * budget), budget - reserved)
    placed = chosen.record["layer_placement"]["rays_per_round"][-1]
    assert placed + holdout_size(scene.lattice.size) > PLACEMENT_ROOM_SHARE * room  # the split binds here
    assert placed <= PLACEMENT_ROOM_SHARE * room
    assert chosen.record["rank_choice"]["rays_per_round"][-1] > 0
    assert scene.rays_rendered <= room and chosen.display.initial_samples().size == scene.rays_rendered


def test_with_the_layer_depths_given_the_count_has_the_whole_room() -> None:
    """At 10 % the count's first round (1587 tile rays) fits; the next trains on the whole room's rest (more than
    half the room), not on twice the first."""
    scene = open_scene(SCENE)
    chosen = dual(scene, 0.1, depths=(0.4, -0.4), reserved=752)
    pool = tiles(scene.lattice)
    room = int(EARLY_BUDGET_SHARE * 7526)
    rounds = chosen.record["rank_choice"]["rays_per_round"]
    assert rounds[0] == int(TILE_DENSITY * pool.size)
    assert PLACEMENT_ROOM_SHARE * room < rounds[1] == room - holdout_size(pool.size) < 2 * rounds[0]
    assert scene.rays_rendered <= room


@pytest.mark.parametrize("display", [["--rank", "auto"], ["--display", "multilayer", "--layers", "auto"]])
@pytest.mark.parametrize("target", ["builtin", "folder"])
def test_a_budgeted_run_with_its_count_chosen_stays_within_its_budget(tmp_path, target: str,
                                                                      display: list[str]) -> None:
    """``hwdisplay synth`` at 10 % until the budget stops it, on builtin:planes and on a folder of 7 × 7 views of
    32 × 24 px (its range estimated from its views). Before the count shared the cap these rendered 8474 of 7526
    rays and 5305 of 3763."""
    scene = SCENE if target == "builtin" else str(write_hci(open_scene(FOLDER), tmp_path / "hci"))
    out = tmp_path / "out"
    assert main(["synth", "--scene", scene, "--out", str(out), "--quiet", *display, "--ray-budget", "0.1",
                 "--evaluate", "none", "--no-previews"]) == 0
    record = json.loads((out / "result.json").read_text())
    what = "rank" if display[0] == "--rank" else "layers"
    assert record[f"{what}_choice"]["rays_per_round"] and record["layer_depths_source"] == "chosen"
    assert record["depth_range_source"] == ("scene" if target == "builtin" else "estimated")
    assert record["stop_reason"] == "ray-budget"
    assert record["rays_rendered"] <= int(0.1 * open_scene(scene).lattice.size)


def test_without_a_budget_the_count_is_chosen_as_before() -> None:
    """builtin:planes (21 × 21 views): rank 3, on the tiles' 10 %, 20 % and 40 % (measured before the change)."""
    scene = open_scene("builtin:planes")
    chosen = dual(scene, None)
    assert chosen.record["rank_choice"]["rank"] == 3
    assert chosen.record["rank_choice"]["rays_per_round"] == [29811, 59622, 119244]


def test_where_the_room_holds_the_choice_the_budget_changes_nothing(tmp_path) -> None:
    """The ±0.8 folder of ``benchmarks.placement --rank-only`` (9 × 9 views of 64 × 48 px) at 30 %: the
    placement and the count choose on the rays they choose on without a budget (rank 2 there, as in the README; at
    its 25 % the count's third round, which it takes on the wider placement chosen since 572e974, is capped)."""
    source = open_scene(FOLDER_SCENE.format(depth=0.8))
    folder = str(write_hci(source, tmp_path / "hci", source.depth_range()))
    records = []
    for budget in (None, 0.3):
        scene = open_scene(folder)
        record = dual(scene, budget, reserved=int(0.01 * scene.lattice.size)).record
        records.append({key: {**value, "seconds": 0} if isinstance(value, dict) and "seconds" in value else value
                        for key, value in record.items()})
    assert records[0] == records[1] and records[1]["rank_choice"]["rank"] == 2
