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

A fixed strength helps one content and costs another (below), so the default ``adaptive`` solve chooses it on
held-out rays, round by round (:func:`held_out_round`): each round of Algorithm 2 (line 8) is solved twice
from the same layers, with no prior and with :data:`HELD_OUT_STRENGTH`, each for as many blocks of the round's
updates (at most :data:`HELD_OUT_BLOCKS`) as keep lowering the squared error on the loop's validation rays
(uniform, never solved on), and the prior is kept where it lowers that error beyond its standard error: early
stopping (Prechelt 1998) for the number of updates and hold-out validation of ``β ∈ {0, 1}``, on the held-out
set the loop already has. A fixed ``β > 0`` (``--smoothness``) is solved with as given.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

#: Measured β (``SynthesisOptions.smoothness``) against no prior: on the rendered Cornell box (9 × 9 views, 10 %)
#: β = 1 +0.11 dB and 2 +0.09 dB (seeds 0-2), 4 +0.06 dB (seeds 0-1); on the demo's planes4d (seed 0) β = 1
#: +0.03 dB, 2 -0.07 dB (its sharp texture smoothed); on a rendered 5 × 5-view 32² Cornell box at 25 % β = 1
#: 37.23 dB against 41.44 dB without it, and on slice2d 28.12 against 28.48 dB. So no fixed β is the default.
#: ``β`` that the default ``adaptive`` solve weighs against none on held-out rays, each round
#: (:func:`held_out_round`; ``SynthesisOptions.smoothness`` 0). Measured at 10 %, dual-layer, against plain
#: Eq. 9: rendered Cornell box 9 × 9 × 128², seeds 0-2, 41.21 dB against 41.11 (full 41.65); checkers 17 × 17 ×
#: 64², seed 0, 19.10 against 19.03 (full 19.61); β = 2 there 19.09.
HELD_OUT_STRENGTH = 1.0
#: At most this many blocks of a round's updates per candidate of :func:`held_out_round`, each kept only while it
#: lowers the held-out error. Measured with the β choice, at 10 %: 2 blocks (up to 40 updates) Cornell 41.31 dB
#: (seeds 0-2), checkers 19.13 (seed 0); 1 block (20) 41.21 and 19.10.
HELD_OUT_BLOCKS = 2


def neighbour_mean(image: np.ndarray) -> np.ndarray:
    """The mean of each pixel's 4-neighbours ``(A x)_p / D_p`` of an ``(H, W, …)`` image, in float64 (a border
    pixel's mean is over its 2 or 3 neighbours)."""
    image = np.asarray(image, dtype=np.float64)
    total = np.zeros_like(image)
    degree = np.zeros(image.shape[:2] + (1,) * (image.ndim - 2))
    for axis in (0, 1):
        ahead = [slice(None)] * image.ndim
        behind = [slice(None)] * image.ndim
        ahead[axis], behind[axis] = slice(1, None), slice(None, -1)
        total[tuple(ahead)] += image[tuple(behind)]
        total[tuple(behind)] += image[tuple(ahead)]
        degree[tuple(ahead[:2])] += 1
        degree[tuple(behind[:2])] += 1
    return total / np.maximum(degree, 1)


def touched_neighbour_mean(stored: np.ndarray, touched: np.ndarray, values: np.ndarray,
                           shape: tuple[int, int]) -> np.ndarray:
    """:func:`neighbour_mean` of a layer at its ``touched`` pixels only, in float64: the layer is ``stored``
    ``(pixels, k)`` but for the sorted flat pixels ``touched``, whose values are ``values`` ``(touched, k)``
    (a solve's current ones). Work and memory scale with the touched pixels, not the layer."""
    height, width = shape
    row, col = np.divmod(touched, width)
    total = np.zeros(values.shape, dtype=np.float64)
    degree = np.zeros(touched.size)
    for dy, dx in ((-1, 0), (1, 0), (0, -1), (0, 1)):
        inside = (row + dy >= 0) & (row + dy < height) & (col + dx >= 0) & (col + dx < width)
        neighbour = (row + dy) * width + col + dx
        at = np.minimum(np.searchsorted(touched, neighbour), max(touched.size - 1, 0))
        mine = touched[at] == neighbour
        seen = np.where(mine[:, None], values[at], stored[np.where(inside, neighbour, 0)]).astype(np.float64)
        total += np.where(inside[:, None], seen, 0.0)
        degree += inside
    return total / np.maximum(degree, 1)[:, None]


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
        smooth = touched_neighbour_mean(stored, touched, layer, d.layer_shape)
        if prior is None:
            return weight.astype(np.float64 if mu is None else mu.dtype), smooth.astype(layer.dtype)
        total = mu + weight
        joined = (mu * prior + weight * smooth) / np.where(total > 0, total, 1.0)
        return total.astype(mu.dtype), joined.astype(layer.dtype)


