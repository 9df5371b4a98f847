"""Linear operators with declared shapes and an adjoint: the building blocks of every display's image formation.

An operator maps arrays of :attr:`LinearOperator.in_shape` to arrays of :attr:`LinearOperator.out_shape`
(float64 unless it says otherwise) by :meth:`~LinearOperator.forward`, and back by
:meth:`~LinearOperator.adjoint`, with ``⟨A x, y⟩ = ⟨x, Aᵀ y⟩`` to round-off (:func:`adjoint_mismatch` measures
it). The base operators of the paper:

- :func:`gather`, the projection ``A`` of layer pixels onto rays (Eq. 6–8, 13: the ray ``(x, ν)`` reads
  pixel ``x + d_n ν`` of layer n; :meth:`hwdisplay.displays.layers.LayerStack.crossings` gives the index),
  and its scatter ``Aᵀ`` (the back-projection of SART, Eq. 7, and of the multiplicative updates, Eq. 9);
- :func:`blur`, the backlight's PSF ``H`` of Eq. 11–12 (:class:`~hwdisplay.displays.backlight.Backlight`)
  and its correlation ``Hᵀ``;
- :func:`temporal`, the eye's low-pass filter ``g(t) ⊗`` over the subframe sequence (Eq. 10,
  :class:`~hwdisplay.temporal.TemporalFilter`).

Each display's ``linearize(index)`` composes them into the Jacobian ``J`` of its (multiplicative) image
formation at the current parameters ξ, for the rays ``index``: ``J.forward(δξ)`` is the change of the emitted
radiance and ``J.adjoint(δℓ)`` the gradient of ``⟨δℓ, f_ξ⟩`` in ξ (what camera-in-the-loop refinement needs).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

#: A function of one array.
Map = Callable[[np.ndarray], np.ndarray]


class LinearOperator:
    """A linear map between arrays of fixed shapes, with its adjoint.

    Parameters
    ----------
    in_shape, out_shape
        Shapes of the arrays :meth:`forward` takes and returns (and :meth:`adjoint` returns and takes).
    forward, adjoint
        The map and its adjoint, on arrays of those shapes.
    dtype
        The floating type both compute in.
    name
        What it is, for messages.
    """

    def __init__(self, in_shape: tuple[int, ...], out_shape: tuple[int, ...], forward: Map, adjoint: Map,
                 dtype: type = np.float64, name: str = "operator") -> None:
        self.in_shape, self.out_shape = tuple(int(n) for n in in_shape), tuple(int(n) for n in out_shape)
        self.dtype, self.name = np.dtype(dtype), name
        self._forward, self._adjoint = forward, adjoint

    def _checked(self, x: np.ndarray, shape: tuple[int, ...], side: str) -> np.ndarray:
        x = np.asarray(x, dtype=self.dtype)
        if x.shape != shape:
            raise ValueError(f"{self.name}: {side} must have shape {shape}, got {x.shape}")
        return x

    def forward(self, x: np.ndarray) -> np.ndarray:
        """``A x`` for ``x`` of :attr:`in_shape`; shape :attr:`out_shape`."""
        return self._forward(self._checked(x, self.in_shape, "forward's input"))

    def adjoint(self, y: np.ndarray) -> np.ndarray:
        """``Aᵀ y`` for ``y`` of :attr:`out_shape`; shape :attr:`in_shape`."""
        return self._adjoint(self._checked(y, self.out_shape, "adjoint's input"))


def gather(index: np.ndarray, pixels: int, trailing: tuple[int, ...] = (), dtype: type = np.float64) -> LinearOperator:
    """The projection ``A`` of layer pixels onto rays (Eq. 6–8, 13): ray r reads pixel ``index[r]``.

    Parameters
    ----------
    index
        The flat layer pixel of each ray, ``(rays,)`` (e.g. one array of
        :meth:`~hwdisplay.displays.layers.LayerStack.crossings`).
    pixels
        Pixels of the layer.
    trailing
        The shape of each pixel's value (subframes, channels).
    dtype
        The floating type of the layer values: the gather reads them as they are; the scatter sums in float64
        and returns this type.

    Returns
    -------
    LinearOperator
        ``(pixels, *trailing) → (rays, *trailing)``; the adjoint ``Aᵀ`` sums each ray's value into its pixel.
    """
    index = np.asarray(index, dtype=np.intp).ravel()
    k = int(np.prod(trailing, dtype=np.int64))
    flat: list[np.ndarray] = []  # the flat positions of the scatter, made on its first call

    def scatter(y: np.ndarray) -> np.ndarray:
        if not flat:
            flat.append(index if k == 1 else (index[:, None] * k + np.arange(k)).ravel())
        total = np.bincount(flat[0], weights=y.ravel(), minlength=pixels * k).reshape(pixels, *trailing)
        return total.astype(dtype, copy=False)

    return LinearOperator((pixels, *trailing), (index.size, *trailing), lambda x: x[index], scatter, dtype=dtype,
                          name="gather")


def blur(backlight) -> LinearOperator:
    """The backlight's blur ``H`` of Eq. 11–12: LED levels ``(K,)`` → luminance image ``(height, width)``, and
    its adjoint ``Hᵀ``, the correlation with the PSF sampled at the LEDs (``Backlight.convolve`` and
    ``Backlight.adjoint`` of :mod:`hwdisplay.displays.backlight`)."""
    return LinearOperator((backlight.count,), (backlight.height, backlight.width), backlight.convolve,
                          backlight.adjoint, name="blur")


def temporal(temporal_filter, rank: int, subframes: int, trailing: tuple[int, ...] = ()) -> LinearOperator:
    """The eye's filter over a sequence of ``subframes`` subframe images (Eq. 10):
    ``P(s) = Σ_j g_j I(s - j)`` (:meth:`~hwdisplay.temporal.TemporalFilter.perceived`, frame 0 cycling before
    the first subframe), ``(subframes, *trailing) → (subframes, *trailing)``.

    The adjoint applies the transpose of the filter's ``(subframes, subframes)`` matrix, which is the filter
    applied to the identity.
    """
    matrix = temporal_filter.perceived(np.eye(subframes), rank)  # [s, t]: the weight of image t in P(s)
    shape = (subframes, *trailing)
    return LinearOperator(shape, shape, lambda x: temporal_filter.perceived(x, rank),
                          lambda y: np.tensordot(matrix.T, y, axes=1), name="temporal")


def adjoint_mismatch(operator: LinearOperator, seed: int = 0) -> float:
    """``|⟨A x, y⟩ - ⟨x, Aᵀ y⟩| / (‖A x‖ ‖y‖ + ‖x‖ ‖Aᵀ y‖)`` for standard normal ``x``, ``y`` drawn with ``seed``:
    round-off (about 1e-16 in float64) for a correct adjoint."""
    rng = np.random.default_rng(seed)
    x, y = rng.standard_normal(operator.in_shape), rng.standard_normal(operator.out_shape)
    ax, aty = operator.forward(x), operator.adjoint(y)
    scale = np.linalg.norm(ax) * np.linalg.norm(y) + np.linalg.norm(x) * np.linalg.norm(aty)
    return float(abs(np.vdot(ax, y) - np.vdot(x, aty)) / scale) if scale > 0 else 0.0
