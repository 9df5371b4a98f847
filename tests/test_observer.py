"""The virtual observer (GLSL) against the numpy forward model of the dual-layer display (Eq. 8)."""

import numpy as np
import pytest
from hwdisplay.drivers.observer import LayerGeometry, Observer, perceived_quality
from hwdisplay.drivers.prototype import Prototype
from hwdisplay.drivers.sequence import SubframeSequence

from hwdisplay.displays.dual_layer import DualLayerDisplay
from hwdisplay.metrics import chunked_psnr
from hwdisplay.playback import observe, play_virtual
from hwdisplay.scenes import open_scene
from hwdisplay.synthesis import SynthesisOptions, synthesize


@pytest.fixture(scope="module")
def solved():
    """The built-in 4D scene (default size) solved briefly with uniform samples."""
    scene = open_scene("builtin:planes")
    display = DualLayerDisplay.for_scene(scene, seed=0)
    options = SynthesisOptions(method="uniform", samples_per_iteration=4000, max_iterations=12, solver_iterations=10,
                               evaluate="final", seed=0)
    result = synthesize(scene, display, options, progress=False)
    return scene, display, result


def target_of(scene, result):
    return lambda index: scene.reference(index) * result.scale


def test_observer_on_float_layers_equals_the_numpy_forward_model(solved):
    scene, display, result = solved
    layers = display.layers()
    with Observer(scene.lattice, LayerGeometry.from_config(display.config()), [layers["front"], layers["back"]]) as obs:
        quality = perceived_quality(obs, target_of(scene, result))
        for vy, vx in [(0, 0), (10, 10), (20, 3)]:
            expected = display.forward(scene.lattice.view_indices(0, vy, vx)).reshape(obs.view(vy, vx).shape)
            np.testing.assert_allclose(obs.view(vy, vx), expected, atol=1e-5)
    numpy_psnr = chunked_psnr(scene.lattice.chunks(), display.forward, target_of(scene, result))
    assert quality.psnr_db == pytest.approx(numpy_psnr, abs=1e-3)
    assert quality.view_psnr_db.shape == (21, 21)


def test_observer_on_the_played_8_bit_panels_within_0_1_db(solved):
    """The claim of the output-loop issue: play the layers on the virtual panel (16-bit, dithered to 8
    bits), decode what was scanned out, look through it: within 0.1 dB of the numpy model."""
    scene, display, result = solved
    sequence = SubframeSequence.from_transmittance(display.layers())
    prototype = Prototype.virtual(sequence.shapes)
    report = play_virtual(sequence, prototype, frames=2, clock="simulated")
    quality = observe(report.last_frame, prototype, scene.lattice, display.config(), target_of(scene, result))
    assert result.psnr_db > 20
    assert abs(quality.psnr_db - result.psnr_db) < 0.1


def _eye_reference(display, lattice, eye_y: float, eye_x: float) -> np.ndarray:
    """numpy's view for an eye at a fractional view position: each layer crossed at ``x + d_n ν``, rounded
    half to even to a layer pixel (as ``LayerStack.crossings``), the product over layers averaged over M."""
    config = display.config()
    layers = display.layers()
    (my, mx), scale = config["margin"], config["layer_scale"]
    nu_y, nu_x = eye_y - (lattice.views_y - 1) / 2, eye_x - (lattice.views_x - 1) / 2
    y, x = np.mgrid[0:lattice.height, 0:lattice.width]
    product = 1.0
    for name, depth in zip(("front", "back"), config["layer_depths"], strict=True):
        layer = layers[name]
        col = np.clip(np.rint((x + mx + depth * nu_x + 0.5) * scale - 0.5), 0, layer.shape[2] - 1).astype(int)
        row = np.clip(np.rint((y + my + depth * nu_y + 0.5) * scale - 0.5), 0, layer.shape[1] - 1).astype(int)
        product = product * layer[:, row, col]
    return product.mean(axis=0)


def test_an_eye_between_views_sees_the_rays_of_its_own_position(solved):
    """A fractional eye position crosses the layers at its own ``x + d ν``: the observer equals numpy there,
    not the nearest view's."""
    scene, display, _ = solved
    layers = display.layers()
    with Observer(scene.lattice, LayerGeometry.from_config(display.config()), [layers["front"], layers["back"]]) as obs:
        for eye_y, eye_x in [(10.0, 16.3), (3.7, 18.9), (0.2, 1.45)]:
            middle = obs.view(eye_y, eye_x)
            np.testing.assert_allclose(middle, _eye_reference(display, scene.lattice, eye_y, eye_x), atol=1e-5)
        left, middle, right = obs.view(10, 13), obs.view(10, 13.4), obs.view(10, 14)
    # ν_x = 3, 3.4, 4: both layers are crossed 0.45, 0.51 and 0.6 pixels off, so the eye at 13.4, nearer to
    # view 13, already meets the layer pixels of view 14: it is not snapped to the nearest view
    assert np.mean(np.abs(middle - left)) > 1e-3
    np.testing.assert_allclose(middle, right, atol=1e-6)


def test_layer_count_must_match_the_depths():
    lattice = open_scene("builtin:planes?views_y=3&views_x=3&height=8&width=8").lattice
    from hwdisplay.errors import InputError

    with pytest.raises(InputError, match="2 layers for 3 depths"):
        Observer(lattice, LayerGeometry((0.1, 0.0, -0.1), (1, 1)), [np.zeros((1, 10, 10, 3))] * 2)