def default_smoothness(options, display) -> LayerSmoothness | None:
    """The prior of a sampled solve with ``options`` (resolved) on ``display``: :class:`LayerSmoothness` of
    strength ``options.smoothness`` for an ``adaptive`` run on the stratified sampler on a still frame off kernels
    gl when that strength is above 0; ``None`` otherwise (the default, and always for ``uniform``, Algorithm 3's
    chains, an animation's frames, with their own proximal prior and earlier frames' carry, and the GL path)."""
    still = getattr(display, "carry", None) is None and getattr(display, "prior", None) is None
    if options.smoothness > 0 and options.method == "adaptive" and options.sampler == "stratified" and still \
            and getattr(display, "kernels", None) != "gl":
        return LayerSmoothness(options.smoothness)
    return None


def held_out_strength(options, display) -> float | None:
    """The strength :func:`held_out_round` weighs against none for a sampled solve with ``options`` (resolved) on
    ``display``: :data:`HELD_OUT_STRENGTH` where :func:`default_smoothness` would take a prior but ``options``
    gives none (``smoothness`` 0, the default); ``None`` otherwise (a fixed β given, ``uniform``, the chains,
    animation frames, kernels gl)."""
    if options.smoothness > 0:
        return None
    chosen = default_smoothness(replace(options, smoothness=HELD_OUT_STRENGTH), display)
    return None if chosen is None else chosen.strength


def held_out_round(solver, iterations: int, validation: np.ndarray, target: np.ndarray, strength: float) -> bool:
    """One round of the sampled solve (Algorithm 2, line 8) with the smoothness and the number of updates
    chosen on held-out rays (early stopping, Prechelt 1998, as the rule for both): from the same layers, with no
    prior and with :class:`LayerSmoothness` of ``strength``, ``iterations`` updates of Eq. 9 and then up to
    :data:`HELD_OUT_BLOCKS` - 1 further blocks of as many, each kept only while it lowers the mean squared
    error on the ``validation`` rays; the prior's layers are kept only where it lowers that error by more than
    the standard error of the fall (paired, ray by ray, as :func:`~hwdisplay.stops.converged` measures a
    rise), else the plain solve's. Returns whether the prior was kept (``solver.smoothness`` is left so).

    Parameters
    ----------
    solver : MultiplicativeUpdates
        The solver, its sample set designed (``set_samples``); its display's layers are updated in place.
    iterations : int
        Updates per block.
    validation, target : ndarray
        The held-out rays (never solved on) and their scaled radiance ``(n, channels)``.
    strength : float
        ``β`` of the prior tried.
    """
    start = _touched(solver)
    solved = []
    for prior in (None, LayerSmoothness(strength)):
        _restore(solver, start)
        solver.smoothness = prior
        solved.append(_stopped_early(solver, iterations, validation, target))
    fall = solved[0][0] - solved[1][0]  # per held-out ray, paired: what the prior gained on each
    kept = bool(fall.size > 1 and fall.mean() > fall.std(ddof=1) / np.sqrt(fall.size))
    _restore(solver, solved[kept][1])
    solver.smoothness = LayerSmoothness(strength) if kept else None
    return kept


def _stopped_early(solver, iterations: int, validation: np.ndarray,
                   target: np.ndarray) -> tuple[np.ndarray, tuple[np.ndarray, np.ndarray]]:
    """Blocks of ``iterations`` updates, at most :data:`HELD_OUT_BLOCKS`, until one does not lower the mean
    held-out error; the per-ray errors and the layers before the block that did not (the display is left after
    the last block)."""
    display = solver.display
    solver.run(iterations)
    error, layers = _held_out_error(display, validation, target), _touched(solver)
    for _ in range(HELD_OUT_BLOCKS - 1):
        solver.run(iterations)
        now = _held_out_error(display, validation, target)
        if now.mean() >= error.mean():
            break
        error, layers = now, _touched(solver)
    return error, layers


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
