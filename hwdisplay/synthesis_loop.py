"""The synthesis loop that stills, animation frames and HDR frames all run on (:func:`hwdisplay.synthesis.synthesize`).

:class:`SynthesisLoop` owns the loop; each method is a subclass that writes how rays are sampled and solved on:
:class:`SampledLoop` (Algorithm 2: ``adaptive`` and ``uniform``; ``adaptive`` on the stratified sampler adds
coverage rays after each batch, :meth:`SampledLoop._cover`), :class:`FullLoop` (Algorithm 1: ``full``,
every ray) and :class:`GreedyLoop` (``greedy``: a display's closed-form start, e.g. the HDR display's LED levels
of Seetzen et al. 2004, measured and not solved). The stopping rules are :mod:`hwdisplay.stops`'.
"""

from __future__ import annotations

import time
from typing import Protocol, runtime_checkable

import numpy as np

from hwdisplay import stops
from hwdisplay.displays.base import DisplayModel
from hwdisplay.errors import InputError
from hwdisplay.memory import check_allocation
from hwdisplay.metrics import chunked_psnr, psnr_from_mse, psnr_standard_error
from hwdisplay.priors import HeldOutChoice, default_smoothness, held_out_strength
from hwdisplay.progress import Progress
from hwdisplay.rays import RayStore
from hwdisplay.sampling import UniformSampler
from hwdisplay.scenes.base import Scene
from hwdisplay.solvers.relaxation import FULL_RELAXATION
from hwdisplay.stops import HISTORY
from hwdisplay.synthesis import Iteration, SynthesisOptions, SynthesisResult, make_sampler, resolve, validation_size

#: The most coverage rays (:meth:`SampledLoop._cover`) an iteration adds, as a share of its batch: while the sample
#: set is sparse nearly every layer pixel is under-covered, and uncapped they took a 5 x 5-view Cornell box's whole
#: 15 % budget in the first iteration (4-layer stack: 29.71 dB against 32.56 without; capped at 0.5: 32.47).
COVERAGE_SHARE = 0.5


@runtime_checkable
class GreedyStart(Protocol):
    """A display whose parameters start from a closed-form heuristic on the target, which method ``greedy``
    keeps unsolved (the HDR display's LED levels: Seetzen et al. 2004); ``greedy`` names its mode."""

    greedy: str


