"""The disparity range of a light field's content, and where it came from.

A range is ``(nearest, farthest)`` disparity in target pixels per view step, the unit of ``--layer-depths``
(a ray at view offset ν through pixel ``x`` meets content at disparity ``d`` where the central view sees
``x + d ν``). Its provenance is one of :data:`SOURCES`: the scene knows it (built-in scenes), the files say
it (an HCI folder's ``[meta]`` ``disp_min``/``disp_max``), it was estimated from the views, the user gave
it (``--layer-depths``), or none of these held and :data:`DEFAULT_RANGE` was taken.

The estimate is a multi-baseline plane sweep over epipolar-plane images (EPIs; Okutomi & Kanade's
multi-baseline stereo on the lines of the central view row and column): for each candidate disparity
``d`` every view's line is sampled where the central view's pixel would move, ``x - d ν``, and the
photo-consistency cost is the variance across views. Occlusion is handled as in occlusion-aware EPI
methods: the cost is the smaller of the variances over the views left (``ν <= 0``) and right (``ν >= 0``)
of the centre, since an occluder hides a point on one side only. Costs are summed over a window of
:data:`WINDOW` pixels along the line and the minimum refined to sub-sample precision by a parabola.
A pixel counts where its cost curve is distinct (``1 - min / mean >=`` :data:`DISTINCT`) and its line is
textured (the mean cost above the 8-bit quantisation noise, :data:`NOISE_FLOOR`); textureless and
ambiguous pixels are left out. The range is the :data:`PERCENTILE`-th and ``100 - PERCENTILE``-th
percentile of the counted pixels' disparities; its confidence the share of pixels counted. Below
:data:`MIN_CONFIDENCE` (or with fewer than :data:`MIN_PIXELS` pixels) the estimate is unreliable and the
default range is taken with a warning; content with no texture at all (no parallax to see, and so no
placement better than another) takes it silently.

Its cost is the rays of the EPI lines, rendered through :meth:`Scene.render` and so counted (and reused by
the solve), as few as give a stable range: a first stage of lines takes :data:`FIRST_SHARE` of the lattice, and
each further stage twice the lines (the new ones between the old) until either half of the lines (alternate
lines) gives both ends within :data:`STABILITY` of the span of the whole's, or :data:`ESTIMATE_SHARE` is spent;
at least one line each way. Measured on ``benchmarks.placement``'s scenes: all four (the ±0.3, ±0.8 and ±1.6
folders and the Mitsuba cards) stop at the first stage (1.3-1.4 % of the rays). At a :data:`STABILITY` of 0.05 the
±0.3 folder, whose near plane the first lines cross seldom (halves 0.31 and 0.27 px), went on to the last stage
(4.7 % of the rays, its near end 0.310 instead of 0.277): the placement chosen from 0.277 costs nothing since the
placement's ties go to the wider pair (dual-layer rank 3, seed 0, coverage rays: at 25 % of the rays 29.08 against
29.07 dB, ``full`` 29.49 against 29.49), and the 3.3 % of the rays saved go to the solve.
"""

from __future__ import annotations

import time
import warnings
from dataclasses import dataclass, field

import numpy as np
from scipy.ndimage import uniform_filter1d

from hwdisplay.errors import FieldWarning
from hwdisplay.rays import RayLattice
from hwdisplay.scenes.base import Scene

