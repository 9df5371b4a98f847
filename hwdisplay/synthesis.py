"""Synthesis: Algorithm 2 (adaptive or uniform sampling), Algorithm 1 (every ray), a display's closed-form start.

This module holds the loop's options, its record and :func:`synthesize`; the loop itself, one for stills,
animation frames and HDR frames alike, is :mod:`hwdisplay.synthesis_loop`, its stopping rules
:mod:`hwdisplay.stops`.

Algorithm 2 alternates sampling new rays (line 4; :mod:`hwdisplay.sampling`), finding the display
parameters they touch (line 6; ``Solver.set_samples``) and solving the small problem of Eq. 5 on all rays
sampled so far (line 8; ``Solver.run``, the display's solver of :mod:`hwdisplay.solvers`). Algorithm 1
renders every ray first and then solves.
Both are measured the same way: rays rendered (the validation rays included), rays used by the solver,
a PSNR estimated on a small uniform validation set held out of the solve, and optionally the PSNR against
the whole target. The target is scaled into the display's range first (the scale is reported).
A display may first read the whole target in a pre-pass for parameters it fixes outright (pixel sharing's
low-resolution image); those reads are reported apart, as ``prepass_rays``, not as rendered samples, and
such a display's PSNR is then measured on the whole target at every iteration instead of estimated (its
solve takes whole groups of rays, ``Solver.companions``, so validation rays could not stay out).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field, replace
from typing import Any

import numpy as np

from hwdisplay import stops
from hwdisplay.displays.base import DisplayModel
from hwdisplay.errors import InputError
from hwdisplay.priors import SMOOTHNESS_AUTO
from hwdisplay.sampling import SETTLE_SHARE, MetropolisSampler, Sampler, StratifiedSampler, UniformSampler
from hwdisplay.scenes.base import Scene
from hwdisplay.stops import (  # noqa: F401 (the loop's rules)
    FULL_SOLVER_ITERATIONS,
    FULL_TOLERANCE,
    MIN_GAIN_DB,
    PATIENCE,
    SLOPE_WINDOW,
    SOLVER_ITERATIONS,
    STOP_WORDS,
)

#: ``greedy`` keeps a display's closed-form start (:class:`~hwdisplay.synthesis_loop.GreedyStart`: the HDR
#: display's LED levels of Seetzen et al. 2004).
METHODS = ("adaptive", "uniform", "full", "greedy")
#: The residual-following samplers of ``adaptive``.
SAMPLERS = ("metropolis", "stratified")
EVALUATE = ("none", "final", "every")
#: The default batch (rays per iteration) is this share of the lattice's rays, clamped to
#: [:data:`BATCH_MIN`, :data:`BATCH_MAX`] and to the lattice (:func:`default_batch`).
BATCH_SHARE = 0.01
BATCH_MIN, BATCH_MAX = 500, 200_000
#: The default stratum (views and pixels, ``(view_y, view_x, y, x)``), its pixel sides doubled while the
#: lattice would hold more than :data:`MAX_STRATA` strata (the sampler keeps a few numbers per stratum).
STRATUM = (4, 4, 4, 4)
MAX_STRATA = 1 << 16
@dataclass
class SynthesisOptions:
    """Knobs of the synthesis loop; each trades speed for accuracy.

    Parameters
    ----------
    method
        ``adaptive`` (Algorithm 2 with a sampler that follows the residual), ``uniform`` (Algorithm 2 with
        uniform samples: the ablation), ``full`` (Algorithm 1: every ray) or ``greedy`` (every ray read, no
        solve: the display's closed-form start, where it has one, e.g. HDR's Seetzen et al. 2004).
    sampler
        ``adaptive``'s sampler: ``metropolis``, the Metropolis–Hastings chains of Algorithm 3
        (:class:`~hwdisplay.sampling.MetropolisSampler`), or ``stratified``, residual-driven stratified
        sampling whose rays are weighted in the solve (:class:`~hwdisplay.sampling.StratifiedSampler`;
        dual-layer and multilayer); ``None``: ``stratified`` where the display weights its samples, else
        ``metropolis`` (:func:`resolve`; stratified beat uniform sampling at the same budget in every
        benchmark, the chains tie or trail it).
    samples_per_iteration
        Rays proposed (and rendered) per iteration: chains × chain length for ``metropolis``; ``None``:
        :func:`default_batch` of the lattice.
    chain_length
        ``I`` of Algorithm 3: proposals per chain per iteration.
    solver_iterations
        Multiplicative-update (or other solver) iterations per iteration of Algorithm 2 (line 8); ``None``:
        :data:`SOLVER_ITERATIONS`, or :data:`FULL_SOLVER_ITERATIONS` for ``full`` (whose iterations are the
        checks of its convergence stop).
    max_iterations
        ``K`` of Algorithm 2: an upper bound (``full`` stops when the objective of Eq. 5 falls by less than
        ``tolerance`` of itself in an iteration; ``adaptive`` and ``uniform`` with no budget and no target
        when the validation estimate stops rising, :func:`hwdisplay.stops.converged`).
    tolerance
        ``full``: the relative fall of the objective in an iteration below which it stops (``0``: it runs
        ``max_iterations``).
    target_psnr
        Stop once the validation estimate reaches this PSNR (dB).
    ray_budget
        Stop once this fraction of the lattice's rays has been rendered (proposals are capped so the
        budget is not exceeded).
    sample_budget
        Stop once the solver's sample set holds this fraction of the lattice's rays (for a display that
        read the whole target in a pre-pass, where what the samples cost is the solve, not rendering).
    time_budget
        Stop after this many seconds.
    epsilon
        ``ε`` of Algorithm 3, line 8: chains do not move onto proposals whose residual is at or below it
        (nor are those recorded, when only accepted moves are, ``record_rejected=False``).
    sigma
        σ of the Gaussian proposal, lattice units (one value or one per dimension).
    restart_below
        A chain whose acceptance over an iteration is below this is re-seeded uniformly.
    temper
        β: the chains target ``b ∝ ρ^β`` (1 is Eq. 4; see :class:`~hwdisplay.sampling.MetropolisSampler`).
    strata
        ``stratified``: stratum size in rays, ``(view_y, view_x, y, x)`` (one frame each); ``None``:
        :func:`default_strata` of the lattice.
    uniform_share
        ``stratified``: α, the share of each iteration's rays allocated to the strata by size alone (with no
        ``ray_budget``, decaying past :data:`~hwdisplay.sampling.SETTLE_SHARE` of the lattice sampled).
    coverage
        ``stratified``: the fewest sampled rays through each sparsely reached layer pixel (the margins only the
        outer views reach); after each batch, one more ray through every such pixel with fewer (within the budget
        left, at most half a batch: :meth:`~hwdisplay.displays.base.DisplayModel.coverage_rays`, the displays'
        layer pixels); ``0``: off.
    smoothness
        β of the layers' graph-smoothness prior in a dual-layer ``adaptive`` solve on a sparse sample set
        (:mod:`hwdisplay.priors`), in rays through a layer pixel, a number ``>= 0``: 0 is off (Eq. 9 as the paper
        has it), above 0 fixed; or ``"auto"`` (:data:`SMOOTHNESS_AUTO`, the default): β = 1 or none, chosen on
        the validation rays (:class:`~hwdisplay.priors.HeldOutChoice`).
    record_rejected
        Solve on every rendered ray, rejected proposals included (``False``: accepted moves only, as in
        Algorithm 3, line 10); ``None``: the display's solver's choice (``Solver.records_rejected``).
    validation_rays
        Size of the held-out uniform validation set; ``None`` picks 1 % of the lattice, 256 to 16384 (more for a
        run that stops by itself: :func:`validation_size`).
    evaluate
        PSNR against the whole target: ``none``, ``final`` or ``every`` iteration (chunked; not counted as
        rendering).
    seed
        Seed of every random process (chains, uniform samples, validation set, initial layers).
    """

    method: str = "adaptive"
    sampler: str | None = None
    samples_per_iteration: int | None = None
    chain_length: int = 5
    solver_iterations: int | None = None
    max_iterations: int = 30
    tolerance: float = FULL_TOLERANCE
    target_psnr: float | None = None
    ray_budget: float | None = None
    sample_budget: float | None = None
    time_budget: float | None = None
    epsilon: float = 1e-4
    sigma: float | tuple[float, ...] = 3.0
    restart_below: float = 0.3
    temper: float = 0.5
    strata: tuple[int, int, int, int] | None = None
    uniform_share: float = 0.6
    coverage: int = 2
    smoothness: float | str = SMOOTHNESS_AUTO
    record_rejected: bool | None = None
    validation_rays: int | None = None
    evaluate: str = "none"
    seed: int = 0

    def __post_init__(self) -> None:
        if self.solver_iterations is None:
            self.solver_iterations = FULL_SOLVER_ITERATIONS if self.method == "full" else SOLVER_ITERATIONS

    def check(self) -> None:
        """Raise ``InputError`` naming the field (and its value) that makes no sense."""
        if self.method not in METHODS:
            raise InputError(f"method must be one of {', '.join(METHODS)}, got {self.method!r}", field="method")
        if self.sampler is not None and self.sampler not in SAMPLERS:
            raise InputError(f"sampler must be one of {', '.join(SAMPLERS)}, got {self.sampler!r}", field="sampler")
        if self.sampler not in (None, "metropolis") and self.method != "adaptive":
            raise InputError(f"sampler {self.sampler} is adaptive's sampler; method {self.method} has its own",
                             field=("sampler", "method"))
        strata = STRATUM if self.strata is None else self.strata
        if len(strata) != 4 or not all(isinstance(v, (int, np.integer)) and v >= 1 for v in strata):
            raise InputError(f"strata must be 4 positive integers VIEW_Y,VIEW_X,Y,X, got {self.strata!r}",
                             field="strata")
        MetropolisSampler.check(self.epsilon, self.sigma, self.restart_below, self.temper)  # whichever sampler runs
        if not 0 <= self.uniform_share <= 1:
            raise InputError(f"uniform_share must be in [0, 1], got {self.uniform_share}", field="uniform_share")
        if not isinstance(self.coverage, (int, np.integer)) or isinstance(self.coverage, bool) or self.coverage < 0:
            raise InputError(f"coverage must be an integer >= 0, got {self.coverage!r}", field="coverage")
        if self.smoothness != SMOOTHNESS_AUTO and not (isinstance(self.smoothness, (int, float, np.number))
                                                       and np.isfinite(self.smoothness) and self.smoothness >= 0):
            raise InputError(f"smoothness must be {SMOOTHNESS_AUTO!r} or a finite number >= 0, got "
                             f"{self.smoothness!r}", field="smoothness")
        if self.evaluate not in EVALUATE:
            raise InputError(f"evaluate must be one of {', '.join(EVALUATE)}, got {self.evaluate!r}", field="evaluate")
        for name in ("samples_per_iteration", "chain_length", "solver_iterations", "max_iterations"):
            value = getattr(self, name)
            if value is None and name == "samples_per_iteration":
                continue
            if not isinstance(value, (int, np.integer)) or value < 1:
                raise InputError(f"{name} must be a positive integer, got {value!r}", field=name)
        if not (np.isfinite(self.tolerance) and 0 <= self.tolerance < 1):
            raise InputError(f"tolerance must be in [0, 1), got {self.tolerance}", field="tolerance")
        if self.target_psnr is not None and not np.isfinite(self.target_psnr):
            raise InputError(f"target_psnr must be a finite number of dB, got {self.target_psnr}",
                             field="target_psnr")
        if self.ray_budget is not None and not 0 < self.ray_budget <= 1:
            raise InputError(f"ray_budget is a fraction of the rays in (0, 1], got {self.ray_budget}",
                             field="ray_budget")
        if self.sample_budget is not None and not 0 < self.sample_budget <= 1:
            raise InputError(f"sample_budget is a fraction of the rays in (0, 1], got {self.sample_budget}",
                             field="sample_budget")
        if self.time_budget is not None and not self.time_budget > 0:
            raise InputError(f"time_budget must be > 0 seconds, got {self.time_budget}", field="time_budget")
        if self.validation_rays is not None and self.validation_rays < 0:
            raise InputError(f"validation_rays must be >= 0, got {self.validation_rays}", field="validation_rays")
        if self.target_psnr is not None and self.validation_rays is not None and self.validation_rays < 2:
            raise InputError(f"target_psnr needs at least 2 validation rays to estimate PSNR on, got "
                             f"validation_rays {self.validation_rays}", field=("target_psnr", "validation_rays"))
        if self.method in stops.EVERY_RAY and (self.ray_budget is not None or self.sample_budget is not None):
            raise InputError("ray_budget and sample_budget apply to adaptive and uniform; "
                             f"{self.method} renders every ray", field=("ray_budget", "sample_budget"))
        if not isinstance(self.seed, (int, np.integer)) or self.seed < 0:
            raise InputError(f"seed must be an integer >= 0, got {self.seed!r}", field="seed")


@dataclass
class Iteration:
    """One iteration of the loop, as recorded in ``result.json``'s ``history``."""

    iteration: int
    rays_rendered: int
    rays_used: int
    psnr_estimate_db: float
    psnr_db: float | None
    elapsed_s: float
    acceptance: float
    restarts: int
    #: Standard error of ``psnr_estimate_db`` (the validation rays are a random sample; heavy-tailed
    #: errors, such as a few badly fitted edges, make it an underestimate).
    psnr_estimate_se_db: float = float("nan")
    #: ``full``: the objective of Eq. 5 on all rays after the iteration's solve (``tolerance`` stops on it).
    objective: float = float("nan")