class SynthesisLoop:
    """The loop every synthesis runs on: stills, every frame of an animation and of an HDR sequence.

    It owns what every method shares: the held-out validation rays, the target's scale, the display's
    pre-pass, the sample set, the measures of every iteration, the stopping rules (:mod:`hwdisplay.stops`)
    and the record (:class:`SynthesisResult`). A method writes :meth:`_sample` (Algorithm 2, line 4: new
    rays rendered into the set) and :meth:`_solve` (lines 6 and 8: the design of the set and the solver's
    update on it), as LenslessPiCam's ``ReconstructionAlgorithm`` subclasses write ``_update``.
    """

    def __init__(self, scene: Scene, display: DisplayModel, options: SynthesisOptions,
                 progress: bool = False) -> None:
        options.check()
        if display.lattice != scene.lattice:
            raise InputError("the display model was made for another lattice than the scene's")
        self.start = time.perf_counter()
        self.scene, self.display, self.lattice, self.total = scene, display, scene.lattice, scene.lattice.size
        self.options = resolve(options, display, self.total)
        self.progress = progress
        self.budget = self.total if options.ray_budget is None else int(np.floor(options.ray_budget * self.total))
        self.solver = display.default_solver()  # the design of the sample set, the solve and its objective
        self.objective: list[float] = []  # full's objective of Eq. 5 after each solve
        self.errors: list[np.ndarray] = []  # per-ray validation errors, one array per iteration
        self.shares: list[float] = []  # the share of the lattice rendered after each iteration
        self.sample_s = self.optimize_s = 0.0

    def _begin(self) -> None:
        """Validation rays, the target's scale and the display's pre-pass, before the first iteration."""
        scene, display, options = self.scene, self.display, self.options
        self.validation = UniformSampler(self.lattice, 1, scene.cache.contains, seed=options.seed + 1).draw(
            validation_size(options, self.total))
        validation_raw = scene.render(self.validation)
        peak = scene.peak()
        if peak is None:
            peak = float(np.quantile(validation_raw, 0.999)) if validation_raw.size else 1.0
        self.scale = display.target_scale(peak)
        self.validation_target = validation_raw * self.scale
        tick = time.perf_counter()
        prepass_rays = self.solver.prepass(self.lattice.chunks(), self._reference)
        # a display that read the whole target in its pre-pass is measured on all of it: exact, at no rendering
        # cost, and free of the bias of validation rays that a solve on whole groups of rays takes in
        self.exact = prepass_rays >= self.total
        self._check_budget()
        self.sampler = make_sampler(options, scene, display, self.budget)
        self.samples = RayStore(self.lattice.channels)
        self.result = SynthesisResult(display, scene, options, self.scale, self.samples.keys, self.validation,
                                      prepass_rays=prepass_rays, prepass_s=time.perf_counter() - tick)

    def _check_budget(self) -> None:
        """Refuse a ray budget the method cannot work within (before the sampler is made)."""

    def _reference(self, index: np.ndarray) -> np.ndarray:
        """The target's radiance of rays, scaled into the display's range (not counted as rendering)."""
        return self.scene.reference(index) * self.scale

    def _sample(self, k: int) -> tuple[float, int, bool]:
        """Add iteration ``k``'s rays to the sample set; their chains' acceptance and restarts, and whether the
        budget affords no further proposal."""
        raise NotImplementedError

    def _solve(self, k: int) -> None:
        """Iteration ``k``'s design of the sample set and the solver's update on it."""
        raise NotImplementedError

    def run(self) -> SynthesisResult:
        """Iterate until a stopping rule fires (:mod:`hwdisplay.stops`); the record of the run."""
        self._begin()
        bar = Progress(self.options.max_iterations, f"{self.display.name}/{self.options.method}",
                       enabled=self.progress)
        try:
            for k in range(1, self.options.max_iterations + 1):
                tick, render_before = time.perf_counter(), self.scene.render_s
                acceptance, restarts, exhausted = self._sample(k)
                self.samples.flush()
                self.sample_s += time.perf_counter() - tick - (self.scene.render_s - render_before)
                tick = time.perf_counter()
                if self.samples.keys.size:
                    self._solve(k)
                self.optimize_s += time.perf_counter() - tick
                reason = self._measure(k, acceptance, restarts, exhausted, bar)
                if reason:
                    self.result.stop_reason = reason
                    break
            else:
                self.result.stop_reason = "max-iterations"
        finally:
            bar.close()
        return self._finish()

    def _measure(self, k: int, acceptance: float, restarts: int, exhausted: bool, bar: Progress) -> str:
        """Record iteration ``k`` in the history; the stopping rule that fires after it, or ``""``."""
        scene, options = self.scene, self.options
        estimate, estimate_se = self._estimate_psnr()
        true_psnr = estimate if self.exact else self._full_psnr() if options.evaluate == "every" else None
        self.result.history.append(Iteration(k, scene.rays_rendered, self.samples.keys.size, estimate, true_psnr,
                                             time.perf_counter() - self.start, acceptance, restarts, estimate_se,
                                             self.objective[-1] if self.objective else float("nan")))
        bar.update(k, f"rays {100 * scene.rays_rendered / self.total:5.2f}%  PSNR~ {estimate:6.2f} dB")
        reason = "ray-budget" if exhausted else stops.stop_reason(
            options, estimate, scene.rays_rendered, self.samples.keys.size, self.budget, self.total,
            time.perf_counter() - self.start)
        self.shares.append(scene.rays_rendered / self.total)
        reason = reason or stops.converged(options, self.objective, self.errors, self.shares[-len(self.errors):])
        del self.errors[:-HISTORY], self.shares[:-HISTORY]
        return reason

    def _full_psnr(self) -> float:
        """The PSNR against the whole target (chunked; not counted as rendering)."""
        display = self.display
        return chunked_psnr(self.lattice.chunks(), display.forward, self._reference, display.psnr_peak,
                            display.squared_error)

    def _estimate_psnr(self) -> tuple[float, float]:
        """The PSNR on the validation rays and its standard error (exact, on the whole target, for a display
        measured exactly)."""
        display = self.display
        if self.exact:
            error = self.solver.total_error(self.samples.keys, self.samples.values)
            if error is None:
                return self._full_psnr(), 0.0
            return psnr_from_mse(error / (self.total * self.lattice.channels), display.psnr_peak), 0.0
        if not self.validation.size:
            return float("nan"), float("nan")
        error = display.squared_error(display.forward(self.validation), self.validation_target)
        self.errors.append(error.reshape(error.shape[0], -1).mean(axis=1))
        return psnr_from_mse(float(np.mean(error)), display.psnr_peak), psnr_standard_error(error)

    def _finish(self) -> SynthesisResult:
        """The record completed: the sample set, the timings and the measures against the whole target."""
        result, options, exact = self.result, self.options, self.exact
        result.sample_index = self.samples.keys
        result.sample_s, result.optimize_s, result.render_s = self.sample_s, self.optimize_s, self.scene.render_s
        if (options.evaluate == "every" or exact) and result.history:
            result.psnr_db = result.history[-1].psnr_db
        elif options.evaluate == "final":
            result.psnr_db = self._full_psnr()
        if options.evaluate != "none" or exact:  # display-specific measures
            result.evaluation = self.display.evaluation(self._reference)
        result.wall_s = time.perf_counter() - self.start
        return result


