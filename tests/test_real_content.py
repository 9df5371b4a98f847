"""The paper's claim pinned on content the project did not make (issue 23, benchmarks/real_content.py): a small
light field path-traced by Mitsuba through the scene protocol, and an HDR frame rendered by Mitsuba and written
by the OpenEXR library with lossy DWAA compression (its small negatives clamped on reading)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import OpenEXR
import pytest

from hwdisplay.displays.dual_layer import DualLayerDisplay
from hwdisplay.hdr import make_backlight, open_hdr_target, run_hdr
from hwdisplay.metrics import chunked_psnr
from hwdisplay.scenes import open_scene
from hwdisplay.synthesis import SynthesisOptions, synthesize

CORNELL = "builtin:cornell?views_y=5&views_x=5&height=32&width=32&spp=8"


def _psnr(method: str, target: np.ndarray | None, budget: float | None = None) -> tuple[float, np.ndarray]:
    """PSNR of one run on a fresh rendered scene against ``target`` (the full run's rendered radiance; for the
    full run itself, the radiance it rendered), and that target."""
    scene = open_scene(CORNELL)
    display = DualLayerDisplay.for_scene(scene, rank=3, seed=0)
    result = synthesize(scene, display, SynthesisOptions(method=method, ray_budget=budget, evaluate="none", seed=0))
    assert scene.rays_rendered <= (budget or 1.0) * scene.lattice.size
    if target is None:
        target = np.concatenate([scene.reference(i) for i in scene.lattice.chunks()])
    d = result.display
    psnr = chunked_psnr(scene.lattice.chunks(), d.forward, lambda i: target[i] * result.scale, d.psnr_peak,
                        d.squared_error)
    return psnr, target


def test_rendered_light_field_adaptive_near_full_and_ahead_of_uniform() -> None:
    """5 × 5 views of 32² at 8 spp (measured: full 42.2 dB, adaptive −0.6 dB at 25 %, uniform −8.0 dB; at 10 % of
    so few rays neither comes near, see the README's table)."""
    full, target = _psnr("full", None)
    adaptive, _ = _psnr("adaptive", target, 0.25)
    uniform, _ = _psnr("uniform", target, 0.25)
    assert full > 38.0
    assert adaptive > full - 1.0
    assert adaptive > uniform + 3.0


def test_lossy_exr_photograph_adaptive_within_0_3_db_of_full(tmp_path) -> None:
    """The Cornell box's own view (light in view) rendered at 64², written as half floats with DWAA: reading it
    clamps the compression's negatives with one warning; on 8 × 8 LEDs adaptive at 25 % of the pixels comes
    within 0.3 dB of full (log luminance)."""
    scene = open_scene("builtin:cornell?views_y=1&views_x=1&height=64&width=64&spp=8")
    image = np.concatenate([scene.render(i) for i in scene.lattice.chunks()]).reshape(64, 64, 3)
    path = tmp_path / "photo.exr"
    header = {"compression": OpenEXR.DWAA_COMPRESSION, "type": OpenEXR.scanlineimage}
    OpenEXR.File(header, {"RGB": image.astype(np.float16)}).write(str(path))
    assert (OpenEXR.File(str(path)).channels()["RGB"].pixels < 0).any()
    with pytest.warns(UserWarning, match="slightly negative values .* clamped to 0"):
        target = open_hdr_target([str(path)])
    assert target.frames.min() >= 0
    backlight = make_backlight(64, 64, (8, 8))
    psnr = {}
    for method in ("full", "adaptive"):
        options = SynthesisOptions(method=method, samples_per_iteration=1000, solver_iterations=20,
                                   max_iterations=30 if method == "adaptive" else 10,
                                   ray_budget=0.25 if method == "adaptive" else None, sigma=(0.0, 0.0, 0.0, 3.0, 3.0))
        frame = run_hdr(target, backlight, method, options=options, lcd_bits=8).frames[0]
        assert frame["pixels_used_fraction"] <= (0.25 if method == "adaptive" else 1.0)
        psnr[method] = frame["psnr_db"]
    assert psnr["adaptive"] > psnr["full"] - 0.3


def test_the_benchmark_solves_a_display_that_counts_nothing(monkeypatch) -> None:
    """``benchmarks.real_content.solve`` on pixel sharing (its registry entry has no count, so nothing is placed
    or counted): the display made as given, the same PSNR as a solve of it made so directly."""
    monkeypatch.syspath_prepend(str(Path(__file__).resolve().parents[1]))  # benchmarks/ is in the checkout only
    from benchmarks.common import make_display
    from benchmarks.real_content import CachedRender, solve

    views = np.random.default_rng(0).random((1, 1, 24, 32, 3)).astype(np.float32)
    header = {"near": 0.0, "far": 0.0, "peak": 1.0}
    psnr, result = solve(CachedRender(views, "noise", header), header, "pixel-sharing", 0, method="adaptive",
                         ray_budget=0.5)
    scene = CachedRender(views, "noise", header)
    direct = synthesize(scene, make_display(scene, "pixel-sharing", 1, None, 0),
                        SynthesisOptions(method="adaptive", ray_budget=0.5, evaluate="none", seed=0))
    d = direct.display
    expected = chunked_psnr(scene.lattice.chunks(), d.forward, lambda i: scene.reference(i) * direct.scale,
                            d.psnr_peak, d.squared_error)
    assert type(result.display).__name__ == "PixelSharingDisplay"
    assert np.isfinite(psnr) and psnr == expected


def test_paired_differences_are_the_mean_and_standard_error_of_the_per_seed_gaps(monkeypatch) -> None:
    """``benchmarks.real_content.paired``: a lead every seed agrees on is its mean ± the spread of the gaps, not
    hidden by the seeds' common spread (which the independent ``hypot`` of the two means' errors counts)."""
    monkeypatch.syspath_prepend(str(Path(__file__).resolve().parents[1]))  # benchmarks/ is in the checkout only
    from benchmarks.real_content import mean_se, paired

    uniform, adaptive = [30.0, 33.0, 36.0], [30.5, 33.7, 36.6]  # a 0.5-0.7 dB lead over a 6 dB spread of seeds
    assert paired(adaptive, uniform) == "+0.60 ± 0.06"
    assert paired(uniform, adaptive) == "-0.60 ± 0.06"
    assert np.hypot(mean_se(adaptive)[1], mean_se(uniform)[1]) > 2.4  # independent: the lead within the noise
    assert paired([31.0], [30.0]) == "+1.00 ± 0.00"  # one seed: no spread to measure