@dataclass
class SynthesisResult:
    """What a synthesis run produced and measured.

    ``display`` holds the final parameters ξ; ``sample_index`` the rays the solver used; the rest is
    the record written to ``result.json`` by :meth:`summary`.
    """

    display: DisplayModel
    scene: Scene
    options: SynthesisOptions
    scale: float
    sample_index: np.ndarray
    validation_index: np.ndarray
    history: list[Iteration] = field(default_factory=list)
    psnr_db: float | None = None
    #: Display-specific measures against the whole target (e.g. a baseline's PSNR), when evaluated.
    evaluation: dict[str, float] = field(default_factory=dict)
    wall_s: float = 0.0
    render_s: float = 0.0
    sample_s: float = 0.0
    optimize_s: float = 0.0
    #: Rays the display read in a pre-pass over the whole target (``Solver.prepass``), and its time.
    prepass_rays: int = 0
    prepass_s: float = 0.0
    stop_reason: str = ""
    #: What was chosen for the display before the run (:mod:`hwdisplay.selection`): the content's depth range
    #: and its source, the layer placement, the rank or layer count, each with its candidates' estimates.
    choices: dict[str, Any] = field(default_factory=dict)

    @property
    def rays_total(self) -> int:
        """Rays in the target's lattice."""
        return self.scene.lattice.size

    @property
    def psnr_estimate_db(self) -> float:
        """The last PSNR estimate on the validation set."""
        return self.history[-1].psnr_estimate_db if self.history else float("nan")

    @property
    def target_reached(self) -> bool | None:
        """Whether the run reached ``--target-psnr`` (``None``: no target was given)."""
        return None if self.options.target_psnr is None else self.stop_reason == "target-psnr"

    def stop_text(self) -> str:
        """Why the run stopped, for its summary line: ``stop: REASON``, and, when a target was given and
        missed, that it was missed and why (e.g. ``target 30.00 dB not reached: the ray budget was
        spent (stop: ray-budget)``)."""
        if self.target_reached is False:
            return (f"target {self.options.target_psnr:.2f} dB not reached: {STOP_WORDS[self.stop_reason]} "
                    f"(stop: {self.stop_reason})")
        return f"stop: {self.stop_reason}"

    def summary(self) -> dict[str, Any]:
        """The ``result.json`` record (JSON-ready)."""
        options = asdict(self.options)
        return json_ready({
            "display": self.display.name,
            "method": self.options.method,
            "scene": self.scene.name,
            "scene_metadata": self.scene.metadata,
            "seed": self.options.seed,
            "rays_total": self.rays_total,
            "rays_rendered": self.scene.rays_rendered,
            "rays_used": int(self.sample_index.size),
            "rays_rendered_fraction": self.scene.rays_rendered / self.rays_total,
            "prepass_rays": self.prepass_rays,
            "prepass_s": self.prepass_s,
            "validation_rays": int(self.validation_index.size),
            "psnr_db": self.psnr_db,
            "psnr_estimate_db": self.psnr_estimate_db,
            "psnr_estimate_se_db": self.history[-1].psnr_estimate_se_db if self.history else None,
            "target_scale": self.scale,
            "wall_s": self.wall_s,
            "render_s": self.render_s,
            "rendered_on": "in-process" if self.scene.pool is None else self.scene.pool.describe(),
            "sample_s": self.sample_s,
            "optimize_s": self.optimize_s,
            "iterations": len(self.history),
            "stop_reason": self.stop_reason,
            "target_reached": self.target_reached,
            "lattice": {"frames": self.scene.lattice.frames, "views_y": self.scene.lattice.views_y,
                        "views_x": self.scene.lattice.views_x, "height": self.scene.lattice.height,
                        "width": self.scene.lattice.width, "channels": self.scene.lattice.channels},
            "display_config": self.display.config(),
            "options": options,
            "history": [asdict(it) for it in self.history],
            **self.evaluation,
            **self.choices,
        })


