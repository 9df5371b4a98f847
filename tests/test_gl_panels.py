"""The dual-layer solve on the panels' own GL context (hwdisplay.gl_show), on the virtual panel (llvmpipe).

The GPU path (solve, scatter, quantise, buffer→texture copy) must put on the panels what the CPU path puts
there: the numpy reference solve, its layers quantised to 16 bits as the result files are, uploaded as
``play`` uploads them. It must solve on the panels' context (no second context is made) and read nothing
back between solve and display (every ``moderngl.Buffer.read`` is counted).
"""

from __future__ import annotations

import shutil

import moderngl
import numpy as np
import pytest
from hwdisplay.drivers.loop import play
from hwdisplay.drivers.panels import LiveOutput, VirtualOutput
from hwdisplay.drivers.prototype import PanelSpec, Prototype
from hwdisplay.drivers.sequence import SubframeSequence
from hwdisplay.drivers.timing import VblankClock
from test_live_window import xvfb as xvfb  # the module's private Xvfb server (a fixture)

from hwdisplay import api
from hwdisplay.displays import gl_kernels
from hwdisplay.displays.dual_layer import DualLayerDisplay
from hwdisplay.errors import InputError
from hwdisplay.gl_show import PanelSolve
from hwdisplay.scenes import open_scene

SCENE = "builtin:planes?views_y=3&views_x=3&height=16&width=24"
RANK = 3


def virtual(display: DualLayerDisplay) -> VirtualOutput:
    """The virtual panel of the display's layers, two banks of M slots, a simulated clock."""
    prototype = Prototype.virtual({name: display.layer_shape for name in ("front", "back")})
    return VirtualOutput(prototype, 2 * RANK, VblankClock(prototype.refresh_hz, realtime=False))


def textures(output: VirtualOutput, shape: tuple[int, int]) -> dict[str, np.ndarray]:
    """Every slot of every panel's subframe texture, read back: ``(slots, h, w, 3)`` uint16."""
    return {name: np.frombuffer(r.texture.read(), dtype=np.uint16).reshape(output.slots, *shape, 3)
            for name, r in output.renderers().items()}


@pytest.fixture
def reads(monkeypatch):
    """The number of ``moderngl.Buffer.read`` calls since the fixture started (a list of one, counting up)."""
    count = [0]
    original = moderngl.Buffer.read

    def counted(self, *args, **kwargs):
        count[0] += 1
        return original(self, *args, **kwargs)

    monkeypatch.setattr(moderngl.Buffer, "read", counted)
    return count


@pytest.mark.parametrize("share", [1.0, 0.3])
def test_gpu_solve_and_upload_show_what_the_cpu_path_shows(share, reads, monkeypatch):
    def no_second_context():
        raise AssertionError("the solve made its own GL context")

    monkeypatch.setattr(gl_kernels, "context", no_second_context)
    scene = open_scene(SCENE)
    index, weights = np.arange(scene.lattice.size), None
    if share < 1:  # a weighted sample set: pixels it does not touch keep their values through the scatter
        rng = np.random.default_rng(1)
        index = np.sort(rng.choice(index.size, int(share * index.size), replace=False))
        weights = rng.uniform(0.5, 2.0, index.size)
    target = scene.reference(index)
    gpu = DualLayerDisplay.for_scene(scene, rank=RANK, kernels="gl")
    reference = DualLayerDisplay.for_scene(scene, rank=RANK, kernels="numpy")
    reference.default_solver().set_samples(index, target, weights).run(6)
    with virtual(gpu) as output:
        with api.solve_on_panels(gpu, output, index, weights) as solve:
            assert solve.ctx is output.gl.ctx and solve._compute is None
            first = solve.show(target, 3)
            second = solve.show(target, 3)  # warm: from the first frame's layers, still on the GPU
            assert solve._compute.ctx is output.gl.ctx
            assert reads[0] == 0  # nothing read back between solve and display
            shown = textures(output, gpu.layer_shape)
            solve.read()
            cpu_quantised = {name: solve._cpu_subframes(layer) for name, layer in (("front", 0), ("back", 1))}
        flips = []
        play(output, SubframeSequence.from_transmittance(reference.layers()), 1, flips.append)  # the CPU path
    assert [len(first), len(second)] == [RANK, RANK]
    solved = SubframeSequence.from_transmittance(gpu.layers())
    cpu = SubframeSequence.from_transmittance(reference.layers())
    for name in ("front", "back"):
        for m in range(RANK):  # the second frame went to bank 1: the GPU's quantisation is the CPU's, exactly
            np.testing.assert_array_equal(shown[name][RANK + m], solved.get(name, 0, m))
            assert not np.array_equal(shown[name][m], shown[name][RANK + m])  # bank 0: the first frame's
            assert np.abs(shown[name][RANK + m].astype(int) - cpu.get(name, 0, m)).max() <= 16  # GL vs numpy: 1e-4
            assert np.abs(second[m].scanned[name].astype(int) - flips[m].scanned[name]).max() <= 1  # 8 bits
        np.testing.assert_array_equal(cpu_quantised[name], solved.layers[name][0])


