"""What a display models, chosen from the target before the synthesis: where its layers go, and its rank
(dual-layer) or number of layers (multilayer).

Both choices are made on early sample sets that grow, as Algorithm 2's does
(:class:`~hwdisplay.early_samples.EarlySamples`): rays rendered once (counted, and handed to the synthesis as its
first samples through the display's ``initial_samples``, :func:`seed_samples`, so none is wasted) and a held-out
set of :data:`~hwdisplay.early_samples.HOLDOUT_RAYS` on which each candidate's PSNR is estimated (on the held-out
rays whose layer pixels :data:`~hwdisplay.early_samples.MIN_TOUCHES` training rays reach: a pixel no early ray has
reached is still at its start, whatever the candidate).
Round ``r`` solves the candidates still in the running on the first ``n_0 · 2^r`` rays with
``--solver-iterations`` updates, warm from the round before.

* **Placement** (:func:`choose_placement`), on uniform rays (``n_0``: :data:`EARLY_SHARE` of the lattice,
  at least :data:`MIN_EARLY_RAYS`, at most one batch of the synthesis and a sixteenth of the lattice, and with
  a ray budget fewer: the budget rule below): the candidates are layer pairs around the content's disparity
  range ``[far, near]`` of span ``s`` (at least :func:`~hwdisplay.scenes.depth.least_span`: 0.25 px per view step,
  or 2 px of parallax between the outermost views where that is less): centres ``mid + s·{-¼, 0, ¼}`` times half
  gaps ``s·{½, ¼, ⅛}`` (nine placements; the content's extremes are one of them, and often not the best).
  Successive halving: each round keeps the best third by the held-out estimate, until a third would be one; of
  the last round's, the widest pair whose estimate is within the standard error of its difference from the
  leader's (:func:`widest_tie`: a wide pair gains more from the run's later rays than a narrow one). Multilayer
  stacks spread their layers evenly between a candidate's front and back depth.
* **Rank or layer count** (:func:`choose_count`), on dense tiles (:func:`tiles`: every view through a few
  pixel tiles covering :data:`TILE_SHARE` of the image, ``n_0`` :data:`TILE_DENSITY` of their rays), where
  the content is sampled as densely as a run samples it (on sparse uniform rays every count fits alike):
  every candidate is solved each round (dual-layer: over-relaxed updates, :data:`COUNT_RELAXATION`); the
  choice is the smallest count whose estimate is within :data:`MARGIN_DB` of the next larger candidate's; the
  rounds end when the choice holds twice in a row or after :data:`COUNT_ROUNDS` rounds.
* **A ray budget** (:func:`capped_rounds`): the choices' rays (range estimate, placement, count) take at most
  :data:`EARLY_BUDGET_SHARE` of it and leave the run's validation rays room. Of that early room the placement takes
  all where no count is chosen, else at most :data:`PLACEMENT_ROOM_SHARE`; the count's tiles what the range and
  the placement leave (:func:`count_samples`: its rounds grow as without a budget until that is spent).

The winner is returned solved on its early set (a warm start for the synthesis).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

from hwdisplay.displays.base import DisplayModel
from hwdisplay.early_samples import EarlySamples, holdout_size
from hwdisplay.rays import RayLattice
from hwdisplay.scenes.base import Scene
from hwdisplay.scenes.depth import DepthRange, least_span
from hwdisplay.solvers.relaxation import FULL_RELAXATION

#: A smaller count is chosen when the next larger one gains less than this on the held-out estimate, dB.
MARGIN_DB = 0.25
#: The count's solves are over-relaxed (dual-layer): with Eq. 9's plain updates a higher rank is further from
#: its fit after a round (its subframes start alike), so the estimates understate its gain (builtin:planes,
#: rank 2 -> 3: 0.07 dB early, 0.52 dB solved in full; over-relaxed 0.48 dB, and 3 -> 4 0.18 dB against 0.13).
COUNT_RELAXATION = FULL_RELAXATION
#: The candidate ranks of ``--rank auto`` and layer counts of ``--layers auto``.
AUTO_RANKS = (1, 2, 3, 4, 5, 6)
AUTO_LAYERS = (2, 3, 4, 5, 6)
#: The first round's training rays as a share of the lattice, and their least number.
EARLY_SHARE = 0.02
MIN_EARLY_RAYS = 2000
#: With a ray budget, the placement's early rays (training and held out; they count as the run's) take at most
#: this share of it, so the residual-driven sampler has the rest to place: uncapped, the 4.15 % of the lattice
#: they take (two rounds of 2 % and the held-out rays) were more than a 5 % budget on the rendered Cornell box of
#: ``benchmarks.real_content`` once its 1 % of validation rays is counted (5.15 % rendered), and adaptive was
#: uniform there. Measured at 5 %, seeds 0-2 (uncapped → capped, adaptive; adaptive − uniform paired, capped):
#: Cornell dual-layer 31.09 → 32.32 dB, +1.50 ± 0.87; checkers dual-layer 18.30 → 18.31, +0.27 ± 0.02; checkers
#: stack 17.31 → 17.19, +0.04 ± 0.01; Cornell stack 31.59 → 30.14, +0.75 ± 0.25: on fewer rays the stack's
#: placement moves (wider on the Cornell box, narrower on checkers; with a share of 0.7 or 0.75 too). At 10 % and
#: above the cap does not bind on these lattices.
EARLY_BUDGET_SHARE = 0.5
#: With a budget and a count to choose, the placement takes at most this share of the early room, the count the rest.
PLACEMENT_ROOM_SHARE = 0.5
#: The count is chosen on dense tiles (:func:`tiles`) covering this share of the image, their rays drawn
#: :data:`TILE_DENSITY` of them in round 0, twice as many in each round after.
TILE_SHARE = 0.25
TILE_DENSITY = 0.1
TILES = 2
MIN_TILE = 8
#: Rounds of :func:`choose_count` at most.
COUNT_ROUNDS = 3
#: Centres (as shares of the span, from the middle) and half gaps (as shares of the span) of the placements.
CENTRES = (-0.25, 0.0, 0.25)
HALF_GAPS = (0.5, 0.25, 0.125)


@dataclass
class Choice:
    """One choice made on the early samples, as recorded in ``result.json``.

    Attributes
    ----------
    what
        ``layer_depths``, ``rank`` or ``layers``.
    value
        The choice.
    candidates
        Per candidate: its ``value`` and ``estimates_db``, the held-out PSNR estimate of each round it was in.
    rounds
        Training rays of each round.
    seconds
        What the choice took (rendering and solving).
    display
        The chosen display, solved on the early set.
    """

    what: str
    value: object
    candidates: list[dict[str, object]]
    rounds: list[int]
    seconds: float
    display: DisplayModel = field(repr=False)

    def record(self, rule: str) -> dict[str, object]:
        """JSON-ready: the value, the rule, the candidates' estimates, the rays per round and the time."""
        return {self.what: self.value, "rule": rule, "candidates": self.candidates, "rays_per_round": self.rounds,
                "seconds": self.seconds}


