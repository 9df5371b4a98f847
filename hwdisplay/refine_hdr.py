"""Camera-in-the-loop verification and refinement of an HDR display (Sec. 5.4, Eq. 11) on a prototype.

The HDR result is shown as ``hdr play`` shows it: the LCD's transmittance through the LCD panel's calibration
(its ``lut``), the LED levels latched on the backlight (the bench's driver; on the virtual rig the camera lights
its LCD with them through the rig's true PSF, :mod:`hwdisplay.drivers.cameras.rig_backlight`). The capture is
made linear and warped into the LCD's frame and compared with the target after the fitted radiometric scale,
all as the light-field path does (:mod:`hwdisplay.camera_view`: pose, linear capture, warp, scale, camera PSNR).

Refinement (:func:`refine_hdr`) is :func:`hwdisplay.camera_loop.camera_in_the_loop` over ξ = (ξ_b, ξ_f), the
LED levels and the LCD: the capture is the forward value ``f``, and the model's Jacobian of Eq. 11 gives the
update, ``δf = t ∘ P H δξ_b + (1 - ℓ) B ∘ δξ_f`` (``B = H ξ_b`` the *modelled* backlight, ``t`` the LCD's
transmittance; the LED part is :meth:`~hwdisplay.displays.hdr.HDRDisplay.linearize`, the LCD part diagonal).
A backlight whose PSF differs from the modelled one shows in the residual and is corrected on the LCD, and on
the LEDs where the LCD is saturated (``leds=False``: the LCD alone, the LED levels kept).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from hwdisplay.camera_loop import LoopHistory, Measured, camera_in_the_loop
from hwdisplay.camera_view import CameraPose, camera_psnr, find_pose, front_warp, linear_capture
from hwdisplay.displays.hdr import HDRDisplay
from hwdisplay.drivers.cameras.bench import Bench
from hwdisplay.errors import InputError
from hwdisplay.operators import LinearOperator

OPEN = 65535


def move(bench: Bench, position: Sequence[float] | None) -> None:
    """Put the bench's camera at ``position`` (mm; ``None``: where it is)."""
    if position is None:
        return
    if not hasattr(bench.camera, "move"):
        raise InputError(f"camera {bench.camera.spec} cannot be moved: use one camera position")
    bench.camera.move(position)


def show_hdr(bench: Bench, display: HDRDisplay, name: str) -> np.ndarray:
    """Show the display's LCD (16-bit transmittance through the LCD panel's calibration, every other panel
    open) with its LED levels latched; the linear capture."""
    lcd_name = bench.prototype.backlight.lcd
    images = {p.name: np.full((p.height, p.width, 3), OPEN, np.uint16) for p in bench.prototype.panels}
    lcd = np.broadcast_to(display.lcd_image(), (display.backlight.height, display.backlight.width, 3))
    images[lcd_name] = np.rint(np.clip(lcd, 0.0, 1.0) * OPEN).astype(np.uint16)
    return linear_capture(bench.camera, bench.capture(name, images, check=False, leds=display.leds))


def look_hdr(bench: Bench, display: HDRDisplay, pose: CameraPose, name: str) -> tuple[float, np.ndarray, np.ndarray]:
    """``(camera PSNR dB, residual a c - l (pixels, C), valid (pixels,))`` of the display seen from ``pose``."""
    seen, valid = front_warp(show_hdr(bench, display, name), pose, bench.prototype.lcd)
    target = display.target
    seen = seen[..., : target.shape[2]]
    mask = np.broadcast_to(valid[..., None], target.shape)
    psnr, scale, _ = camera_psnr(seen, target, mask)
    residual = np.where(mask, scale * seen - target, 0.0)
    return psnr, residual.reshape(-1, target.shape[2]), valid.ravel()


def lcd_jacobian(display: HDRDisplay, valid: np.ndarray) -> LinearOperator:
    """Eq. 11's Jacobian in the LCD at the valid pixels: ``δf = (1 - ℓ) B ∘ δξ_f``, ``(N, C) → (N, C)``."""
    gain = ((1.0 - display.leakage) * display.backlight_image.ravel() * valid)[:, None]
    shape = (display.backlight.pixels, display.lattice.channels)
    return LinearOperator(shape, shape, lambda x: gain * x, lambda y: gain * y, name="HDR LCD Jacobian")


def hdr_jacobian(display: HDRDisplay, valid: np.ndarray) -> LinearOperator:
    """Eq. 11's Jacobian in ξ = (LED levels ``(K,)``, LCD ``(N, C)`` flattened) at the valid pixels, ``→ (N, C)``."""
    k, pixels = display.backlight.count, display.backlight.pixels
    leds, lcd, mask = display.linearize(np.arange(pixels)), lcd_jacobian(display, valid), valid[:, None]

    def forward(x: np.ndarray) -> np.ndarray:
        return mask * leds.forward(x[:k]) + lcd.forward(x[k:].reshape(lcd.in_shape))

    def adjoint(y: np.ndarray) -> np.ndarray:
        return np.concatenate([leds.adjoint(mask * y), lcd.adjoint(y).ravel()])

    return LinearOperator((k + lcd.in_shape[0] * lcd.in_shape[1],), lcd.out_shape, forward, adjoint,
                          name="HDR Jacobian (LEDs, LCD)")


def poses_at(bench: Bench, positions: Sequence[Sequence[float] | None], square_px: int | None = None
             ) -> list[CameraPose]:
    """The camera's pose at each position (:func:`hwdisplay.camera_view.find_pose`)."""
    poses = []
    for position in positions:
        move(bench, position)
        poses.append(find_pose(bench, bench.prototype, square_px))
    return poses


def verify_hdr(bench: Bench, display: HDRDisplay, positions: Sequence[Sequence[float] | None],
               poses: list[CameraPose], name: str = "verify") -> list[float]:
    """The camera PSNR of the display at each position (its pose in ``poses``)."""
    out = []
    for n, (position, pose) in enumerate(zip(positions, poses, strict=True)):
        move(bench, position)
        out.append(look_hdr(bench, display, pose, f"{name}-p{n}")[0])
    return out


def refine_hdr(bench: Bench, display: HDRDisplay, positions: Sequence[Sequence[float] | None],
               poses: list[CameraPose], rounds: int, step: float = 1.0, leds: bool = True) -> LoopHistory:
    """Refine the display's LED levels and LCD (``leds=False``: the LCD alone) in place by ``rounds``
    camera-in-the-loop steps (the module docstring) at the camera ``positions`` (poses ``poses``)."""
    counter = iter(range(1 << 30))
    k = display.backlight.count if leds else 0
    jacobian = hdr_jacobian if leds else lcd_jacobian

    def measure() -> list[Measured]:
        out, k = [], next(counter)
        for n, (position, pose) in enumerate(zip(positions, poses, strict=True)):
            move(bench, position)
            psnr, residual, valid = look_hdr(bench, display, pose, f"refine-{k:02d}-p{n}")
            out.append(Measured(residual, jacobian(display, valid), psnr))
        return out

    def get() -> np.ndarray:
        return np.concatenate([display.leds, display.lcd.ravel()]) if leds else display.lcd.copy()

    def put(x: np.ndarray) -> None:
        lcd = x[k:].reshape(display.lcd.shape).copy()
        if leds:
            display.leds = x[:k]  # (this resets the LCD to its closed form: set it after)
        display.lcd = lcd

    return camera_in_the_loop(get, put, (0.0, 1.0), measure, rounds, step)
