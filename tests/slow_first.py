"""The suite's longest tests started first, one share on each xdist worker (``make test``: ``--dist worksteal``).

``worksteal`` hands each of the ``W`` workers a contiguous share of the collection (the first ``N // W`` tests,
then half of the rest, and so on), and a worker that runs dry steals the *tail* of the longest queue. A test of
half a minute near a share's end therefore often starts last and alone: the run waits on it with the other
workers idle. :func:`order` moves the tests of :data:`SLOW` to the heads of the shares, each to the share with
the least of them so far (longest first), and fills every share up to its size with the other tests in their
collected order. Nothing else changes: the same tests run, each once, every worker collects the same order.

An entry is a test with given parameters, a test (every parametrization of it) or a whole module: a module whose
tests share module-scoped fixtures (a Ray cluster, an Xvfb server, results made once) moves as one piece, so that
its fixtures are still set up once per worker.
"""

from __future__ import annotations

import pytest

#: Node-id prefixes of the long tests, with their seconds in a full run (``-n 3`` on 2 shared cores, measured
#: with ``--durations`` at aef816d; setup included). Only the order of the weights matters for the placement.
SLOW: dict[str, float] = {
    "tests/test_render_workers.py": 45.0,  # a Ray cluster and actors: module fixtures
    "tests/test_live_window.py": 40.0,  # an Xvfb server: module fixture
    "tests/test_refine.py::test_refine_gains_a_db_where_it_looked_and_loses_nothing_held_out": 34.0,
    "tests/test_result_schema.py": 30.0,  # every kind of result written once: module fixture
    "tests/test_result_safety.py": 30.0,  # an earlier result made once: module fixture (stolen, it was made 3 times)
    "tests/test_malformed_inputs.py": 22.0,
    "tests/test_play.py::test_demo_ends_with_a_virtual_playback": 21.0,
    "tests/test_hdr.py::test_hdr_play_solves_numbered_exr_frames_first": 19.0,
    "tests/test_readme_outside_content.py::test_a_mitsuba_render_as_a_folder_and_its_centre_view_as_a_photograph":
        18.0,
    **{f"tests/test_claims.py::test_4d_scene_tomographic_stack_stratified_adaptive_beats_uniform_at_the_same_budget"
       f"[{seed}]": 15.0 for seed in (0, 1)},
    **{f"tests/test_claims.py::test_4d_scene_stratified_adaptive_beats_uniform_at_the_same_budget[{seed}]": 12.5
       for seed in (0, 1)},
    "tests/test_backlight_faults.py::test_native_on_a_corrupting_link_counts_what_the_device_did_not_show": 14.0,
    "tests/test_animation.py::test_filtered_beats_independent_at_transitions_on_the_builtin_scene": 13.0,
    "tests/test_calibrate_backlight.py::test_backlight_step_recovers_sigma_gains_and_positions": 12.0,
    "tests/test_prototype_synthesis.py::test_animate_and_dryrun_take_the_prototype": 11.0,
    "tests/test_claims.py::test_4d_scene_tomographic_stack_adaptive_within_half_a_db_of_full_with_15_percent_of_the_rays":
        11.0,
    "tests/test_relaxation.py::test_the_safeguard_takes_the_numpy_references_decisions_at_rank_1_grey_float64_and_in"
    "_short_runs": 20.0,  # added at 2826595 (30 s in a loaded run)
}


def _entry(nodeid: str) -> str | None:
    """The :data:`SLOW` entry ``nodeid`` belongs to, if any: the test with these parameters, the test with any, or
    its module."""
    for key in (nodeid, nodeid.split("[", 1)[0], nodeid.split("::", 1)[0]):
        if key in SLOW:
            return key
    return None


def share_sizes(count: int, workers: int) -> list[int]:
    """The shares ``worksteal`` first hands out: worker ``i`` gets a ``1 / (workers - i)`` part of what is left."""
    sizes = []
    for i in range(workers):
        sizes.append((count - sum(sizes)) // (workers - i))
    return sizes


def order(items: list[pytest.Item], workers: int) -> list[pytest.Item]:
    """``items`` reordered for ``workers`` workers: the :data:`SLOW` entries at the heads of the shares (longest
    first, each to the share with the least seconds so far), the rest in collected order behind them."""
    groups: dict[str, list[pytest.Item]] = {}
    rest = []
    for item in items:
        entry = _entry(item.nodeid)
        (groups.setdefault(entry, []) if entry else rest).append(item)
    shares: list[list[pytest.Item]] = [[] for _ in range(workers)]
    seconds = [0.0] * workers
    for entry in sorted(groups, key=lambda e: -SLOW[e]):
        least = seconds.index(min(seconds))
        shares[least].extend(groups[entry])
        seconds[least] += SLOW[entry]
    for share, size in zip(shares, share_sizes(len(items), workers), strict=True):
        room = max(0, size - len(share))
        share.extend(rest[:room])
        del rest[:room]
    shares[-1].extend(rest)
    return [item for share in shares for item in share]