def json_ready(value: Any) -> Any:
    """Replace non-finite floats by ``None`` (JSON has no NaN/inf) and NumPy scalars by Python ones,
    recursively."""
    if isinstance(value, dict):
        return {k: json_ready(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [json_ready(v) for v in value]
    if isinstance(value, (float, np.floating)):
        return float(value) if np.isfinite(value) else None
    if isinstance(value, np.integer):
        return int(value)
    return value


#: The least validation set of a run that stops by itself (:func:`hwdisplay.stops.stops_by_itself`), at most
#: :data:`STOP_VALIDATION_SHARE` of the lattice: the slope :func:`~hwdisplay.stops.converged` stops on is read from
#: these rays. On the 9 x 9-view folders of ``benchmarks.stops`` (248,832 rays), whose 1 % (2488 rays, 1 % of
#: which carry half the squared error on ±0.3) put the slope over 5 iterations 0.025 dB per 1 % off the true one
#: (rms), recorded whole and replayed at seeds 0-2 (commit a47494f): 4096 rays, 0.65 % more of the lattice, and
#: the stop misses the claim (at most 25 % of the rays, within 0.5 dB of ``full``) on 2 of the 9 runs, against 4
#: (and on none of the built-ins' 12, at fecd6a4).
STOP_VALIDATION = 4096
STOP_VALIDATION_SHARE = 0.02


def validation_size(options: SynthesisOptions, total: int) -> int:
    """The size of the held-out validation set of a lattice of ``total`` rays: ``options.validation_rays``, or
    1 % of the rays, between 256 (a quarter of the rays at most) and 16384; for a run that stops by itself
    (:func:`~hwdisplay.stops.stops_by_itself`: ``adaptive`` or ``uniform``, no budget, no target), at least
    :data:`STOP_VALIDATION` rays where that is at most :data:`STOP_VALIDATION_SHARE` of the lattice, else that
    share (never fewer than the 1 % rule gives)."""
    if options.validation_rays is not None:
        return min(options.validation_rays, total)
    size = min(max(total // 100, min(256, total // 4)), 16384)
    if stops.stops_by_itself(options):
        size = max(size, min(STOP_VALIDATION, int(STOP_VALIDATION_SHARE * total)))
    return int(size)


def default_batch(total: int) -> int:
    """The default rays per iteration for a lattice of ``total`` rays: :data:`BATCH_SHARE` of them, clamped
    to [:data:`BATCH_MIN`, :data:`BATCH_MAX`] and to ``total``, so a small scene is not rendered whole by
    one iteration and a paper-scale one does not take hundreds."""
    return int(min(max(int(BATCH_SHARE * total), BATCH_MIN), BATCH_MAX, max(total, 1)))


def default_strata(total: int) -> tuple[int, int, int, int]:
    """:data:`STRATUM`, its pixel sides doubled until a lattice of ``total`` rays holds at most
    :data:`MAX_STRATA` strata of it."""
    view_y, view_x, y, x = STRATUM
    while total / (view_y * view_x * y * x) > MAX_STRATA:
        y, x = 2 * y, 2 * x
    return view_y, view_x, y, x


def resolve(options: SynthesisOptions, display: DisplayModel, total: int) -> SynthesisOptions:
    """``options`` with the choices left to the run made: the sampler (``stratified`` where ``display``
    weights its samples, else ``metropolis``), the batch (:func:`default_batch` of ``total`` rays) and the
    strata (:func:`default_strata`)."""
    sampler = options.sampler or ("stratified" if options.method == "adaptive" and display.solver.weighted
                                  else "metropolis")
    batch = options.samples_per_iteration or default_batch(total)
    return replace(options, sampler=sampler, samples_per_iteration=batch,
                   strata=options.strata or default_strata(total))


def make_sampler(options: SynthesisOptions, scene: Scene, display: DisplayModel, budget: int | None = None) -> Sampler:
    """The sampler of ``options.method`` and ``options.sampler`` (uniform for ``full``, which takes every ray
    anyway; the options made definite by :func:`resolve` first). Chains number ``samples_per_iteration /
    chain_length``, at most one per ray of the lattice or of the ``budget``."""
    options = resolve(options, display, scene.lattice.size)
    if options.method == "adaptive" and options.sampler == "stratified":
        if not display.solver.weighted:
            raise InputError(f"sampler stratified weights the samples in the solve, which the {display.name} "
                             "display does not do; use dual-layer or multilayer, or sampler metropolis",
                             field=("sampler", "sampler"))
        return StratifiedSampler(scene.lattice, options.samples_per_iteration, scene.cache.contains,
                                 (1, *options.strata), options.uniform_share, seed=options.seed,
                                 settle=SETTLE_SHARE if options.ray_budget is None else None)
    if options.method == "adaptive":
        cap = scene.lattice.size if budget is None else min(budget, scene.lattice.size)
        chains = max(1, min(options.samples_per_iteration // options.chain_length, cap))
        record = display.solver.records_rejected if options.record_rejected is None else options.record_rejected
        return MetropolisSampler(scene.lattice, chains, options.chain_length, options.epsilon, options.sigma,
                                 options.restart_below, options.temper, record,
                                 seed=options.seed)
    return UniformSampler(scene.lattice, options.samples_per_iteration, scene.cache.contains,
                          seed=options.seed)


def synthesize(scene: Scene, display: DisplayModel, options: SynthesisOptions,
               progress: bool = False) -> SynthesisResult:
    """Run Algorithm 2 (``adaptive``/``uniform``), Algorithm 1 (``full``) or a display's closed-form start
    (``greedy``) until a stopping rule fires (:class:`~hwdisplay.synthesis_loop.SynthesisLoop`).

    Parameters
    ----------
    scene
        The target (its render counters start from its current state).
    display
        The display model; its parameters are improved in place.
    options
        The loop's knobs and stopping rules.
    progress
        Draw a progress bar on standard error.

    Returns
    -------
    SynthesisResult
    """
    from hwdisplay.synthesis_loop import LOOPS  # the loop's module builds on this one's options and record

    options.check()
    return LOOPS[options.method](scene, display, options, progress).run()
