"""The temporal model of the viewer for animations on time-multiplexed displays (Sec. 5.3, Eq. 10).

The eye does not average exactly the M subframes of one animation frame: it low-pass filters the whole
subframe sequence. With ``I(k)`` the image of subframe ``k`` (frame ``k // M``, subframe ``k mod M``;
for a dual-layer display ``F_k · G_k``), the image perceived at subframe time ``s`` is

    P(s) = Σ_{j ≥ 0} g_j I(s - j),        Σ_j g_j = 1                                     (Eq. 10)

with a causal filter ``g``: ``box:K`` (the last K subframes equally) or ``exp:TAU`` (``g_j ∝ exp(-j Δ /
τ)`` with Δ the subframe period, truncated where it falls below 1e-3 of its peak).

Backward-only smoothing (Sec. 5.3): frame n is solved after frame n−1. Averaged over frame n's display
period, the eye sees its own subframes with weights ``w_m = 1/M Σ_{i ≥ m} g_{i - m}`` (late subframes
weigh less: they are also seen during the next frame) plus the fixed contribution ``C_n`` of earlier
frames' subframes, which is subtracted from frame n's target before solving.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hwdisplay.errors import InputError

#: Subframe rate the default filters assume: rank 3 at a 60 Hz frame rate, i.e. 180 Hz panels.
DEFAULT_SUBFRAME_HZ = 180.0
#: The default time constant of ``exp``: the eye's integration at 50 Hz (the paper's 40-60 Hz), 1/50 s.
DEFAULT_TAU_S = 1 / 50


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
        """``box:K`` (K subframes; ``box`` alone: K = M) or ``exp:TAU`` (seconds; ``exp`` alone: 1/50 s)."""
        kind, _, value = spec.partition(":")
        try:
            if kind == "box":
                k = int(value) if value else rank
                if k < 1:
                    raise ValueError
                taps = np.full(k, 1.0 / k)
            elif kind == "exp":
                tau = float(value) if value else DEFAULT_TAU_S
                if not (tau > 0 and np.isfinite(tau)):
                    raise ValueError
                length = max(1, int(np.ceil(-np.log(1e-3) * tau * subframe_hz)))
                taps = np.exp(-np.arange(length) / (tau * subframe_hz))
                taps /= taps.sum()
            else:
                raise ValueError
        except ValueError:
            raise InputError(f"--filter {spec!r}: expected box:K (K >= 1 subframes) or exp:TAU (seconds > 0)") from None
        return cls(taps, spec)

    @property
    def length(self) -> int:
        """Number of taps."""
        return self.taps.size

    def own_weights(self, rank: int) -> np.ndarray:
        """``w_m``: how much subframe m of a frame counts in the perceived average over that frame."""
        g = np.zeros(max(rank, self.length))
        g[: self.length] = self.taps
        return np.array([g[: rank - m].sum() for m in range(rank)]) / rank

    def carry_weights(self, rank: int, frames_back: int) -> np.ndarray:
        """Weights ``(frames_back, M)`` of earlier frames' subframes in the perceived average over a frame:
        row ``b - 1`` is frame ``n - b``, column its subframe ``m``."""
        g = np.zeros(rank * (frames_back + 1) + self.length)
        g[: self.length] = self.taps
        out = np.zeros((frames_back, rank))
        for b in range(1, frames_back + 1):
            for m in range(rank):
                # subframe m of frame n-b is seen at times i = 0..M-1 of frame n with lag b M + i - m
                out[b - 1, m] = g[b * rank - m : b * rank - m + rank].sum() / rank
        return out

    def frames_reached(self, rank: int) -> int:
        """How many earlier frames the filter reaches into."""
        return int(np.ceil((self.length - 1) / rank))

    def perceived(self, images: np.ndarray, rank: int) -> np.ndarray:
        """``P(s)`` for the subframe images ``(S, ...)`` of a sequence of frames of ``rank`` subframes.

        Before the first subframe the eye is taken to have watched frame 0 (its M subframes cycling), as
        when a still frame precedes the animation.
        """
        pad = self.length - 1
        before = np.concatenate([images[:rank]] * (pad // rank + 1))[-pad:] if pad else images[:0]
        padded = np.concatenate([before, images])
        out = np.zeros(images.shape, dtype=np.float64)
        for j, g in enumerate(self.taps):
            out += g * padded[pad - j : pad - j + len(images)]
        return out