class SampledLoop(SynthesisLoop):
    """Algorithm 2: ``adaptive`` (the sampler follows the residual) and ``uniform`` (the ablation)."""

    def _check_budget(self) -> None:
        validation = validation_size(self.options, self.total)
        if not self.exact and validation >= self.budget:  # as asked for, however many rays a choice made before
            # the run (hwdisplay.selection) left to draw them from
            raise InputError(f"the ray budget ({self.budget} of {self.total} rays) leaves nothing to solve on beyond "
                             f"the {validation} validation rays: raise ray_budget or lower validation_rays",
                             field=("ray_budget", "validation_rays"))

    def _residual(self, index: np.ndarray) -> np.ndarray:
        """What the adaptive sampler follows at the current ξ: ρ of rays (Eq. 4), or for the stratified sampler
        the display's ``allocation_penalty`` where it has one (the multilayer stack's linear-radiance error)."""
        follow = self.display.penalty
        if self.options.sampler == "stratified":
            follow = getattr(self.display, "allocation_penalty", follow)
        return follow(self.scene.render(index) * self.scale, self.display.forward(index))

    def _sample(self, k: int) -> tuple[float, int, bool]:
        """Line 4: the sampler's batch (and, first, the rays the display knows matter), validation rays left
        out unless the display solves whole groups of rays; then, for ``adaptive`` on the stratified sampler,
        the coverage rays (:meth:`_cover`)."""
        scene, display = self.scene, self.display
        if k == 1:  # the early rays a choice rendered and solved on (Sampler.observe)
            self.coverage_rng = np.random.default_rng(self.options.seed + 4)
            early = display.initial_samples()
            self.sampler.observe(early[scene.cache.contains(early) & ~np.isin(early, self.validation)])
        batch = self.sampler.sample(self._residual, self.budget - scene.rays_rendered)
        proposed = batch.index
        if k == 1:
            known = display.initial_samples()
            fresh = ~scene.cache.contains(known)  # rays rendered before (a choice's) cost nothing more
            proposed = np.concatenate([known[~fresh], known[fresh][:max(self.budget - scene.rays_rendered
                                                                        - proposed.size, 0)], proposed])
        self._render_into_set(proposed)
        if self.options.method == "adaptive" and self.options.sampler == "stratified" and self.options.coverage:
            self._cover()
        return batch.acceptance, batch.restarts, batch.proposals == 0

    def _render_into_set(self, proposed: np.ndarray) -> None:
        """Render the rays ``proposed`` into the sample set: with their companions where the display solves
        whole groups of rays, else without the validation rays."""
        groups = self.solver.companions(proposed)
        new = np.unique(proposed[~np.isin(proposed, self.validation)] if groups is None else groups)
        new = new[~self.samples.contains(new)]
        self.samples.add(new, self.scene.render(new) * self.scale)

    def _cover(self) -> None:
        """After the batch, one ray through every sparsely reached layer pixel (some ray crosses it, fewer than
        :data:`~hwdisplay.displays.layers.SPARSE_REACH` x the layer's median reach) that fewer than ``coverage``
        samples cross (:meth:`~hwdisplay.displays.base.DisplayModel.coverage_rays`; never a validation ray), within
        the ray budget left and at most :data:`COVERAGE_SHARE` of a batch (a random subset where that affords
        fewer), rendered and counted like the batch's.

        The design of Eq. 5 (Eq. 6, 8) pins a layer pixel down only through the samples that cross it: the
        margin pixels that only a few rays of the outer views reach are missed by the strata's draws and keep
        their initial values. On 9 x 9-view HCI folders at 25 % of the rays (dual-layer rank 3, seeds 0-2),
        rays with a layer pixel no sample crossed (0.3 % of them) carried 35-38 % of the excess error over
        ``full``; coverage 2 gained 0.11-0.38 dB."""
        left = min(self.budget - self.scene.rays_rendered, int(COVERAGE_SHARE * self.options.samples_per_iteration))
        if left <= 0:
            return
        self.samples.flush()
        rays = self.display.coverage_rays(self.samples.keys, self.options.coverage, self.coverage_rng,
                                          lambda index: np.isin(index, self.validation))
        if rays.size > left:
            rays = np.sort(self.coverage_rng.choice(rays, left, replace=False))
        self._render_into_set(rays)

    def _solve(self, k: int) -> None:
        """Lines 6 and 8: the design of the grown sample set, then the solver's iterations on it (the default
        ``adaptive``, on the stratified sampler, with the layers' smoothness prior where the solver takes one,
        fixed or chosen on the validation rays each round, where there are 2 or more, as the choice's standard error
        needs: :mod:`hwdisplay.priors`; ``uniform`` and Algorithm 3's chains solve as the paper does)."""
        if hasattr(self.solver, "smoothness"):
            self.solver.smoothness = default_smoothness(self.options, self.display)
        if hasattr(self.solver, "sparse_subsets"):  # SART: subsets at the sample density (sampled_subsets)
            self.solver.sparse_subsets = True
        self.solver.set_samples(self.samples.keys, self.samples.values, self.sampler.weights(self.samples.keys))
        strength = held_out_strength(self.options, self.display) if hasattr(self.solver, "smoothness") else None
        if strength is None or self.exact or self.validation.size < 2:
            self.solver.run(self.options.solver_iterations)
            return
        if not hasattr(self, "choice"):  # the default adaptive dual-layer solve: the prior or none, on held-out rays
            self.choice = HeldOutChoice(strength)
        self.choice.round(self.solver, self.options.solver_iterations, self.validation, self.validation_target,
                          self._last_round(k) or self._end_unannounced())

    def _end_unannounced(self) -> bool:
        """Whether a rule known only after a round's solve may end the run: ``converged`` (no ray, sample or time
        budget and no target), a target or a time budget (:mod:`hwdisplay.stops`). Then any round may return its
        layers, and :class:`HeldOutChoice` solves each as the last (its further blocks while the held-out error
        falls): on ``builtin:slice2d``, which stops on convergence, 28.70 dB at 12 % of the rays against 28.12 at
        10 % with the further blocks at the budget's last round only, never reached there (no prior: 28.48 at
        17 %, in about 0.4x the time)."""
        options = self.options
        return options.time_budget is not None or options.target_psnr is not None or (
            options.ray_budget is None and options.sample_budget is None)

    def _last_round(self, k: int) -> bool:
        """Whether iteration ``k`` is the run's last by a rule known before its solve: the ray or sample budget
        spent, or ``max_iterations`` (:func:`hwdisplay.stops.stop_reason`; a target, time budget or convergence
        may stop it sooner)."""
        budget_spent = stops.stop_reason(self.options, -np.inf, self.scene.rays_rendered, self.samples.keys.size,
                                         self.budget, self.total, -np.inf)  # no estimate, no time: budgets only
        return k == self.options.max_iterations or budget_spent != ""


