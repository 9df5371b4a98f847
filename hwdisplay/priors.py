"""A prior that makes the dual-layer solve on a sparse sample set better posed and vanishes as the set fills the
lattice (issue 23): the layers' graph smoothness of GNMF (Cai et al. 2011), in the multiplicative update of Eq. 9.

At 10 % of a 9 × 9-view light field each layer pixel sees about 8 sampled rays for its 2 · M unknowns (M
subframes, two layers): the sampled problem of Eq. 5 is nearly under-determined, and its solution fits the
samples better than it generalises to the rays left out. GNMF adds ``λ Tr(Fᵀ L F)`` to the objective,
``L = D - A`` the Laplacian of the layer's 4-neighbour pixel graph (adjacency ``A``, degree ``D``), which the
multiplicative update takes as ``numerator += λ A F`` and ``denominator += λ D F``. Here ``λ`` is per pixel
``μ / D_p`` (the random-walk form: the prior pulls a pixel towards the mean of its neighbours, whatever its
degree at the layer's border), and the strength ``μ = β (1 - n / N) mean(G²)`` is counted in rays, as the
animations' proximal prior (:meth:`~hwdisplay.displays.dual_layer.DualLayerDisplay.set_prior`) is: ``β`` rays
through the pixel would weigh what the prior weighs, scaled by the share ``1 - n / N`` of the lattice's ``N``
rays the ``n`` samples leave out. Every ray sampled (``full``): no prior, the update exactly Eq. 9.

A fixed strength helps one content and costs another (below), so the default ``adaptive`` solve
(``--smoothness auto``) chooses it on held-out rays, round by round (:class:`HeldOutChoice`): the first
:data:`HELD_OUT_TRIAL` of each round's updates of Eq. 9 (Algorithm 2, line 8) is solved twice from the same
layers, with no prior and with :data:`HELD_OUT_STRENGTH`, the prior kept where it lowers the squared error on the
loop's validation rays (uniform, never solved on) beyond its standard error, and the one kept solves the rest of
the round; once one candidate has won :data:`HELD_OUT_LOCK` rounds in a row it is solved alone,
and the last round goes on for as many blocks of updates (at most :data:`HELD_OUT_BLOCKS`) as keep lowering that
error (every round, where a rule known only after the solve, ``converged``, a target or a time budget, may end the
run): hold-out validation of ``β ∈ {0, 1}`` and early stopping (Prechelt 1998) for the number of updates, on
the held-out set the loop already has. ``--smoothness 0`` is off (Eq. 9 as the paper has it); a fixed ``β > 0``
is solved with as given.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from scipy import sparse

#: Measured β (``SynthesisOptions.smoothness``) against no prior: on the rendered Cornell box (9 × 9 views, 10 %)
#: β = 1 +0.11 dB and 2 +0.09 dB (seeds 0-2), 4 +0.06 dB (seeds 0-1); on the demo's planes4d (seed 0) β = 1
#: +0.03 dB, 2 -0.07 dB (its sharp texture smoothed); on a rendered 5 × 5-view 32² Cornell box at 25 % β = 1
#: 37.23 dB against 41.44 dB without it, and on slice2d 28.12 against 28.48 dB. So no fixed β is the default.
#: ``SynthesisOptions.smoothness`` (``--smoothness``) that chooses the prior on the validation rays, the default:
#: :class:`HeldOutChoice`.
SMOOTHNESS_AUTO = "auto"
#: ``β`` that the default ``adaptive`` solve weighs against none on held-out rays (:class:`HeldOutChoice`).
#: Measured at 10 %, dual-layer, against plain Eq. 9 (41.11 dB; full 41.65), each round both solved for 20
#: updates: rendered Cornell box 9 × 9 × 128², seeds 0-2, 41.21 dB; checkers 17 × 17 × 64², seed 0, 19.10
#: against 19.03 (full 19.61); β = 2 there 19.09.
HELD_OUT_STRENGTH = 1.0
#: At most this many blocks of updates in the last round of :class:`HeldOutChoice`, each kept only while it
#: lowers the held-out error. Measured at 10 %, seeds 0-2 (Cornell, checkers as above), each candidate a whole
#: block: 4 blocks 41.28 and 19.13 dB; 2 blocks 41.25 and 19.11. Earlier (commit 5014101) every round's two
#: candidates took up to 2 blocks each: 41.33 and 19.13 dB at 3.5x the time of plain Eq. 9 on the demo, where this
#: rule (with :data:`HELD_OUT_TRIAL`) takes about 1.4x (seed 0, 6 runs each at commit 96f4dde, median wall time).
HELD_OUT_BLOCKS = 4
#: Rounds in a row that one candidate of :class:`HeldOutChoice` must be kept to be solved alone from then on
#: (0: never). Measured on the Cornell box (2 blocks at the last round): 3, 41.25 dB; 0, 41.28 dB at about 1.2x
#: the solve time. 2 would lock its seed 0 on no prior after its first two rounds, the prior kept in its last three.
HELD_OUT_LOCK = 3
#: The share of a round's updates that both candidates of :class:`HeldOutChoice` are solved for and compared
#: after; the one kept solves the rest. Measured at 10 %, seeds 0-2 (4 blocks at the last round, lock 3): 0.5,
#: Cornell 41.28 dB, checkers 19.12; 1 (each candidate a whole block), 41.28 and 19.13 at about 1.5x plain Eq. 9's
#: time on the demo (commit 7eb5006), where 0.5 takes about 1.4x.
HELD_OUT_TRIAL = 0.5


def neighbour_operator(touched: np.ndarray, shape: tuple[int, int]) -> tuple[sparse.csr_matrix, sparse.csr_matrix,
                                                                             np.ndarray]:
    """The random-walk adjacency ``D⁻¹ A`` of a layer's 4-neighbour graph at its sorted flat pixels ``touched``,
    split by where a neighbour's value is read: ``(inner, outer, beyond)``, the mean of the neighbours of the
    touched pixels ``inner @ values + outer @ stored[beyond]`` (``values`` the touched pixels', ``stored`` the
    layer's, ``beyond`` the untouched pixels next to a touched one). It depends on the design alone, so a solve
    builds it once (:class:`LayerSmoothness`) and each update costs two sparse products of at most 4 entries a
    row."""
    from scipy import sparse  # here, not at the top: the command line's parser imports this module's options

    height, width = shape
    row, col = np.divmod(touched, width)
    rows, neighbours = [], []
    for dy, dx in ((-1, 0), (1, 0), (0, -1), (0, 1)):
        inside = (row + dy >= 0) & (row + dy < height) & (col + dx >= 0) & (col + dx < width)
        rows.append(np.flatnonzero(inside))
        neighbours.append(((row + dy) * width + col + dx)[inside])
    rows, neighbours = np.concatenate(rows), np.concatenate(neighbours)
    weight = 1.0 / np.maximum(np.bincount(rows, minlength=touched.size), 1)[rows]
    at = np.minimum(np.searchsorted(touched, neighbours), max(touched.size - 1, 0))
    mine = touched[at] == neighbours if touched.size else np.zeros(0, dtype=bool)
    beyond, column = np.unique(neighbours[~mine], return_inverse=True)
    inner = sparse.csr_matrix((weight[mine], (rows[mine], at[mine])), shape=(touched.size, touched.size))
    outer = sparse.csr_matrix((weight[~mine], (rows[~mine], column)), shape=(touched.size, beyond.size))
    return inner, outer, beyond


def touched_neighbour_mean(stored: np.ndarray, touched: np.ndarray, values: np.ndarray, shape: tuple[int, int],
                           operator: tuple[sparse.csr_matrix, sparse.csr_matrix, np.ndarray] | None = None
                           ) -> np.ndarray:
    """The mean of each touched pixel's 4-neighbours ``(A x)_p / D_p`` (a border pixel's over its 2 or 3) of a
    layer at its ``touched`` pixels only, in float64: the layer is ``stored``
    ``(pixels, k)`` but for the sorted flat pixels ``touched``, whose values are ``values`` ``(touched, k)``
    (a solve's current ones). Work and memory scale with the touched pixels, not the layer; ``operator`` is
    :func:`neighbour_operator` of ``touched`` (built here if not given)."""
    inner, outer, beyond = neighbour_operator(touched, shape) if operator is None else operator
    mean = inner @ values.astype(np.float64, copy=False)
    if beyond.size:
        mean += outer @ stored[beyond].astype(np.float64, copy=False)
    return np.asarray(mean, dtype=np.float64)


def sample_deficit(rays: int, total: int) -> float:
    """``1 - n / N``: the share of the lattice's ``total`` rays that a sample set of ``rays`` leaves out."""
    return max(0.0, 1.0 - rays / max(total, 1))


@dataclass
class LayerSmoothness:
    """GNMF's graph smoothness on the layers of a dual-layer solve, joined to its proximal prior (if any).

    Attributes
    ----------
    strength : float
        ``β``, in rays through a layer pixel (``SynthesisOptions.smoothness``).
    """

    strength: float
    #: :func:`neighbour_operator` of the front and back layers' touched pixels, with the arrays it was built for
    _operators: dict = field(default_factory=dict, init=False, repr=False, compare=False)

    def operator(self, touched: np.ndarray, shape: tuple[int, int], front_layer: bool):
        """:func:`neighbour_operator` of ``touched``, built once per design (a new design's arrays rebuild it)."""
        cached = self._operators.get(front_layer)
        if cached is None or cached[0] is not touched or cached[1] != shape:
            cached = self._operators[front_layer] = (touched, shape, neighbour_operator(touched, shape))
        return cached[2]

    def join(self, solver, layer: np.ndarray, other: np.ndarray, front_layer: bool, scale: np.ndarray,
             mu: np.ndarray | None, prior: np.ndarray | None) -> tuple[np.ndarray | None, np.ndarray | None]:
        """The weight and target of the update's prior terms (``numerator += μ · prior``, ``denominator += μ ·
        F``) with the smoothness joined: ``μ + μ_s`` and ``(μ · prior + μ_s · mean of neighbours) / (μ + μ_s)``.

        Parameters
        ----------
        solver : MultiplicativeUpdates
            The solver, with its display and design (the touched pixels, the sample set's size).
        layer, other : ndarray ``(touched, M · C)``
            The touched pixels of the layer updated and of the other layer.
        front_layer : bool
            Whether ``layer`` is the front layer.
        scale : ndarray ``(M · C,)``
            A ray's weight in the data term relative to a still frame's (the workspace's ``prior_scale``).
        mu, prior
            The proximal prior's weight ``(M · C,)`` and touched pixel values, or ``None`` (no prior).

        Returns
        -------
        tuple
            ``(mu, prior)`` as given where every ray is sampled, else with the smoothness joined (``prior`` in
            the layer's dtype, ``mu`` in ``mu``'s or float64).
        """
        d, design = solver.display, solver.design
        deficit = sample_deficit(design.rays, d.lattice.size)
        if deficit == 0.0 or self.strength == 0.0:
            return mu, prior
        weight = self.strength * deficit * np.mean(np.square(other, dtype=np.float64), axis=0) * scale
        touched = design.front if front_layer else design.back
        stored = (d.front if front_layer else d.back).reshape(-1, layer.shape[1])
        smooth = touched_neighbour_mean(stored, touched, layer, d.layer_shape,
                                        self.operator(touched, d.layer_shape, front_layer))
        if prior is None:
            return weight.astype(np.float64 if mu is None else mu.dtype), smooth.astype(layer.dtype)
        total = mu + weight
        joined = (mu * prior + weight * smooth) / np.where(total > 0, total, 1.0)
        return total.astype(mu.dtype), joined.astype(layer.dtype)


def default_smoothness(options, display) -> LayerSmoothness | None:
    """The prior of a sampled solve with ``options`` (resolved) on ``display``: :class:`LayerSmoothness` of
    strength ``options.smoothness`` for an ``adaptive`` run on the stratified sampler on a still frame off kernels
    gl when that strength is a number above 0; ``None`` otherwise (0, ``auto``, which :class:`HeldOutChoice`
    solves, and always for ``uniform``, Algorithm 3's chains, an animation's frames after the first, with their
    own proximal prior and earlier frames' carry, and the GL path). An animation's first frame has neither, so it
    is solved as a still: with ``options`` as given where the sampler is stratified
    (:func:`hwdisplay.animation.animate`'s default is the chains; ``hwdisplay animate`` passes 0)."""
    still = getattr(display, "carry", None) is None and getattr(display, "prior", None) is None
    fixed = options.smoothness != SMOOTHNESS_AUTO and options.smoothness > 0
    if fixed and options.method == "adaptive" and options.sampler == "stratified" and still \
            and getattr(display, "kernels", None) != "gl":
        return LayerSmoothness(float(options.smoothness))
    return None


def held_out_strength(options, display) -> float | None:
    """The strength :class:`HeldOutChoice` weighs against none for a sampled solve with ``options`` (resolved) on
    ``display``: :data:`HELD_OUT_STRENGTH` where :func:`default_smoothness` would take a prior and ``options``
    lets it be chosen (``smoothness`` :data:`SMOOTHNESS_AUTO`, the default); ``None`` otherwise (``smoothness`` 0,
    off, or a fixed β given, ``uniform``, the chains, animation frames after the first, kernels gl)."""
    if options.smoothness != SMOOTHNESS_AUTO:
        return None
    chosen = default_smoothness(replace(options, smoothness=HELD_OUT_STRENGTH), display)
    return None if chosen is None else chosen.strength


@dataclass
class HeldOutChoice:
    """The default ``adaptive`` dual-layer solve's choice of the prior on held-out rays, round by round, for one
    run (early stopping, Prechelt 1998, as the rule for the prior and for the number of updates).

    Each round of Algorithm 2 (line 8) is solved from the same layers with no prior and with
    :class:`LayerSmoothness` of ``strength``, :data:`HELD_OUT_TRIAL` of its block of updates each, and the prior's
    layers are kept only where they lower the mean squared error on the validation rays by more than the
    standard error of the fall (paired, ray by ray, as :func:`~hwdisplay.stops.converged` measures a rise), else
    the plain solve's; the one kept solves the rest of the block. Once the same candidate has been kept
    :data:`HELD_OUT_LOCK` rounds in a row, it is solved alone. The last round (the ray budget spent: the layers
    the run returns) goes on in blocks while that error falls, at most :data:`HELD_OUT_BLOCKS` in all; so does
    every round of a run that stops on a rule known only after the solve (``last`` passed for each by the loop:
    ``builtin:slice2d``, stopped on convergence, 28.12 dB with none of its rounds so solved, 28.70 with all). So a
    round costs 1.5 blocks, 1 once locked, and one solved as the last up to :data:`HELD_OUT_BLOCKS` - 1 more, where
    plain Eq. 9 costs 1. Measured against ``--smoothness 0`` (seed 0, commit 96f4dde, wall time): the demo's
    budgeted adaptive-stratified run 27.85 against 27.83 dB at about 1.4x; with no budget, every round solved as
    the last, ``builtin:slice2d`` 28.70 against 28.48 dB at about 2.5x, and ``builtin:planes`` of 9 × 9 views of
    48 × 32 px 27.77 against 27.25 dB at about 4.5x. The validation rays the choice is made on also give the
    run's estimate; its gap to the true PSNR did not grow there (demo -0.58 against -0.55 dB, slice2d -1.37
    against -1.44).

    Attributes
    ----------
    strength : float
        ``β`` of the prior tried.
    kept : list of bool
        Whether each round so far kept the prior.
    """

    strength: float
    kept: list = field(default_factory=list)

    def locked(self) -> bool | None:
        """The candidate kept the last :data:`HELD_OUT_LOCK` rounds (``True``: the prior), else ``None``."""
        last = self.kept[-HELD_OUT_LOCK:] if HELD_OUT_LOCK else []
        return last[0] if len(last) == HELD_OUT_LOCK and len(set(last)) == 1 else None

    def round(self, solver, iterations: int, validation: np.ndarray, target: np.ndarray, last: bool) -> bool:
        """One round on ``solver`` (its sample set designed; the display's layers updated in place) of
        ``iterations`` updates a block, measured on the ``validation`` rays and their scaled radiance ``target``;
        ``last``: the run's last round. Returns whether the prior was kept (``solver.smoothness`` is left so)."""
        candidates = (None, LayerSmoothness(self.strength))
        kept, trial = self.locked(), 0
        if kept is None:
            trial = min(max(1, round(HELD_OUT_TRIAL * iterations)), iterations)
            kept = _compared(solver, trial, validation, target, candidates)
        solver.smoothness = candidates[kept]
        if iterations > trial:
            solver.run(iterations - trial)
        if last:
            _stopped_early(solver, iterations, validation, target, _held_out_error(solver.display, validation, target))
        self.kept.append(kept)
        return kept


def _compared(solver, iterations: int, validation: np.ndarray, target: np.ndarray, candidates: tuple) -> bool:
    """Both ``candidates`` (no prior, the prior) solved for ``iterations`` updates from the same layers, the one
    kept (:class:`HeldOutChoice`) left in the display; whether it is the prior."""
    start = _touched(solver)
    solved = []
    for prior in candidates:
        _restore(solver, start)
        solver.smoothness = prior
        solver.run(iterations)
        solved.append((_held_out_error(solver.display, validation, target), _touched(solver)))
    fall = solved[0][0] - solved[1][0]  # per held-out ray, paired: what the prior gained on each
    kept = bool(fall.size > 1 and fall.mean() > fall.std(ddof=1) / np.sqrt(fall.size))
    _restore(solver, solved[kept][1])
    return kept


def _stopped_early(solver, iterations: int, validation: np.ndarray, target: np.ndarray, error: np.ndarray) -> None:
    """Up to :data:`HELD_OUT_BLOCKS` - 1 further blocks of ``iterations`` updates after one that left the
    per-ray held-out ``error``, until one does not lower its mean; the layers are left before that one."""
    for _ in range(HELD_OUT_BLOCKS - 1):
        layers = _touched(solver)
        solver.run(iterations)
        now = _held_out_error(solver.display, validation, target)
        if now.mean() >= error.mean():
            _restore(solver, layers)
            return
        error = now


def _touched(solver) -> tuple[np.ndarray, np.ndarray]:
    """Copies of the layer pixels the solver's sample set touches (the only ones a solve changes)."""
    d, design = solver.display, solver.design
    return d.front[design.front], d.back[design.back]


def _restore(solver, layers: tuple[np.ndarray, np.ndarray]) -> None:
    """The touched layer pixels set back to ``layers`` (:func:`_touched`)."""
    d, design = solver.display, solver.design
    d.front[design.front], d.back[design.back] = layers


def _held_out_error(display, validation: np.ndarray, target: np.ndarray) -> np.ndarray:
    """The squared error of ``display`` on each held-out ray (its mean over the channels)."""
    error = display.squared_error(display.forward(validation), target)
    return error.reshape(error.shape[0], -1).mean(axis=1).astype(np.float64)