def tiles(lattice: RayLattice, share: float = TILE_SHARE) -> np.ndarray:
    """Every ray (all views) through :data:`TILES` ``×`` :data:`TILES` square pixel tiles covering about
    ``share`` of the image, one at the centre of each cell of a grid over it (at least :data:`MIN_TILE`
    pixels a side), sorted: rays as dense as the whole target's in a few places."""
    side = max(MIN_TILE, int(np.sqrt(share * lattice.height * lattice.width) / TILES))
    ys, xs = ((np.clip(((np.arange(TILES) + 0.5) * n / TILES - side / 2).astype(np.int64), 0, None)[:, None]
               + np.arange(min(side, n))).ravel().clip(0, n - 1) for n in (lattice.height, lattice.width))
    f, vy, vx, y, x = np.meshgrid(np.arange(lattice.frames), np.arange(lattice.views_y), np.arange(lattice.views_x),
                                  np.unique(ys), np.unique(xs), indexing="ij")
    return lattice.index(f, vy, vx, y, x).ravel()


def first_round_rays(scene: Scene, batch: int | None = None) -> int:
    """``n_0``: :data:`EARLY_SHARE` of the lattice, at least :data:`MIN_EARLY_RAYS`, at most one ``batch``
    of the synthesis and a sixteenth of the lattice."""
    first = min(max(EARLY_SHARE * scene.lattice.size, MIN_EARLY_RAYS), scene.lattice.size // 16)
    return int(max(1, first if batch is None else min(first, batch)))


def placement_rounds(candidates: int) -> int:
    """Rounds of :func:`choose_placement` over ``candidates`` placements: each keeps the best third until a third
    would be one (of the last round's, :func:`widest_tie` takes one)."""
    rounds, alive = 1, max(1, candidates // 3)
    while alive > 1:
        alive, rounds = max(1, alive // 3), rounds + 1
    return rounds


def capped_rounds(first: int, holdout: int, budget: int | None, rounds: int, reserved: int = 0,
                  spent: int = 0, part: float = 1.0) -> tuple[int, int]:
    """``n_0`` and the held-out rays of an early set within a ray ``budget``: its last of ``rounds`` rounds
    (``n_0 · 2^(rounds - 1)`` rays) and its held-out rays take at most ``part`` of the early room, the least of
    :data:`EARLY_BUDGET_SHARE` of the budget and what the ``reserved`` rays the run renders besides (its validation
    rays) leave of it, less the ``spent`` rays (the range estimate's, a placement's); the held-out rays at most
    half of that (``None``: no budget, ``first`` and ``holdout`` as they are; at least 1 ray each)."""
    if budget is None:
        return first, holdout
    room = int(part * (min(int(EARLY_BUDGET_SHARE * budget), budget - reserved) - spent))
    holdout = max(1, min(holdout, room // 2))
    return int(max(1, min(first, (room - holdout) // 2 ** (rounds - 1)))), int(holdout)


def budget_rays(scene: Scene, ray_budget: float | None) -> int | None:
    """A ray budget (a share of the lattice) in rays, as the synthesis loop counts it; ``None``: none."""
    return None if ray_budget is None else int(np.floor(ray_budget * scene.lattice.size))


def placement_samples(scene: Scene, found: DepthRange, seed: int, batch: int | None, ray_budget: float | None,
                      reserved: int, part: float = 1.0) -> EarlySamples:
    """The early sample set of :func:`choose_placement` (:func:`choose_display`'s arguments): ``n_0`` and the
    held-out rays of :func:`first_round_rays` and :func:`holdout_size`, within ``part`` of the run's early room
    (:func:`capped_rounds`, the range estimate's ``found.index`` spent already)."""
    rounds = placement_rounds(len(placements(found, scene.lattice)))
    first, holdout = capped_rounds(first_round_rays(scene, batch), holdout_size(scene.lattice.size),
                                   budget_rays(scene, ray_budget), rounds, reserved, found.index.size, part)
    return EarlySamples(scene, first, seed, holdout=holdout)


def count_samples(scene: Scene, seed: int, ray_budget: float | None, reserved: int, spent: int) -> EarlySamples:
    """The dense early set of :func:`choose_count` (:func:`tiles`, ``n_0`` :data:`TILE_DENSITY` of them), within what
    the ``spent`` rays leave of the early room (:func:`capped_rounds` of one round: the training rays' ``limit``)."""
    pool = tiles(scene.lattice)
    limit, holdout = capped_rounds(pool.size, holdout_size(pool.size), budget_rays(scene, ray_budget), 1, reserved,
                                   spent)
    return EarlySamples(scene, max(1, int(TILE_DENSITY * pool.size)), seed, pool, holdout, limit)


def placements(depth_range: DepthRange, lattice: RayLattice) -> list[tuple[float, float]]:
    """The candidate ``(front, back)`` layer depths around a range (the module docstring's nine), its span at
    least :func:`~hwdisplay.scenes.depth.least_span` of ``lattice``."""
    span = max(depth_range.span, least_span(lattice))
    mid = 0.5 * (depth_range.near + depth_range.far)
    return [(round(mid + c * span + h * span, 4), round(mid + c * span - h * span, 4))
            for h in HALF_GAPS for c in CENTRES]


def choose_placement(early: EarlySamples, make: Callable[[tuple[float, float]], DisplayModel],
                     depth_range: DepthRange, iterations: int) -> Choice:
    """Successive halving over :func:`placements`: the best third of each round goes on to twice the rays; of
    the last round's, the widest within the noise of the leader (:func:`widest_tie`).

    Parameters
    ----------
    early
        The early sample set.
    make
        ``(front, back) ->`` a fresh display with its layers there.
    depth_range
        The content's range.
    iterations
        Solver iterations per round.
    """
    start = time.perf_counter()
    alive = [(depths, make(depths)) for depths in placements(depth_range, early.scene.lattice)]
    estimates: dict[tuple[float, float], list[float]] = {depths: [] for depths, _ in alive}
    errors: dict[tuple[float, float], list[float]] = {depths: [] for depths, _ in alive}
    rounds = []
    r = 0
    while True:
        for depths, display in alive:
            estimate, error = early.solve(display, r, iterations)
            estimates[depths].append(estimate)
            errors[depths].append(error)
        rounds.append(int(early.train.keys.size))
        alive.sort(key=lambda item: -estimates[item[0]][-1])
        if len(alive) // 3 <= 1:
            break
        alive = alive[:len(alive) // 3]
        r += 1
    best, display = alive[widest_tie([(d, estimates[d][-1], errors[d][-1]) for d, _ in alive])]
    candidates = [{"layer_depths": list(d), "estimates_db": e, "standard_errors_db": errors[d]}
                  for d, e in estimates.items()]
    return Choice("layer_depths", list(best), candidates, rounds, time.perf_counter() - start, display)


def widest_tie(last: Sequence[tuple[tuple[float, float], float, float]]) -> int:
    """The index of the placement :func:`choose_placement` takes from its last round's ``(depths, estimate,
    standard error)``, the leader first: the widest ``front - back`` of those whose estimate is within the standard
    error of its difference from the leader's (``√(se² + se_leader²)``, a NaN error taken as 0; the leader always
    counts), the higher estimate among equal gaps.

    On few rays a narrow pair fits the samples as well as a wide one or better, and the wide pair gains more as the
    run's rays come (more of the content's depth within the layers' reach): the ±0.8 px HCI folder of
    ``benchmarks.placement``, (0, -0.8) against (0.8, -0.8) on uniform rays, 18.06 ± 0.31 against 17.72 ± 0.32 dB
    at 4 % of the lattice, 19.81 against 19.94 at 8 %, 22.70 against 23.07 at 32 % (23.50 and 24.12 dB at the
    budget of 25 %)."""
    lead, lead_error = last[0][1], last[0][2]
    tied = [0] + [i for i, (_, estimate, error) in enumerate(last[1:], 1)
                  if lead - estimate < np.sqrt(np.nan_to_num(error) ** 2 + np.nan_to_num(lead_error) ** 2)]
    return max(tied, key=lambda i: (round(last[i][0][0] - last[i][0][-1], 9), last[i][1]))


def choose_count(early: EarlySamples, make: Callable[[int], DisplayModel], counts: Sequence[int], what: str,
                 iterations: int) -> Choice:
    """The smallest count within :data:`MARGIN_DB` of the next larger candidate, on the growing set.

    Parameters
    ----------
    early
        The early sample set.
    make
        ``count ->`` a fresh display with that rank or number of layers.
    counts
        The candidates, ascending.
    what
        ``rank`` or ``layers`` (the record's name).
    iterations
        Solver iterations per round.
    """
    start = time.perf_counter()
    alive = {count: make(count) for count in counts}
    estimates: dict[int, list[float]] = {count: [] for count in counts}
    rounds: list[int] = []
    chosen, previous = counts[-1], None
    first = max(early.last, 0)  # on from the largest set drawn so far (a placement chosen before)
    for r in range(first, first + COUNT_ROUNDS):
        for count, display in alive.items():
            estimates[count].append(early.solve(display, r, iterations, COUNT_RELAXATION)[0])
        rounds.append(int(early.train.keys.size))
        order = list(counts)
        chosen = next((m for m, bigger in zip(order, order[1:], strict=False)
                       if estimates[bigger][-1] - estimates[m][-1] < MARGIN_DB), order[-1])
        if chosen == previous:
            break
        previous = chosen
    candidates = [{what: count, "estimates_db": e} for count, e in estimates.items()]
    return Choice(what, chosen, candidates, rounds, time.perf_counter() - start, alive[chosen])


def seed_samples(display: DisplayModel, rays: np.ndarray) -> None:
    """Hand rays already rendered for the choices to the synthesis as its first samples: they become the
    display's ``initial_samples`` (Algorithm 2's first batch; rendered, so free)."""
    known = np.union1d(display.initial_samples(), rays)
    display.initial_samples = lambda: known


@dataclass
class Chosen:
    """A display made for a target with what it models chosen (:func:`choose_display`).

    Attributes
    ----------
    display
        The display, solved on the early samples where anything was chosen, and seeded with every ray
        rendered for the choice (:func:`seed_samples`).
    record
        The ``result.json`` fields: ``depth_range``, ``depth_range_source`` (and ``depth_range_estimate``),
        ``layer_depths_source`` (``chosen``, ``option``), ``layer_placement``, ``rank_choice`` or
        ``layers_choice``.
    text
        One line for the terminal: what was chosen and why.
    """

    display: DisplayModel
    record: dict[str, object]
    text: str


#: The placement rule, as recorded.
PLACEMENT_RULE = (f"successive halving over {len(CENTRES) * len(HALF_GAPS)} placements around the depth range "
                  "(centres mid + span*(-1/4, 0, 1/4), half gaps span*(1/2, 1/4, 1/8)), the best third kept per "
                  "round on twice the early rays, by the held-out PSNR estimate; of the last round's, the widest "
                  "within the standard error of its difference from the leader")
#: The count rule, as recorded.
COUNT_RULE = (f"the smallest candidate whose held-out PSNR estimate is within {MARGIN_DB:g} dB of the next larger "
              "one, on the early rays as they grow (until the choice holds twice)")


def _depth_range(scene: Scene, depths: tuple[float, ...] | None) -> DepthRange:
    """The content's depth range (:func:`~hwdisplay.scenes.depth.content_range`); with ``--layer-depths`` only a
    check of them (no advice; a warning where they disagree), and the range they span where nothing better is
    known."""
    from hwdisplay.scenes.depth import content_range, disagreement

    found = content_range(scene, warn=depths is None)
    if depths is None:
        return found
    if found.source == "default":  # nothing better known: the range is the one the user gave
        return DepthRange(max(depths), min(depths), "option", found.confidence, found.rays, found.seconds,
                          found.index)
    disagreement(found, depths, least_span(scene.lattice))
    return found


def choose_display(scene: Scene, make: Callable[[tuple[float, ...], int], DisplayModel], stacked: int | None,
                   depths: tuple[float, ...] | None, count: int | str, iterations: int, seed: int,
                   batch: int | None = None, ray_budget: float | None = None, reserved: int = 0) -> Chosen:
    """Make the display for ``scene``, choosing what the options leave open.

    Parameters
    ----------
    scene
        The target.
    make
        ``(depths, count) ->`` a fresh display (count: the rank of a dual-layer display, the layers of a
        multilayer one).
    stacked
        ``None`` for a dual-layer display (two depths); for a multilayer display the number of layers its
        placement candidates spread over when the count is chosen too (its default count).
    depths
        ``--layer-depths`` (always wins), or ``None``: chosen by :func:`choose_placement`.
    count
        The rank or number of layers, or ``"auto"``: chosen by :func:`choose_count`.
    iterations
        Solver iterations per round.
    seed
        Seed of the early samples.
    batch
        Rays per iteration of the synthesis (the first round takes at most that many); ``None``: no cap.
    ray_budget
        The run's ray budget as a share of the lattice (``SynthesisOptions.ray_budget``): the choices' early
        rays (range estimate, placement, count) take at most :data:`EARLY_BUDGET_SHARE` of it, split as the
        module docstring says; ``None``: no budget.
    reserved
        Rays of that budget the run renders besides (its validation rays, ``synthesis.validation_size``): the
        choices' early rays leave them room.

    Returns
    -------
    Chosen
    """
    given = None if depths is None or count == "auto" else make(tuple(depths), int(count))  # refused by name
    found = _depth_range(scene, depths)
    record: dict[str, object] = {**found.record(), **({} if depths is None else {"layer_depths_source": "option"})}
    lines = [f"content depth range {found.near:.3g},{found.far:.3g} px/view ({found.source})"]
    auto = count == "auto"
    counts = (AUTO_RANKS if stacked is None else AUTO_LAYERS) if auto else (int(count),)
    default_count = (3 if stacked is None else stacked) if auto else int(count)

    def spread(front_back: Sequence[float], n: int) -> tuple[float, ...]:
        return tuple(front_back) if stacked is None else tuple(float(d) for d in np.linspace(*front_back, n))

    rendered = [found.index]
    if depths is None:
        early = placement_samples(scene, found, seed, batch, ray_budget, reserved, PLACEMENT_ROOM_SHARE if auto else 1)
        placement = choose_placement(early, lambda d: make(spread(d, default_count), default_count), found,
                                     iterations)
        extent = tuple(placement.value)
        record["layer_depths_source"] = "chosen"
        record["layer_placement"] = placement.record(PLACEMENT_RULE)
        display, chosen_count = placement.display, default_count
        rendered.append(early.rays)
        lines.append(f"layers {extent[0]:.3g},{extent[1]:.3g} chosen of {len(placement.candidates)} placements in "
                     f"{placement.seconds:.1f} s")
    else:
        extent = (depths[0], depths[-1])
        display, chosen_count = None, default_count
    if auto:
        what = "rank" if stacked is None else "layers"
        dense = count_samples(scene, seed, ray_budget, reserved, np.unique(np.concatenate(rendered)).size)
        pick = choose_count(dense, lambda n: make(spread(extent, n), n), counts, what, iterations)
        rendered.append(dense.rays)
        record[f"{what}_choice"] = pick.record(COUNT_RULE)
        display, chosen_count = pick.display, pick.value
        lines.append(f"{what} {pick.value} chosen of {counts[0]}-{counts[-1]} in {pick.seconds:.1f} s")
    if display is None:
        display = given if given is not None else make(tuple(depths), chosen_count)
    known = np.unique(np.concatenate(rendered))
    if known.size:
        seed_samples(display, known)
        lines.append(f"{100 * known.size / scene.lattice.size:.2f}% of the rays rendered for it (the run's first "
                     "samples)")
    return Chosen(display, record, "; ".join(lines))
