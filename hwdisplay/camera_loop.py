"""Camera-in-the-loop refinement: the capture is the forward value, the display model's adjoint gives the update.

As camera-in-the-loop holography does for SLMs (Peng et al. 2020, "Neural holography with camera-in-the-loop
training"), the loss is what the camera sees, ``L(ξ) = Σ_p ‖a_p c_p(ξ) - l_p‖²`` over the camera positions
``p`` (``c_p`` the capture along the camera's rays, ``a_p`` its fitted radiometric scale,
:func:`hwdisplay.camera_view.fit_scale`, ``l_p`` the target that position sees), and its gradient takes the
capture for the display's forward value and the model's Jacobian for its derivative:

    ``g = Σ_p J_pᵀ (a_p c_p - l_p)``       (``J_p`` the display's ``linearize`` along the position's rays)

so a defect the model lacks (a blur between the layers, a contrast leak, a PSF unlike the modelled one) shows in
the residual and is corrected on the panels the camera sees, while the model only says which way to move ξ. The
step is the exact line search of the linearised model, ``η = ‖g‖² / Σ_p ‖J_p g‖²``, times ``step``; ξ is kept in
the display's bounds (projected gradient descent). A round whose measured loss is larger than the best one's is
undone and the step halved (from the best round's stored measurements, no capture more).

:func:`camera_in_the_loop` is the loop over any display (light field: :mod:`hwdisplay.refine`; an HDR display
passes its LED levels and LCD the same way): it needs only ξ, its bounds, and a measurement of the current ξ.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from hwdisplay.operators import LinearOperator


@dataclass
class Measured:
    """One camera position's measurement of the current ξ: the residual ``a c - l`` ``(n, channels)`` along its
    rays, the display's Jacobian there, and the camera PSNR."""

    residual: np.ndarray
    jacobian: LinearOperator
    psnr_db: float


@dataclass
class LoopHistory:
    """Per round: the camera PSNR at each position, the loss and the step taken.

    Attributes
    ----------
    psnr_db
        ``(rounds + 1, positions)``: before each round, and of the returned ξ last.
    loss
        ``Σ_p ‖a_p c_p - l_p‖²`` of each measurement.
    steps
        The step ``η`` each round took (0 for a round undone).
    """

    psnr_db: list[list[float]] = field(default_factory=list)
    loss: list[float] = field(default_factory=list)
    steps: list[float] = field(default_factory=list)


def descent(measured: list[Measured]) -> tuple[np.ndarray, float]:
    """``(g, ‖g‖² / Σ_p ‖J_p g‖²)``: the gradient of the module docstring and its linearised exact step."""
    gradient = sum(m.jacobian.adjoint(m.residual) for m in measured)
    curvature = sum(float(np.sum(m.jacobian.forward(gradient) ** 2)) for m in measured)
    norm = float(np.sum(gradient ** 2))
    return gradient, (norm / curvature if curvature > 0 else 0.0)


def camera_in_the_loop(get: Callable[[], np.ndarray], put: Callable[[np.ndarray], None], bounds: tuple[float, float],
                       measure: Callable[[], list[Measured]], rounds: int, step: float = 1.0) -> LoopHistory:
    """Refine ξ by ``rounds`` camera-in-the-loop steps (the module docstring); leave the best measured ξ in place.

    Parameters
    ----------
    get, put
        Read and set ξ in the layout of the Jacobians' input.
    bounds
        ``(low, high)`` of every entry of ξ.
    measure
        Show the current ξ, capture it at every camera position, return one :class:`Measured` per position.
    rounds
        Updates to make (each measured afterwards: ``rounds + 1`` measurements).
    step
        The fraction of the linearised exact step taken.
    """
    history = LoopHistory()
    x = get()
    measured = measure()
    best = (sum(float(np.sum(m.residual ** 2)) for m in measured), x.copy(), measured)
    history.psnr_db.append([m.psnr_db for m in measured])
    history.loss.append(best[0])
    for _ in range(rounds):
        gradient, eta = descent(best[2])
        eta *= step
        put(np.clip(best[1] - eta * gradient, *bounds))
        measured = measure()
        loss = sum(float(np.sum(m.residual ** 2)) for m in measured)
        history.psnr_db.append([m.psnr_db for m in measured])
        history.loss.append(loss)
        if loss < best[0]:
            best = (loss, get(), measured)
            history.steps.append(eta)
        else:
            step /= 2
            history.steps.append(0.0)
    put(best[1])
    history.psnr_db.append([m.psnr_db for m in best[2]])
    return history
