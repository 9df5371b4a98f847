"""Fused CPU kernels of the solvers' gathers and scatters (numba): each touches each ray once per step.

The numpy reference path of the displays spends an update on about 21 gathers and elementwise passes over
skinny ``(rays, M·C)`` arrays and a sparse back-projection; the kernels here loop over the rays once, in
parallel over layer pixels (``prange``, on every core this process may use), with no per-ray temporaries.
A back-projection (``Aᵀ W``) is a race-free gather: the rays are grouped by the layer pixel they back-project
onto (a CSR structure built once per sample set, :func:`group_rays`), so each pixel sums its own rays and
writes only itself; its new value follows in the same pass (the ratio of the multiplicative update, or
SART's clipped step).

- :func:`dual_layer_step`: one layer's weighted multiplicative update of Eq. 9, with the temporal rows of
  Eq. 10 (the ``(M, M)`` mixing ``M Wᵀ diag(r) W``), the Tikhonov term and a proximal prior, over the
  distinct (front, back) pixel pairs of the rays.
- :func:`dual_layer_pair_data`: a still frame's data term of Eq. 5 over the same pairs, which
  :func:`dual_layer_step` also measures on its way: the safeguard of ``full``'s over-relaxed updates
  (:mod:`hwdisplay.solvers.relaxation`).
- :func:`dual_layer_forward`: Eq. 8's ``1/M Σ_m w_m F_m G_m`` for a batch of rays (the samplers' forward
  model); :func:`dual_layer_data`: the data term of Eq. 5 on the sample set.
- :func:`sart`: the ordered-subset SART sweeps of Eq. 7 (multilayer), all iterations in one call, over
  bundles of rays that cross the same pixels.
- :func:`layer_sum`: ``Σ_n a_n(x + d_n ν)``, Eq. 7's forward projection for a batch of rays.
- :func:`layer_crossings`: the layer pixel ``x + d_n ν`` each ray crosses (Eq. 6, 8), from its flat index.
- :func:`sharing_step`: one panel's multiplicative update of pixel sharing's edge image (Eq. 13).

Each kernel is compiled once per dtype (``cache=True``: later processes load it from ``__pycache__``).
"""

from __future__ import annotations

import os

import numpy as np

from hwdisplay.errors import InputError

try:
    import numba
except ImportError:  # the numpy reference path still works
    numba = None

#: The solver paths a display may take: the numpy reference, the fused numba kernels, or (the dual-layer
#: display only) the GLSL compute shader of :mod:`hwdisplay.displays.gl_kernels`.
KERNELS = ("numpy", "numba", "gl")
#: Layer pixels per parallel task of :func:`dual_layer_step` (its scratch is allocated once per task).
_BLOCK = 256
_TINY = 1e-12


def resolve(kernels: str | None, display: str, gl: bool = False) -> str:
    """The solver path of a ``display``: ``kernels`` checked (``gl`` only where the display has it), or
    (``None``) ``numba`` where it is installed, else ``numpy``."""
    if kernels is None:
        return "numpy" if numba is None else "numba"
    if kernels not in KERNELS:
        raise InputError(f"kernels must be one of {', '.join(KERNELS)}, got {kernels!r}", field="kernels")
    if kernels == "gl" and not gl:
        raise InputError(f"kernels gl solves the dual-layer display only; the {display} display takes numba or numpy",
                         field="kernels")
    if kernels == "numba" and numba is None:
        raise InputError("kernels numba needs the numba package (pip install numba); kernels numpy runs without",
                         field=("kernels", "kernels"))
    return kernels


def group_rays(pixel_of_ray: np.ndarray, pixels: int) -> tuple[np.ndarray, np.ndarray]:
    """The back-projection structure: rays grouped by the pixel (``0 … pixels - 1``) they fall on.

    Returns ``(order, start)``: ``order`` (int32) lists the rays pixel by pixel, in their own order within
    a pixel; pixel ``p``'s rays are ``order[start[p]:start[p + 1]]`` (``start`` int64, ``pixels + 1``).
    """
    order = np.argsort(pixel_of_ray, kind="stable").astype(np.int32)
    start = np.zeros(pixels + 1, dtype=np.int64)
    np.cumsum(np.bincount(pixel_of_ray, minlength=pixels), out=start[1:])
    return order, start