def test_a_grey_layer_is_shown_on_red_green_and_blue(reads):
    rng = np.random.default_rng(0)
    scene = api.scene_from_array(rng.uniform(0.2, 0.8, (3, 3, 8, 12, 1)).astype(np.float32), disparity=(0.5, -0.5))
    display = DualLayerDisplay.for_scene(scene, rank=RANK, kernels="gl")
    index = np.arange(scene.lattice.size)
    with virtual(display) as output, PanelSolve(display, output) as solve:
        solve.show(scene.reference(index), 2)
        assert reads[0] == 0
        shown = textures(output, display.layer_shape)
        solve.read()
    layers = display.layers()
    for name in ("front", "back"):
        expected = np.rint(np.clip(layers[name], 0, 1) * 65535).astype(np.uint16)
        np.testing.assert_array_equal(shown[name][:RANK], np.broadcast_to(expected, (RANK, *display.layer_shape, 3)))


def test_refused_without_kernels_gl_or_panels_of_the_layers_size():
    scene = open_scene(SCENE)
    numpy_display = DualLayerDisplay.for_scene(scene, rank=RANK, kernels="numpy")
    with virtual(numpy_display) as output, pytest.raises(InputError, match="kernels gl"):
        PanelSolve(numpy_display, output)
    display = DualLayerDisplay.for_scene(scene, rank=RANK, kernels="gl")
    small = Prototype([PanelSpec("front", (8, 8)), PanelSpec("back", (8, 8))])
    with VirtualOutput(small, 2 * RANK) as output, pytest.raises(InputError, match="resolution"):
        PanelSolve(display, output)


@pytest.mark.skipif(shutil.which("Xvfb") is None, reason="Xvfb is not installed (scripts/system-packages.sh test)")
@pytest.mark.parametrize("layout", ["span", "windows"])
def test_live_windows_show_the_gpu_solve(layout, xvfb, reads, monkeypatch):
    """On live GLFW windows (Xvfb, Mesa GLX): one context for both panels (``span``) solves and copies on the
    GPU; with a context per panel (``windows``) the panel on the other context gets its layer through the CPU."""
    monkeypatch.setenv("DISPLAY", xvfb)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    scene = open_scene(SCENE)
    index = np.arange(scene.lattice.size)
    display = DualLayerDisplay.for_scene(scene, rank=RANK, kernels="gl")
    hl, wl = display.layer_shape
    panels = [PanelSpec(name, (wl, hl), fullscreen=False, window_position=(40 + 100 * i, 40))
              for i, name in enumerate(("front", "back"))]
    with LiveOutput(Prototype(panels, layout=layout), 2 * RANK) as output:
        with PanelSolve(display, output) as solve:
            assert len(solve.show(scene.reference(index), 2)) == RANK
            assert solve.ctx is output.surfaces[0].ctx
            assert reads[0] == (0 if layout == "span" else 1)  # windows: the back layer read once for its context
            shown = {}
            for surface in output.surfaces:
                surface.current()
                for t in surface.targets:
                    data = np.frombuffer(t.renderer.texture.read(), dtype=np.uint16)
                    shown[t.renderer.spec.name] = data.reshape(2 * RANK, hl, wl, 3)
            solve.read()
    solved = SubframeSequence.from_transmittance(display.layers())
    for name in ("front", "back"):
        for m in range(RANK):
            np.testing.assert_array_equal(shown[name][m], solved.get(name, 0, m), err_msg=f"{layout} {name} {m}")