#: Provenances of a depth range, as ``result.json``'s ``depth_range_source`` records them.
SOURCES = ("scene", "file", "estimated", "default", "option")
#: The range taken where nothing better is known, ±0.5 px per view step (the displays' former default).
DEFAULT_RANGE = (0.5, -0.5)
#: The largest disparity magnitude searched, px per view step (beyond it a layered display shows little).
MAX_DISPARITY = 4.0
#: The most rays of the lattice the estimate renders, as a share.
ESTIMATE_SHARE = 0.05
#: The share its first stage renders; each further stage twice the lines, while the range is not stable.
FIRST_SHARE = 0.0125
#: Stable: each end of the range from either half of the lines within this share of the whole's span, and that
#: span taken as at least STABLE_SPAN px per view step (the placements' finest step is an eighth of the span). Above
#: 0.057 the ±0.3 folder stops at the first stage (module docstring); at 0.1 the README's Mitsuba cards (7 × 7 views
#: of 48 × 32 px) stopped a stage early with their far end 17 % off.
STABILITY = 0.075
STABLE_SPAN = 0.25
#: Window along an EPI line over which costs are summed, pixels.
WINDOW = 7
#: A pixel's cost curve counts where ``1 - min / mean`` is at least this.
DISTINCT = 0.6
#: Cost (variance of the square root of grey) below which a pixel is taken as textureless: about the
#: variance of 8-bit quantisation, (1/255)² / 12, times the window.
NOISE_FLOOR = WINDOW * (1 / 255) ** 2
#: The least span, px per view step, a range is taken to cover where the content's is smaller (:func:`least_span`),
#: and the parallax between the outermost views, px, it comes down to where that is less (0.25 across 9 views).
MIN_SPAN, MIN_PARALLAX_PX = 0.25, 2.0
#: The range's lower and upper percentiles of the counted pixels' disparities.
PERCENTILE = 5.0
#: The least share of pixels counted for the estimate to be used.
MIN_CONFIDENCE = 0.05
#: The least number of pixels counted for the estimate to be used.
MIN_PIXELS = 64


@dataclass(frozen=True)
class DepthRange:
    """A disparity range and its provenance.

    Attributes
    ----------
    near, far
        The nearest (largest) and farthest (smallest) disparity, px per view step.
    source
        One of :data:`SOURCES`.
    confidence
        Of an estimate: the share of pixels whose disparity was counted; ``None`` otherwise.
    rays
        Rays the estimate rendered (0 unless estimated or tried).
    seconds
        What the estimate took.
    index
        The rays it rendered (for the solve to reuse).
    """

    near: float
    far: float
    source: str
    confidence: float | None = None
    rays: int = 0
    seconds: float = 0.0
    index: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64), repr=False, compare=False)

    @property
    def span(self) -> float:
        """``near - far``."""
        return self.near - self.far

    def record(self) -> dict[str, object]:
        """The ``result.json`` fields: ``depth_range`` (``[near, far]``), ``depth_range_source`` and, of an
        estimate, ``depth_range_estimate`` (confidence, rays, seconds)."""
        out: dict[str, object] = {"depth_range": [self.near, self.far], "depth_range_source": self.source}
        if self.confidence is not None:
            out["depth_range_estimate"] = {"confidence": self.confidence, "rays": self.rays, "seconds": self.seconds}
        return out


def content_range(scene: Scene, warn: bool = True) -> DepthRange:
    """The depth range of ``scene``'s content: what the scene or its files know, else estimated from its
    views (:func:`estimate_range`), else :data:`DEFAULT_RANGE` with a warning (unless not ``warn``)."""
    known = scene.depth_range()
    if known is not None:
        return DepthRange(float(max(known)), float(min(known)), scene.depth_range_source)
    return estimate_range(scene, warn=warn)


def estimate_range(scene: Scene, max_disparity: float = MAX_DISPARITY, warn: bool = True) -> DepthRange:
    """Estimate the disparity range from the views (the module docstring's plane sweep over EPIs), on as few
    lines as give a stable range (:func:`_stages`).

    Parameters
    ----------
    scene
        The light field; the rays of the EPI lines are rendered through ``scene.render`` (counted).
    max_disparity
        The largest disparity magnitude searched, px per view step.
    warn
        Warn where the default is taken; ``False`` where the caller has the layer depths already
        (``--layer-depths``: the estimate only checks them, and its advice to give them would be moot).

    Returns
    -------
    DepthRange
        ``source="estimated"`` with its confidence, or ``source="default"`` (and a warning) where the
        estimate is unreliable or the lattice has no parallax.
    """
    start = time.perf_counter()
    lat = scene.lattice
    before = scene.rays_rendered
    if lat.views_x < 2 and lat.views_y < 2:
        return _default(scene, "one view has no parallax to measure", None, 0, start, warn=warn)
    found, pixels, textureless, index = _stages(scene, max_disparity)
    rays = scene.rays_rendered - before
    confidence = found.size / max(pixels, 1)
    if textureless > (1 - MIN_CONFIDENCE) * pixels:  # nothing to see parallax in: any placement shows it
        return DepthRange(*DEFAULT_RANGE, "default", confidence, rays, time.perf_counter() - start, index)
    if confidence < MIN_CONFIDENCE:
        return _default(scene, f"only {100 * confidence:.1f}% of the sampled pixels have a distinct match "
                               "(textureless or ambiguous content)", confidence, rays, start, index, warn)
    if found.size < MIN_PIXELS:
        return _default(scene, f"{pixels} pixels on the sampled lines, {found.size} with a distinct match: fewer "
                               f"than the {MIN_PIXELS} an estimate needs", confidence, rays, start, index, warn)
    low, high = np.percentile(found, [PERCENTILE, 100 - PERCENTILE])
    return DepthRange(float(high), float(low), "estimated", float(confidence), rays, time.perf_counter() - start,
                      index)