if numba is not None:
    if "NUMBA_THREADING_LAYER" not in os.environ:
        # numba's own thread pool: where it finds OpenMP, its barrier at the end of each parallel region waits a
        # scheduler time slice when other processes share the cores (SART here, 32 regions a sweep: 15x slower)
        numba.config.THREADING_LAYER = "workqueue"
    try:
        numba.set_num_threads(min(numba.config.NUMBA_NUM_THREADS, len(os.sched_getaffinity(0))))
    except AttributeError:  # no sched_getaffinity (macOS): numba's default, every core
        pass
    jit = numba.njit(parallel=True, cache=True, nogil=True)
    inline = numba.njit(cache=True, nogil=True, inline="always")
    prange = numba.prange
else:
    def jit(function):
        """Without numba the kernels stay plain (slow) Python; :func:`resolve` never picks them."""
        return function

    inline = jit
    prange = range


@inline
def _pair_share(front, back, p, q, c, aim, w, channels):
    """One ray pair's (front pixel ``p``, back pixel ``q``) share in channel ``c`` of a still frame's data term
    of Eq. 5 less its constant ``Σ W a²``, times ``M²``, in float64: ``(Σ W) s² − 2 M s Σ W a`` (``w``, ``aim``),
    ``s = Σ_m F_m G_m = M f``, ``f`` the pair's estimate (Eq. 8; the ``M²`` is divided out once per block)."""
    rank = front.shape[1] // channels
    s = 0.0
    for n in range(rank):
        s += np.float64(front[p, n * channels + c]) * np.float64(back[q, n * channels + c])
    return (w * s - 2.0 * rank * np.float64(aim)) * s


@inline
def _multiply(layer, p, numerator, denominator, tikhonov, mu, prior, power):
    """Pixel ``p`` of ``layer`` times its factor of Eq. 9 (``numerator / denominator`` with the Tikhonov and
    prior terms; 1 where the denominator vanishes), clipped to ``[0, 1]``; with ``power`` not 1, over-relaxed:
    the factor to that power, in the layer's dtype, as the tests' numpy reference (``tests/reference_safeguard.py``)
    computes it after the step (pixels at 0 stay there)."""
    for j in range(layer.shape[1]):
        value = layer[p, j]
        below = denominator[j] + (tikhonov[j] + mu[j]) * value
        above = numerator[j] + mu[j] * prior[p, j]
        ratio = above / below if below > _TINY else 1.0
        layer[p, j] = min(max(value * ratio, 0.0), 1.0)
        if power != 1.0:
            if value > _TINY:
                factor = layer[p, j] / value  # the stored (clipped) step over the value, in the layer's dtype
                layer[p, j] = min(max(value * factor**power, 0.0), 1.0)
            else:
                layer[p, j] = value


@inline
def blocks(pixels):
    """The parallel tasks of :func:`dual_layer_step` and :func:`dual_layer_pair_data` over ``pixels`` layer
    pixels (the length of their ``partial`` sums)."""
    return (pixels + _BLOCK - 1) // _BLOCK


