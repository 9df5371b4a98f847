"""The eye's temporal filter, the animated scene and frame-by-frame synthesis (groundwork of Eq. 10)."""

import numpy as np
import pytest

from hwdisplay.animation import FrameScene, animate
from hwdisplay.displays.dual_layer import DualLayerDisplay
from hwdisplay.errors import InputError
from hwdisplay.scenes import open_scene
from hwdisplay.synthesis import SynthesisOptions
from hwdisplay.temporal import TemporalFilter


@pytest.mark.parametrize("spec", ["box", "box:2", "box:7", "exp", "exp:0.005"])
def test_filter_weights_account_for_every_subframe(spec):
    f = TemporalFilter.parse(spec, rank=3)
    assert f.taps.sum() == pytest.approx(1) and np.all(f.taps >= 0)
    own, carry = f.own_matrix(3), f.carry_matrix(3, f.frames_reached(3))
    # at every subframe time the eye's weights over this frame and the earlier ones sum to 1
    np.testing.assert_allclose(own.sum(axis=1) + carry.sum(axis=(1, 2)), 1.0)
    assert np.all(np.triu(own, 1) == 0)  # a subframe is not seen before it is shown


def test_box_of_m_subframes_weights():
    f = TemporalFilter.parse("box", rank=3)
    np.testing.assert_allclose(f.own_matrix(3), np.tril(np.ones((3, 3))) / 3)
    np.testing.assert_allclose(f.carry_matrix(3, 1)[:, 0], np.triu(np.ones((3, 3)), 1) / 3)


def test_perceived_sequence_of_a_still_frame_is_its_mean():
    rng = np.random.default_rng(0)
    frame = rng.random((3, 5))
    images = np.concatenate([frame] * 4)
    for spec in ("box", "exp"):
        perceived = TemporalFilter.parse(spec, rank=3).perceived(images, rank=3)
        if spec == "box":
            np.testing.assert_allclose(perceived, np.broadcast_to(frame.mean(axis=0), images.shape))
        assert np.allclose(perceived.mean(axis=0), frame.mean(axis=0), atol=0.05)


@pytest.mark.parametrize("spec", ["box:0", "exp:-1", "gauss:3", "box:x"])
def test_bad_filters(spec):
    with pytest.raises(InputError, match="^filter "):
        TemporalFilter.parse(spec, rank=3)


def test_the_animated_scene_moves_its_occluder_only():
    scene = open_scene("builtin:moving?frames=3&views_y=3&views_x=3&height=16&width=24")
    first, last = FrameScene(scene, 0), FrameScene(scene, 2)
    index = np.arange(first.lattice.size)
    a, b = first.reference(index), last.reference(index)
    changed = np.any(a != b, axis=1)
    assert 0 < changed.mean() < 0.5
    still = open_scene("builtin:moving?frames=3&speed=0&views_y=3&views_x=3&height=16&width=24")
    np.testing.assert_array_equal(FrameScene(still, 0).reference(index), FrameScene(still, 2).reference(index))


def solve(spec, temporal, target_psnr=24.0):
    scene = open_scene(spec)
    frames = [FrameScene(scene, n) for n in range(scene.lattice.frames)]
    options = SynthesisOptions(method="adaptive", samples_per_iteration=1500, solver_iterations=20, max_iterations=30,
                               target_psnr=target_psnr, seed=0)
    return animate(frames, options, temporal, TemporalFilter.parse("box", 3),
                   lambda s: DualLayerDisplay.for_scene(s, seed=0))


def test_warm_starts_render_fewer_rays_after_the_first_frame():
    animation = solve("builtin:moving?frames=4", "independent", target_psnr=25.0)
    fractions = animation.metrics["rays_rendered_fraction"]
    assert all(f < fractions[0] for f in fractions[1:])
    assert all(np.isfinite(animation.metrics["subframe_psnr_db"]))
    for record in animation.frames:
        layers = record.display.layers()
        assert all(np.all((v >= 0) & (v <= 1)) for v in layers.values())


def test_static_sequence_skips_the_temporal_model_and_agrees():
    spec = "builtin:moving?frames=3&speed=0&height=24&width=32"
    independent, filtered = solve(spec, "independent"), solve(spec, "filtered")
    assert filtered.metrics["temporal_model"] == [False, False, False]
    assert abs(filtered.metrics["mean_frame_psnr_db"] - independent.metrics["mean_frame_psnr_db"]) < 0.1


@pytest.mark.parametrize("spec", ["exp:1e9", "box:1000000000", "box:1025", "exp:1e308"])
def test_filters_longer_than_the_cap_are_refused(spec):
    with pytest.raises(InputError, match=r"^filter .*at most 1024"):
        TemporalFilter.parse(spec, rank=3)
    assert TemporalFilter.parse("box:1024", rank=3).length == 1024


@pytest.mark.parametrize("spec", ["box:1", "exp:1e-30", "box:2", "box:7", "exp:0.05"])
def test_perceived_matches_the_sum_over_earlier_subframes(spec):
    """Eq. 10 term by term, with frame 0 cycling before the first subframe."""
    rank, rng = 3, np.random.default_rng(1)
    images = rng.random((4 * rank, 5, 2))
    f = TemporalFilter.parse(spec, rank=rank)
    want = np.zeros_like(images)
    for s in range(len(images)):
        for j, g in enumerate(f.taps):
            want[s] += g * (images[s - j] if s - j >= 0 else images[(s - j) % rank])
    np.testing.assert_allclose(f.perceived(images, rank=rank), want)


@pytest.mark.parametrize(("spec", "frames"), [("box:1", 0), ("box:2", 1), ("box:3", 1), ("box:4", 1), ("box:5", 2),
                                              ("box:7", 2), ("box:8", 3), ("exp:1e-30", 0)])
def test_frames_reached_counts_the_earlier_frames_the_taps_touch(spec, frames):
    """At subframe time 0 of a frame of M = 3 subframes, a filter of K taps reaches K - 1 subframes back."""
    assert TemporalFilter.parse(spec, rank=3).frames_reached(3) == frames