def _stages(scene: Scene, max_disparity: float) -> tuple[np.ndarray, int, int, np.ndarray]:
    """The sweep's lines in stages: first :data:`FIRST_SHARE` of the lattice, then twice the lines (the new
    ones between the old) until the range is stable (:func:`_stable`) or :data:`ESTIMATE_SHARE` is spent.

    Each view axis with parallax gets half the share, as lines of the central view row (pixel rows) or column
    (pixel columns) spread evenly over the image, at least one line each. Returns the counted disparities, how
    many pixels were swept, how many of them are textureless, and the rays rendered (sorted).
    """
    lat = scene.lattice
    axes = [(axis, views * size, across) for axis, views, size, across in
            (("x", lat.views_x, lat.width, lat.height), ("y", lat.views_y, lat.height, lat.width)) if views > 1]
    plans = {}
    for axis, cost, across in axes:
        lines = int(np.clip(ESTIMATE_SHARE * lat.size / len(axes) // cost, 1, across))
        plans[axis] = np.linspace(0, across - 1, lines + 2)[1:-1].round().astype(np.int64)
    stages = 1 + max(0, int(np.ceil(np.log2(ESTIMATE_SHARE / FIRST_SHARE))))
    per_line: dict[str, list[np.ndarray]] = {axis: [] for axis in plans}
    order: dict[str, list[int]] = {axis: [] for axis in plans}
    pixels, textureless, rendered = 0, 0, []
    for stage in range(stages):
        stride = 2 ** (stages - 1 - stage)
        for axis, positions in plans.items():
            wanted = np.arange(0, positions.size, stride)
            new = wanted[~np.isin(wanted, order[axis])]
            if not new.size:
                continue
            epi, index = _epi(scene, axis, positions[new])
            rendered.append(index)
            disparity, total, flat = _sweep(epi, max_disparity)
            per_line[axis].extend(row[np.isfinite(row)] for row in disparity)
            order[axis].extend(int(n) for n in new)
            pixels, textureless = pixels + total, textureless + flat
        halves = _halves(per_line, order)
        found = np.concatenate([np.concatenate(lines) for lines in per_line.values()])
        if _stable(found, halves, pixels):
            break
    return found, pixels, textureless, np.unique(np.concatenate(rendered))


def _halves(per_line: dict[str, list[np.ndarray]], order: dict[str, list[int]]) -> tuple[np.ndarray, np.ndarray]:
    """The counted disparities of alternate lines (by position, on each axis): two independent estimates."""
    halves: tuple[list[np.ndarray], list[np.ndarray]] = ([], [])
    for axis, lines in per_line.items():
        for rank, i in enumerate(np.argsort(order[axis])):
            halves[rank % 2].append(lines[i])
    return tuple(np.concatenate(h) if h else np.zeros(0) for h in halves)


def _stable(found: np.ndarray, halves: tuple[np.ndarray, np.ndarray], pixels: int) -> bool:
    """Whether the lines swept so far suffice: enough distinct pixels (:data:`MIN_PIXELS` in each half, and
    :data:`MIN_CONFIDENCE` of the pixels), and each end of the range of either half within :data:`STABILITY`
    of the span of the whole's (at least :data:`STABLE_SPAN`)."""
    if found.size < max(MIN_CONFIDENCE * pixels, MIN_PIXELS) or min(h.size for h in halves) < MIN_PIXELS:
        return False
    ends = np.percentile(found, [PERCENTILE, 100 - PERCENTILE])
    tolerance = STABILITY * max(float(ends[1] - ends[0]), STABLE_SPAN)
    return all(np.all(np.abs(np.percentile(h, [PERCENTILE, 100 - PERCENTILE]) - ends) <= tolerance) for h in halves)


def _default(scene: Scene, why: str, confidence: float | None, rays: int, start: float,
             index: np.ndarray | None = None, warn: bool = True) -> DepthRange:
    if warn:
        warnings.warn(FieldWarning(f"{scene.name}: the depth range could not be estimated ({why}); taking the "
                                   f"default {DEFAULT_RANGE[0]:g},{DEFAULT_RANGE[1]:g} px per view step (give "
                                   "layer_depths)", field="layer_depths"), stacklevel=3)
    return DepthRange(*DEFAULT_RANGE, "default", confidence, rays, time.perf_counter() - start,
                      np.zeros(0, dtype=np.int64) if index is None else index)


def least_span(lattice: RayLattice) -> float:
    """The least span, px per view step, a range is taken to cover: :data:`MIN_SPAN`, or :data:`MIN_PARALLAX_PX`
    between the outermost views of ``lattice``'s longer view axis where that is less (beyond 9 views). At 256
    views, as ``builtin:slice2d`` has, it is 0.0078: a floor of 0.25 there had put the layers at 0.0625 px per view
    step for planes at 0.05, 1.6 px off at the outer views (21.26 dB against 28.82 with ``full``)."""
    return min(MIN_SPAN, MIN_PARALLAX_PX / max(lattice.views_x - 1, lattice.views_y - 1, 1))


def disagreement(found: DepthRange, depths: tuple[float, ...], floor: float) -> str | None:
    """Warn in one line (and return it) where layers at ``depths`` disagree strongly with the content's
    range: their extent less than half or more than twice its span (at least ``floor``, :func:`least_span`), or
    their middle off its middle by more than half its span; ``None`` where they agree."""
    span = max(found.span, floor)
    extent = max(depths) - min(depths)
    offset = abs(0.5 * (max(depths) + min(depths)) - 0.5 * (found.near + found.far))
    if 0.5 * span <= extent <= 2 * span and offset <= 0.5 * span:
        return None
    message = (f"layer_depths {','.join(f'{d:g}' for d in depths)} disagrees with the content's depth range "
               f"{found.near:.3g},{found.far:.3g} px per view step ({found.source}); the layers stay where given")
    warnings.warn(FieldWarning(message, field="layer_depths"), stacklevel=3)
    return message


def _epi(scene: Scene, axis: str, lines: np.ndarray) -> tuple[tuple[np.ndarray, np.ndarray], np.ndarray]:
    """EPIs of the central view row (``axis="x"``: pixel rows ``lines``) or column (``"y"``: pixel columns):
    ``(grey, ν)``, the square root of grey ``(lines, views, pixels)`` and the views' offsets along the axis;
    and the rays rendered."""
    lat = scene.lattice
    if axis == "x":
        views = np.arange(lat.views_x)
        index = lat.index(0, (lat.views_y - 1) // 2, views[None, :, None], lines[:, None, None],
                          np.arange(lat.width)[None, None, :])
        offsets = lat.view_offsets(np.zeros(1), views)[1]
    else:
        views = np.arange(lat.views_y)
        index = lat.index(0, views[None, :, None], (lat.views_x - 1) // 2, np.arange(lat.height)[None, None, :],
                          lines[:, None, None])
        offsets = lat.view_offsets(views, np.zeros(1))[0]
    radiance = scene.render(index.ravel()).mean(axis=1).reshape(index.shape)
    peak = max(float(radiance.max()), 1e-12)
    # ~ perceptual, so dark texture counts too
    return (np.sqrt(np.clip(radiance / peak, 0.0, 1.0)), offsets), index.ravel()


def _sweep(epi: tuple[np.ndarray, np.ndarray], max_disparity: float) -> tuple[np.ndarray, int, int]:
    """Disparities of the central view's pixels along EPI lines ``(lines, pixels)``, NaN where a pixel is not
    distinct or not textured; how many pixels there were and how many of them are textureless (no candidate's
    cost above the noise)."""
    values, nu = epi
    lines, n_views, width = values.shape
    reach = float(np.abs(nu).max())
    limit = min(max_disparity, (width / 2) / reach)
    step = 0.5 / reach  # half a pixel at the outermost view
    candidates = np.arange(-limit, limit + step / 2, step)
    x = np.arange(width, dtype=np.float64)
    left, right = nu <= 0, nu >= 0
    costs = np.empty((candidates.size, lines, width))
    for i, d in enumerate(candidates):  # a sweep over the candidate planes, each vectorised over all rays
        position = x[None, :] - d * nu[:, None]  # (views, width)
        inside = (position >= 0) & (position <= width - 1)
        low = np.clip(np.floor(position).astype(np.int64), 0, width - 2)
        frac = np.clip(position - low, 0.0, 1.0)
        sampled = values[:, np.arange(n_views)[:, None], low] * (1 - frac) + \
            values[:, np.arange(n_views)[:, None], low + 1] * frac  # (lines, views, width)
        side = [_window(_variance(sampled, inside & half[:, None])) for half in (left, right)]  # each side summed
        # over the window, then the better side
        costs[i] = np.maximum(np.minimum(*side) * WINDOW, 0.0)
    finite = np.isfinite(costs)  # candidates that moved too few views inside the image are no evidence
    best = np.argmin(np.where(finite, costs, np.inf), axis=0)
    lowest = np.take_along_axis(costs, best[None], axis=0)[0]
    near = np.abs(np.arange(candidates.size)[:, None, None] - best[None]) <= 2  # a pixel at the outermost view
    second = np.where(finite & ~near, costs, np.inf).min(axis=0)  # the best match elsewhere
    keep = (finite.mean(axis=0) >= 0.5) & (second > NOISE_FLOOR) & (lowest <= (1 - DISTINCT) * second)
    keep &= (best > 0) & (best < candidates.size - 1)  # a minimum at the search's end is no measurement
    inner = np.clip(best, 1, candidates.size - 2)
    c0, c1, c2 = (np.take_along_axis(costs, (inner + k)[None], axis=0)[0] for k in (-1, 0, 1))
    with np.errstate(invalid="ignore"):  # inf - inf where a neighbour moved too few views inside: no bowl
        curvature = c0 - 2 * c1 + c2
        bowl = np.isfinite(curvature) & (curvature > 0)
        shift = np.where(bowl, 0.5 * (c0 - c2) / np.where(bowl, curvature, 1), 0.0)
    disparity = candidates[inner] + np.clip(shift, -0.5, 0.5) * step
    flat = int(np.sum(np.where(finite, costs, 0.0).max(axis=0) <= NOISE_FLOOR))
    return np.where(keep, disparity, np.nan), lines * width, flat


def _window(cost: np.ndarray) -> np.ndarray:
    """Mean of ``cost`` over :data:`WINDOW` pixels along the last axis; infinite where any is."""
    finite = np.isfinite(cost)
    mean = uniform_filter1d(np.where(finite, cost, 0.0), WINDOW, axis=-1, mode="nearest")
    gaps = uniform_filter1d((~finite).astype(np.float64), WINDOW, axis=-1, mode="nearest")
    return np.where(gaps > 1e-9, np.inf, mean)


def _variance(sampled: np.ndarray, inside: np.ndarray) -> np.ndarray:
    """Variance across views (axis 1) of the samples where ``inside`` ``(views, width)``; infinite where
    fewer than two views are inside."""
    weight = inside[None].astype(np.float64)
    count = weight.sum(axis=1)
    mean = (sampled * weight).sum(axis=1) / np.maximum(count, 1)
    var = (((sampled - mean[:, None]) ** 2) * weight).sum(axis=1) / np.maximum(count, 1)
    return np.where(count >= 2, var, np.inf)