@jit
def dual_layer_step(layer, other, start, theirs, target, weight, mixing, channels, still, tikhonov, mu, prior,
                    exponent, partial):
    """One weighted multiplicative update of one layer, in place (a line of Eq. 9, rows of Eq. 10).

    The sums of Eq. 9 run over ray pairs: rays that cross the same front and back pixel, counted together
    (their weights summed in ``weight``, their weighted targets in ``target``).

    Parameters
    ----------
    layer : ndarray ``(pixels, k)``
        The touched pixels of the layer updated, ``k = M · channels`` (subframe-major).
    other : ndarray ``(pixels', k)``
        The touched pixels of the other layer (``G`` when ``F`` is updated).
    start : ndarray of int64 ``(pixels + 1,)``
        Pixel ``p`` back-projects pairs ``start[p]:start[p + 1]`` of the arrays below (:func:`group_rays`).
    theirs : ndarray of int32 ``(pairs,)``
        Each pair's pixel in ``other``.
    target : ndarray ``(pairs, channels)`` or ``(pairs, k)``
        ``Σ W a`` over each pair's rays of the target (``still``) or of each subframe's target
        ``a = M Σ_i r_i W_im (l - C_i)``, at least 0.
    weight : ndarray ``(pairs,)``
        ``Σ W`` over each pair's rays, ``W`` the rays' weights in the objective.
    mixing : ndarray ``(M, M)``
        ``M Wᵀ diag(r) W``: subframe ``m``'s estimate is ``Σ_m' mixing[m', m] F_m' G_m'`` (``1/M`` each for a
        still frame: the mean ``f`` of Eq. 8).
    channels : int
        Colour channels.
    still : bool
        Whether ``target`` holds one value per channel for every subframe (a still frame: ``mixing`` is all
        ``1/M``, and every subframe's estimate is the mean).
    tikhonov, mu : ndarray ``(k,)``
        The Tikhonov term's and the proximal prior's weight per subframe and channel (denominator terms
        ``tikhonov · F`` and ``mu · F``; numerator ``mu · prior``).
    prior : ndarray ``(pixels, k)``
        The prior's layer values (any values where ``mu`` is 0).
    exponent, partial : ndarray ``(1,)`` of the layer's dtype, ndarray of float64 ``(blocks(pixels),)`` or ``(0,)``
        ``w``, the factor's power (:func:`_multiply`; 1: Eq. 9). Where ``partial`` is not empty (a still frame,
        ``layer`` the front), it is filled with the data term before the step, the bits of
        :func:`dual_layer_pair_data`: each pair's estimate is at hand, so ``full``'s safeguard needs no pass.
    """
    pixels, k = layer.shape
    rank, power, measure = k // channels, exponent[0], partial.size > 0
    for block in prange(blocks(pixels)):
        share = 0.0
        numerator, denominator, seen = np.empty(k), np.empty(k), np.empty(k)
        for p in range(block * _BLOCK, min(pixels, (block + 1) * _BLOCK)):
            numerator[:] = 0.0
            denominator[:] = 0.0
            for r in range(start[p], start[p + 1]):
                q = theirs[r]
                w = weight[r]
                if still:  # every subframe sees the same estimate, the mean f of Eq. 8, and the same target
                    for c in range(channels):
                        estimate = 0.0
                        for n in range(rank):
                            estimate += mixing[n, 0] * (layer[p, n * channels + c] * other[q, n * channels + c])
                        aim = target[r, c]
                        for m in range(rank):
                            j = m * channels + c
                            g = other[q, j]
                            denominator[j] += w * estimate * g
                            numerator[j] += aim * g
                        if measure:  # the data term of the layers before the step (p has not changed yet)
                            share += _pair_share(layer, other, p, q, c, aim, w, channels)
                    continue
                for j in range(k):
                    seen[j] = layer[p, j] * other[q, j]
                for m in range(rank):
                    for c in range(channels):
                        estimate = 0.0
                        for n in range(rank):
                            estimate += mixing[n, m] * seen[n * channels + c]
                        j = m * channels + c
                        g = other[q, j]
                        denominator[j] += w * estimate * g
                        numerator[j] += target[r, j] * g
            _multiply(layer, p, numerator, denominator, tikhonov, mu, prior, power)
        if measure:
            partial[block] = share / (rank * rank)