class FullLoop(SynthesisLoop):
    """Algorithm 1: every ray rendered first, then solved on until the objective of Eq. 5 stops falling
    (:data:`~hwdisplay.stops.FULL_SOLVER_ITERATIONS` updates per iteration; a solver with a ``relaxation``,
    the dual-layer's, over-relaxed by :data:`~hwdisplay.solvers.relaxation.FULL_RELAXATION`)."""

    def _begin(self) -> None:
        lattice = self.lattice  # the render cache and the sample set hold every ray
        check_allocation(f"method {self.options.method} on a lattice of {self.total} rays x {lattice.channels} "
                         "channels", 2 * RayStore.merge_bytes(self.total, lattice.channels), field="method")
        self.whole: np.ndarray | None = None
        super()._begin()

    def _sample(self, k: int) -> tuple[float, int, bool]:
        """Every ray, at the first iteration."""
        if k == 1:
            for index in self.lattice.chunks():
                self.samples.add(index, self.scene.render(index) * self.scale)
            self.samples.flush()
            self.whole = self.samples.values  # keyed by every flat index, in order
        return 1.0, 0, False

    def _reference(self, index: np.ndarray) -> np.ndarray:
        """The sample set's radiance once it holds every ray: the measures against the whole target (the final
        PSNR, the display's evaluation) read no ray again."""
        return super()._reference(index) if self.whole is None else self.whole[index]

    def _solve(self, k: int) -> None:
        """The design once (the set is the same after the first iteration), the solver's iterations, and the
        objective (:func:`hwdisplay.stops.converged` stops on it)."""
        if self.solver.design is None:
            self.solver.set_samples(self.samples.keys, self.samples.values, self.sampler.weights(self.samples.keys))
            if hasattr(self.solver, "relaxation"):  # over-relaxed multiplicative updates, safeguarded
                self.solver.relaxation = FULL_RELAXATION
        self.solver.run(self.options.solver_iterations)
        self.objective.append(self.solver.objective())


class GreedyLoop(FullLoop):
    """``greedy``: the display's closed-form start on the whole target (:class:`GreedyStart`), no solve: one
    iteration that reads every ray and measures, then ``stop: closed-form``."""

    def _begin(self) -> None:
        if not isinstance(self.display, GreedyStart):
            raise InputError(f"method greedy keeps a display's closed-form start; the {self.display.name} display "
                             "has none (use adaptive, uniform or full)")
        super()._begin()

    def _solve(self, k: int) -> None:
        """Nothing to solve: the parameters are the heuristic's."""

    def _measure(self, k: int, acceptance: float, restarts: int, exhausted: bool, bar: Progress) -> str:
        return super()._measure(k, acceptance, restarts, exhausted, bar) or "closed-form"


#: The loop of each method.
LOOPS: dict[str, type[SynthesisLoop]] = {"adaptive": SampledLoop, "uniform": SampledLoop, "full": FullLoop,
                                         "greedy": GreedyLoop}
