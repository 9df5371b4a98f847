"""The stopping rules of the synthesis loop (:mod:`hwdisplay.synthesis`): budgets, a target PSNR, convergence.

A run stops at the first rule that fires after an iteration: the target PSNR reached by the validation
estimate, the ray, sample or time budget spent (:func:`stop_reason`), or, with none of those given, the run
no longer improving (:func:`converged`); else after ``max_iterations``. Why it stopped is recorded as
``stop_reason`` (one of :data:`STOP_WORDS` or ``target-psnr``).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from hwdisplay.synthesis import SynthesisOptions

#: Solver iterations (multiplicative updates, SART sweeps) per iteration of the loop: ``adaptive`` and
#: ``uniform`` (Algorithm 2, line 8) and ``full``, whose iterations are only the checks of its convergence stop
#: (a check costs an objective on every ray: about a third of 20 updates on builtin:planes, more than 20 on
#: builtin:slice2d), so it checks every 40.
SOLVER_ITERATIONS = 20
FULL_SOLVER_ITERATIONS = 40


def placement_iterations(options: SynthesisOptions) -> int:
    """Solver iterations per round of the early solves that choose the layers
    (:func:`~hwdisplay.selection.choose_display`): ``options.solver_iterations`` for the sampled methods; for
    ``full``, whose ``solver_iterations`` are the updates between checks of its stop, not a solve's length,
    :data:`SOLVER_ITERATIONS` (40 early updates a round chose another placement on the rendered Cornell box of
    ``benchmarks.real_content``, seed 0: 33.9 dB, where 20 give 43.4)."""
    return SOLVER_ITERATIONS if options.method == "full" else int(options.solver_iterations)

#: ``full`` stops when an iteration lowers the objective of Eq. 5 by less than this fraction of it (the
#: default of ``tolerance``). Its dual-layer updates are over-relaxed (:mod:`hwdisplay.solvers.relaxation`).
#: Measured (30 iterations of 40 updates, dual-layer rank 3, seed 0): on builtin:planes it stops at iteration
#: 6, 0.038 dB under the 30th, on builtin:slice2d at 7, 0.028 dB under (1.5e-3: 8 and 8, 0.026 and 0.023 dB).
FULL_TOLERANCE = 2.5e-3
#: ``adaptive`` and ``uniform`` with no budget and no target stop when over the last :data:`PATIENCE`
#: iterations the validation estimate rose by less than the standard error of that rise, or when its least-squares
#: slope against the share of the lattice rendered, over the last :data:`SLOPE_WINDOW` iterations, is under
#: :data:`MIN_GAIN_DB` per 1 % of the lattice's rays (what rendering more still buys; a fit over five iterations,
#: where a difference of two is at the mercy of a few validation rays). Measured on the 7 cases of
#: ``benchmarks.stops`` x seeds 0-2 against the issue's claim (at most 25 % of the rays, within 0.5 dB of
#: ``full``): the default runs' whole trajectories recorded (at 402c18d) and the rules replayed on them, a rise
#: of 0.05 dB per 1 % on the true PSNR would stop all 21 within it (on f897d4a's 2 miss, at 25.3 %,
#: and 0.06 dB stops all 21); on the estimate 3 miss, against 7 for the rule before (0.1 dB over the last 3
#: iterations of 1 % each). Run as shipped (c233af6): 5 of 21 miss, against 6 for the rule before;
#: at f897d4a (the stratified sampler's uniform share decaying with no budget) 4 of 21; all on the 9 x 9-view HCI
#: folders, whose curves pass 0.5 dB under ``full`` at 19-22 % of the rays, where the estimate's noise (its slope
#: over 5 iterations off by 0.025 dB per 1 % rms) moves the stop by several per cent either way; with the
#: 4096 validation rays such a run holds out since fecd6a4 (:data:`~hwdisplay.synthesis.STOP_VALIDATION`), 2 of
#: 21, both on the folders.
PATIENCE = 3
SLOPE_WINDOW = 5
MIN_GAIN_DB = 0.05
#: The iterations of validation errors the rules look back over.
HISTORY = max(PATIENCE + 1, SLOPE_WINDOW)
#: Why a run stopped (``stop_reason``) that is not reaching ``target_psnr``, in words for the summary line.
STOP_WORDS = {"ray-budget": "the ray budget was spent", "sample-budget": "the sample budget was reached",
              "time-budget": "the time budget ran out", "max-iterations": "max_iterations ran out",
              "converged": "it stopped improving", "closed-form": "the method has no iterations to run"}
#: The fields (:class:`~hwdisplay.errors.FieldsNamed`) that the words of :data:`STOP_WORDS` name, by reason.
STOP_FIELDS = {"max-iterations": ("max_iterations",)}
#: The methods that render every ray and so take no ray or sample budget.
EVERY_RAY = ("full", "greedy")


def stop_reason(options: SynthesisOptions, estimate: float, rendered: int, used: int, budget: int, total: int,
                elapsed: float) -> str:
    """The user's rule that fires after an iteration, else ``""``: ``target-psnr`` (the validation estimate
    reached ``target_psnr``), ``ray-budget`` (``rendered`` reached the ``budget`` of the ``total`` rays),
    ``sample-budget`` (the sample set holds ``used`` rays, ``sample_budget`` of them) or ``time-budget``."""
    if options.target_psnr is not None and estimate >= options.target_psnr:
        return "target-psnr"
    if options.method not in EVERY_RAY and rendered >= min(budget, total):
        return "ray-budget"
    if options.method not in EVERY_RAY and options.sample_budget is not None and used >= options.sample_budget * total:
        return "sample-budget"
    if options.time_budget is not None and elapsed >= options.time_budget:
        return "time-budget"
    return ""


def converged(options: SynthesisOptions, objective: list[float], errors: list[np.ndarray],
              shares: Sequence[float]) -> str:
    """``converged`` when the run has stopped improving, else ``""``.

    ``full``: the last iteration lowered the objective of Eq. 5 (on all rays) by less than
    ``options.tolerance`` of its value. ``adaptive`` and ``uniform`` with no ray, sample or time budget and
    no target: over the last :data:`PATIENCE` iterations the squared error on the validation rays (``errors``,
    per ray, one array per iteration) fell by less than the standard error of that fall (paired, ray by
    ray: the set is fixed, so what the estimate gained is measured against the noise of the gain itself),
    or over the last :data:`SLOPE_WINDOW` iterations the estimate rose by less than :data:`MIN_GAIN_DB` per 1 % of
    the lattice rendered (:func:`gain_per_share`; ``shares``: the share of the lattice rendered at each
    iteration of ``errors``). A budget or a target is the user's own rule and replaces this one; a run with no
    validation rays (or measured exactly, on the whole target) has only ``max_iterations``.
    """
    if options.method == "full":
        return "converged" if len(objective) >= 2 and objective[-2] - objective[-1] < options.tolerance * abs(
            objective[-2]) else ""
    if not stops_by_itself(options) or len(errors) <= PATIENCE or errors[-1].size < 2:
        return ""
    fall = errors[-1 - PATIENCE] - errors[-1]
    if fall.mean() < fall.std(ddof=1) / np.sqrt(fall.size):
        return "converged"
    gain = gain_per_share(errors[-SLOPE_WINDOW:], shares[-SLOPE_WINDOW:]) if len(errors) >= SLOPE_WINDOW else np.inf
    return "converged" if gain < MIN_GAIN_DB else ""


def stops_by_itself(options: SynthesisOptions) -> bool:
    """Whether a sampled run (``adaptive``, ``uniform``) stops on :func:`converged`'s validation rules: no ray,
    sample or time budget and no target, the user's own rules, given."""
    return options.method not in EVERY_RAY and all(
        v is None for v in (options.ray_budget, options.sample_budget, options.time_budget, options.target_psnr))


def gain_per_share(errors: Sequence[np.ndarray], shares: Sequence[float]) -> float:
    """The least-squares slope of the validation estimate (dB, ``-10 log10`` of the mean squared ``errors`` of
    each iteration) against the share of the lattice rendered (``shares``), in dB per 1 % of the lattice's rays
    (``inf`` where the share did not grow: no new ray to measure a gain by)."""
    x = 100 * np.asarray(shares, dtype=np.float64)
    if x.size != len(errors) or x.size < 2 or np.ptp(x) <= 0:
        return np.inf
    y = -10 * np.log10(np.maximum([float(np.mean(e)) for e in errors], np.finfo(np.float64).tiny))
    return float(np.polyfit(x, y, 1)[0])