@jit
def dual_layer_pair_data(front, back, start, theirs, aim, weight, channels, partial):
    """A still frame's data term of Eq. 5 on its ray pairs less its constant ``Σ W a²``, in float64, per block
    of front pixels into ``partial`` (``(blocks(pixels),)``; their sum is the term): what
    :func:`dual_layer_step` measures on the way with the same arguments, to the last bit, and
    the tests' numpy reference (``tests/reference_safeguard.py``) computes, to round-off.

    Parameters
    ----------
    front, back : ndarray ``(pixels, k)``
        The touched pixels of both layers, ``k = M · channels`` (subframe-major).
    start, theirs, weight : ndarray
        The pairs grouped by front pixel (:func:`group_rays`): pixel ``p``'s pairs are ``start[p]:start[p + 1]``,
        each with its back pixel ``theirs`` and summed ray weight ``weight`` (``Σ W``).
    aim : ndarray ``(pairs, channels)``
        ``Σ W a`` of each pair, in the same order.
    channels : int
        Colour channels.
    partial : ndarray of float64 ``(blocks(pixels),)``
        Filled with each block's share.
    """
    pixels, rank = front.shape[0], front.shape[1] // channels
    for block in prange(partial.size):
        total = 0.0
        for p in range(block * _BLOCK, min(pixels, (block + 1) * _BLOCK)):
            for r in range(start[p], start[p + 1]):
                for c in range(channels):
                    total += _pair_share(front, back, p, theirs[r], c, aim[r, c], weight[r], channels)
        partial[block] = total / (rank * rank)


@jit
def dual_layer_forward(front, back, front_pixel, back_pixel, mean, out):
    """``out[r, c] = Σ_m mean[m] F_m(front_pixel[r]) G_m(back_pixel[r])`` (Eq. 8; layers ``(pixels, M, C)``)."""
    rank, channels = front.shape[1], front.shape[2]
    for r in prange(front_pixel.size):
        f, b = front_pixel[r], back_pixel[r]
        for c in range(channels):
            total = 0.0
            for m in range(rank):
                total += mean[m] * front[f, m, c] * back[b, m, c]
            out[r, c] = total


@jit
def dual_layer_data(front, back, front_pixel, back_pixel, target, carry, time_weights, row_weights, weight):
    """The data term of Eq. 5 on rays, in float64: ``Σ_r w_r Σ_i r_i ‖l_r - (Σ_m W_im F_m G_m + C_ri)‖²``.

    ``front``, ``back`` ``(pixels, M, C)`` float64; ``target`` ``(rays, C)`` float64; ``carry`` ``(rays, T, C)``
    or empty (no earlier frames); ``time_weights`` ``W`` ``(T, M)``, ``row_weights`` ``r`` ``(T,)``;
    ``weight`` ``(rays,)``.
    """
    rank, channels = front.shape[1], front.shape[2]
    times = time_weights.shape[0]
    total = 0.0
    for r in prange(front_pixel.size):
        f, b = front_pixel[r], back_pixel[r]
        ray = 0.0
        for i in range(times):
            for c in range(channels):
                estimate = carry[r, i, c] if carry.shape[0] else 0.0
                for m in range(rank):
                    estimate += time_weights[i, m] * front[f, m, c] * back[b, m, c]
                diff = target[r, c] - estimate
                ray += row_weights[i] * diff * diff
        total += weight[r] * ray
    return total


@jit
def layer_sum(attenuation, pixels, out):
    """``out[r] = Σ_n attenuation[n, pixels[n, r]]`` (Eq. 7's projection; ``attenuation`` ``(N, pixels, C)``)."""
    count, channels = attenuation.shape[0], attenuation.shape[2]
    for r in prange(pixels.shape[1]):
        for c in range(channels):
            total = 0.0
            for n in range(count):
                total += attenuation[n, pixels[n, r], c]
            out[r, c] = total


@jit
def layer_crossings(index, views_y, views_x, height, width, depths, margin_y, margin_x, rows, cols, scale, out):
    """``out[n, r]``: the flat pixel of layer ``n`` (``rows x cols``) that ray ``index[r]`` crosses, Eq. 6, 8's
    ``x + d_n ν`` in layer pixels: the ray's lattice coordinates and :class:`~hwdisplay.displays.layers.LayerStack`'s
    rounding (half to even) and clipping in one pass, in its numpy path's float64 arithmetic."""
    centre_y, centre_x = (views_y - 1) / 2.0, (views_x - 1) / 2.0
    for r in prange(index.size):
        rest, x = divmod(index[r], width)
        rest, y = divmod(rest, height)
        rest, view_x = divmod(rest, views_x)
        nu_y, nu_x = rest % views_y - centre_y, view_x - centre_x
        for n in range(depths.size):
            row = np.rint((y + margin_y + depths[n] * nu_y + 0.5) * scale - 0.5)
            col = np.rint((x + margin_x + depths[n] * nu_x + 0.5) * scale - 0.5)
            out[n, r] = np.int64(min(max(row, 0.0), rows - 1.0)) * cols + np.int64(min(max(col, 0.0), cols - 1.0))


