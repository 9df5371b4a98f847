"""The temporal model of the viewer for animations on time-multiplexed displays (Sec. 5.3, Eq. 10).

The eye does not average exactly the M subframes of one animation frame: it low-pass filters the whole
subframe sequence. With ``I(k)`` the image of subframe ``k`` (frame ``k // M``, subframe ``k mod M``;
for a dual-layer display ``F_k · G_k``), the image perceived at subframe time ``s`` is

    P(s) = Σ_{j ≥ 0} g_j I(s - j),        Σ_j g_j = 1                                     (Eq. 10)

with a causal filter ``g``: ``box:K`` (the last K subframes equally) or ``exp:TAU`` (``g_j ∝ exp(-j Δ /
τ)`` with Δ the subframe period, truncated where it falls below 1e-3 of its peak).

Backward-only smoothing (Sec. 5.3): frame n is solved after frame n−1. At frame n's subframe time i the
eye sees ``P_i = C_i + Σ_m W_im I_n(m)`` with ``W_im = g_{i-m}`` (:meth:`TemporalFilter.own_matrix`) and
the fixed contribution ``C_i`` of earlier frames' subframes (:meth:`TemporalFilter.carry_matrix`); the
frame is solved so that every ``P_i`` matches its target.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from hwdisplay.errors import InputError

#: Subframe rate the default filters assume: rank 3 at a 60 Hz frame rate, i.e. 180 Hz panels.
DEFAULT_SUBFRAME_HZ = 180.0
#: The default time constant of ``exp``: the eye's integration at 50 Hz (the paper's 40-60 Hz), 1/50 s.
DEFAULT_TAU_S = 1 / 50
#: Most taps a filter may have: 1024 subframes, 5.7 s at 180 Hz (``exp:TAU`` up to about 0.82 s there),
#: far past the eye's integration; longer filters only cost memory and time (the solver and the metrics
#: carry every earlier subframe the filter reaches).
MAX_TAPS = 1024


@dataclass(frozen=True)
class TemporalFilter:
    """A causal low-pass filter ``g_j`` over the subframe sequence (``g[0]``: the current subframe).

    Attributes
    ----------
    taps
        ``g_j``, non-negative, summing to 1.
    spec
        How it was asked for (``box:3``, ``exp:0.02``).
    """

    taps: np.ndarray
    spec: str

    @classmethod
    def parse(cls, spec: str, rank: int, subframe_hz: float = DEFAULT_SUBFRAME_HZ) -> TemporalFilter:
        """``box:K`` (K subframes; ``box`` alone: K = M) or ``exp:TAU`` (seconds; ``exp`` alone: 1/50 s).

        Parameters
        ----------
        spec
            The filter, as ``--filter`` takes it.
        rank
            Subframes per frame, ``M`` (the default ``box``).
        subframe_hz
            Subframe rate, for ``exp``'s time constant.

        Raises
        ------
        InputError
            (Naming ``--filter``) a malformed spec, or a filter of more than :data:`MAX_TAPS` taps.
        """
        kind, _, value = spec.partition(":")
        try:
            if kind == "box":
                k = int(value) if value else rank
                if k < 1:
                    raise ValueError
                length = float(k)
            elif kind == "exp":
                tau = float(value) if value else DEFAULT_TAU_S
                if not (tau > 0 and np.isfinite(tau)):
                    raise ValueError
                length = max(1.0, float(np.ceil(-math.log(1e-3) * tau * subframe_hz)))  # may be inf: no int yet
            else:
                raise ValueError
        except ValueError:
            raise InputError(f"filter {spec!r}: expected box:K (K >= 1 subframes) or exp:TAU (seconds > 0)",
                             field="filter") from None
        if length > MAX_TAPS:
            longest = MAX_TAPS / (-math.log(1e-3) * subframe_hz)
            raise InputError(f"filter {spec!r}: spans {length:.0f} subframes, at most {MAX_TAPS} "
                             f"(box:{MAX_TAPS}, exp:{longest:.3g} at {subframe_hz:g} Hz subframes)", field="filter")
        if kind == "box":
            taps = np.full(int(length), 1.0 / length)
        else:
            taps = np.exp(-np.arange(int(length)) / (tau * subframe_hz))
            taps /= taps.sum()
        return cls(taps, spec)

    @property
    def length(self) -> int:
        """Number of taps."""
        return self.taps.size

    def _tap(self, lag: np.ndarray) -> np.ndarray:
        """``g`` at integer lags, 0 outside ``0 … length - 1``."""
        inside = (lag >= 0) & (lag < self.length)
        return np.where(inside, self.taps[np.clip(lag, 0, self.length - 1)], 0.0)

    def own_matrix(self, rank: int) -> np.ndarray:
        """``W``, ``(M, M)`` (Eq. 10): the weight of a frame's subframe m in ``P`` at the frame's subframe time i,
        ``W_im = g_{i - m}`` (lower triangular: a subframe is seen from when it is shown)."""
        i, m = np.mgrid[0:rank, 0:rank]
        return self._tap(i - m)

    def carry_matrix(self, rank: int, frames_back: int) -> np.ndarray:
        """``(M, frames_back, M)`` (Eq. 10): the weight of subframe m' of frame ``n - b`` (index ``b - 1``) in ``P`` at
        subframe time i of frame n, ``g_{b M + i - m'}``."""
        i, b, m = np.mgrid[0:rank, 1 : frames_back + 1, 0:rank]
        return self._tap(b * rank + i - m)

    def frames_reached(self, rank: int) -> int:
        """How many earlier frames the filter reaches into."""
        return int(np.ceil((self.length - 1) / rank))

    def perceived(self, images: np.ndarray, rank: int) -> np.ndarray:
        """``P(s) = Σ_j g_j I(s - j)``, Eq. 10's ``g(t) ⊗``, for the subframe images ``(S, ...)`` of a sequence
        of frames of ``rank`` subframes.

        Before the first subframe the eye is taken to have watched frame 0 (its M subframes cycling), as
        when a still frame precedes the animation.
        """
        images = np.asarray(images)
        count = len(images)
        out = np.zeros(images.shape, dtype=np.float64)
        for j, g in enumerate(self.taps[:count]):  # lags within the sequence
            out[j:] += g * images[: count - j]
        # lags before subframe 0 see frame 0 cycling: time s - j < 0 shows subframe (s - j) mod M
        s, j = np.mgrid[0:count, 0 : self.length]
        before = np.where(j > s, self.taps[j], 0.0)  # (S, taps)
        if before.any():
            weights = np.zeros((count, rank))
            np.add.at(weights, (s, (s - j) % rank), before)
            out += np.tensordot(weights, images[:rank], axes=1)
        return out