@jit
def sart(values, local, b, weight, bundle_bounds, group_bounds, group_pixel, group_start, group_bundles,
         inverse_hits, step, ceiling, iterations, residual):
    """SART sweeps on Eq. 7 over ordered subsets, in place (the multilayer display's update).

    The rays come in bundles: the rays of a subset that cross the same pixel of every layer, which share one
    residual. For each subset ``s`` (bundles ``bundle_bounds[s]:bundle_bounds[s + 1]``), each bundle's
    weighted residual ``Σ w (b - Σ_n a_n)`` over its rays, then for each of the subset's groups (one per layer
    pixel it touches, groups ``group_bounds[s]:group_bounds[s + 1]``):
    ``a(p) ← clip(a(p) + step · Σ_group w e / Σ_group w, 0, ceiling)``.

    Parameters
    ----------
    values : ndarray ``(touched, C)``
        Every layer's touched pixels, one after the other.
    local : ndarray of int64 ``(bundles, N)``
        Each bundle's pixel in ``values`` for each layer.
    b, weight : ndarray
        ``(bundles, C)`` the log target summed over each bundle's rays with their weights, ``Σ w b``;
        ``(bundles,)`` the summed weights ``Σ w``.
    group_pixel, group_start, group_bundles, inverse_hits : ndarray
        Per group its pixel in ``values``, the range of its bundles in ``group_bundles`` and ``1 / Σ w`` over
        their rays (0 where the sum is 0); ``step`` is ``λ / N``.
    residual : ndarray ``(bundles, C)``
        Scratch.
    """
    count, channels = local.shape[1], values.shape[1]
    for _ in range(iterations):
        for s in range(bundle_bounds.size - 1):
            for r in prange(bundle_bounds[s], bundle_bounds[s + 1]):
                for c in range(channels):
                    total = 0.0
                    for n in range(count):
                        total += values[local[r, n], c]
                    residual[r, c] = b[r, c] - weight[r] * total
            for g in prange(group_bounds[s], group_bounds[s + 1]):
                p = group_pixel[g]
                for c in range(channels):
                    total = 0.0
                    for i in range(group_start[g], group_start[g + 1]):
                        total += residual[group_bundles[i], c]
                    values[p, c] = min(max(values[p, c] + step * total * inverse_hits[g], 0.0), ceiling)


@jit
def sharing_step(layer, pixel, start, theirs, other, above, below, penalty, floor):
    """One panel's multiplicative update of pixel sharing's edge image, in place (Eq. 13, signed target).

    For each panel pixel ``p = pixel[u]`` and its samples ``start[u]:start[u + 1]`` (each seeing
    ``other[theirs[r]]``): ``Ξ(p) ← clip(Ξ(p) Σ r⁺ g / Σ ((Ξ(p) g + r⁻) g + λ), floor, 1)`` with ``g`` the other
    panel's value; the ratio is 1 where the denominator vanishes.
    """
    channels = layer.shape[1]
    for u in prange(pixel.size):
        p = pixel[u]
        for c in range(channels):
            value = layer[p, c]
            numerator = 0.0
            denominator = 0.0
            for r in range(start[u], start[u + 1]):
                g = other[theirs[r], c]
                numerator += above[r, c] * g
                denominator += (value * g + below[r, c]) * g + penalty
            ratio = numerator / denominator if denominator > _TINY else 1.0
            layer[p, c] = min(max(value * ratio, floor), 1.0)
