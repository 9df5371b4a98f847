"""The virtual panel: the live output code on a headless GL context, read back bit for bit."""

import ctypes.util
import os
import subprocess
import sys

import numpy as np
import pytest
from hwdisplay.drivers.calibration import PanelCalibration, lut_from_gamma
from hwdisplay.drivers.loop import play
from hwdisplay.drivers.panels import VirtualOutput
from hwdisplay.drivers.prototype import PanelSpec, Prototype
from hwdisplay.drivers.sequence import SubframeSequence
from hwdisplay.drivers.timing import VblankClock

from hwdisplay.errors import DeviceError, InputError

RNG = np.random.default_rng(7)


def sequence(frames=1, rank=3, shape=(37, 53)):
    """Random 16-bit subframes for a front and a back layer (odd sizes: no alignment luck)."""
    return SubframeSequence({name: RNG.integers(0, 65536, (frames, rank, *shape, 3), dtype=np.uint16)
                             for name in ("front", "back")})


def run(prototype, seq, frames, **kwargs):
    flips = []
    with VirtualOutput(prototype, 2 * seq.rank, VblankClock(prototype.refresh_hz, realtime=False), **kwargs) as out:
        record = play(out, seq, frames, flips.append)
        backend = out.backend
    return flips, record, backend


def assert_bit_exact(prototype, seq, flips):
    for flip in flips:
        for name in seq.names:
            expected = prototype.panel(name).calibration.scanout(seq.get(name, flip.frame, flip.subframe),
                                                                 seq.shapes[name])
            np.testing.assert_array_equal(flip.scanned[name], expected, err_msg=f"flip {flip.index} {name}")


@pytest.mark.parametrize("backend", ["osmesa", "egl"])
def test_readback_is_bit_exact_in_order_for_several_cycles(backend, monkeypatch):
    monkeypatch.setenv("HWDISPLAY_GL", backend)
    seq = sequence()
    prototype = Prototype.virtual(seq.shapes, refresh_hz=120)
    flips, record, used = run(prototype, seq, frames=4)
    assert used == backend
    assert [(f.frame, f.subframe) for f in flips] == [(0, m) for _ in range(4) for m in range(3)]
    assert_bit_exact(prototype, seq, flips)
    assert record.summary()["frames"] == 12


def test_animation_order_across_frame_boundaries_and_looping():
    seq = sequence(frames=3, rank=2)
    prototype = Prototype.virtual(seq.shapes)
    flips, _, _ = run(prototype, seq, frames=7)
    assert [(f.frame, f.subframe) for f in flips] == [(k // 2 % 3, k % 2) for k in range(14)]
    assert_bit_exact(prototype, seq, flips)


def test_16_bit_dithered_to_8_bits_as_specified():
    """A smooth 16-bit ramp: the panel shows the ordered-dither formula exactly, and on average the
    16-bit value (dithering keeps the precision the 8-bit panel lacks)."""
    ramp = np.linspace(0, 65535, 64 * 64).reshape(64, 64).astype(np.uint16)
    image = np.stack([ramp, ramp[::-1], ramp.T], axis=-1)
    seq = SubframeSequence({"front": image[None, None]})
    prototype = Prototype.virtual(seq.shapes)
    flips, _, _ = run(prototype, seq, frames=1)
    shown = flips[0].scanned["front"].astype(np.int64)
    v = image.astype(np.int64)
    rows, cols = np.mgrid[0:64, 0:64]
    from hwdisplay.drivers.calibration import BAYER8

    t = BAYER8.astype(np.int64)[rows % 8, cols % 8][..., None]
    np.testing.assert_array_equal(shown, np.minimum(255, (v * 255 * 64 + t * 65535 + 32767) // (65535 * 64)))
    # per 8x8 tile the mean error against the 16-bit value is far below one 8-bit step
    err = (shown - v * 255 / 65535).reshape(8, 8, 8, 8, 3).mean(axis=(1, 3))
    assert np.abs(err).max() < 0.2


@pytest.mark.parametrize("calibration", [
    PanelCalibration(bits=6, lut=lut_from_gamma([2.2, 1.8, 2.4])),
    PanelCalibration(bits=8, dither="none"),
    PanelCalibration(bits=1),
    PanelCalibration(homography=[[1, 0, 3], [0, 1, -2], [0, 0, 1]]),
], ids=["gamma-lut-6bit", "no-dither", "1bit", "translation"])
def test_calibrated_output_matches_the_reference(calibration):
    seq = sequence(rank=2)
    specs = [PanelSpec(name, (53, 37), 60, calibration.bits, calibration=calibration) for name in seq.names]
    prototype = Prototype(specs)
    flips, _, _ = run(prototype, seq, frames=2)
    assert_bit_exact(prototype, seq, flips)


def test_identity_calibration_round_trips_to_transmittance():
    """The observer's decoding of a scanned panel inverts the output up to the 8-bit step."""
    cal = PanelCalibration(lut=lut_from_gamma(2.2))
    image = RNG.integers(0, 65536, (16, 16, 3), dtype=np.uint16)
    shown = cal.transmittance(cal.scanout(image, (16, 16)), (16, 16))
    assert np.abs(shown - image / 65535).max() < 2.5 / 255 * 2.2  # a dither step, through the gamma slope


def test_falls_back_to_egl_without_osmesa(monkeypatch):
    monkeypatch.delenv("HWDISPLAY_GL", raising=False)
    real = ctypes.util.find_library
    monkeypatch.setattr(ctypes.util, "find_library", lambda name: None if name == "OSMesa" else real(name))
    seq = sequence(rank=1, shape=(8, 8))
    flips, _, backend = run(Prototype.virtual(seq.shapes), seq, frames=1)
    assert backend == "egl"
    assert_bit_exact(Prototype.virtual(seq.shapes), seq, flips)


def test_no_gl_at_all_is_a_clear_error(tmp_path):
    """Neither OSMesa (hidden from the library lookup) nor EGL (no vendor library): one line, status 1,
    before any output exists. In a fresh process, since EGL vendors load once per process."""
    code = (
        "import ctypes.util as u, sys; real = u.find_library\n"
        "u.find_library = lambda n: None if n == 'OSMesa' else real(n)\n"
        "from hwdisplay.drivers.panels import VirtualOutput\n"
        "from hwdisplay.drivers.prototype import Prototype\n"
        "from hwdisplay.errors import DeviceError\n"
        "try:\n"
        "    VirtualOutput(Prototype.virtual({'front': (8, 8)}), 2)\n"
        "except DeviceError as e:\n"
        "    print(e); sys.exit(1)\n"
    )
    env = {**os.environ, "__EGL_VENDOR_LIBRARY_FILENAMES": "/nonexistent/egl_vendor.json"}
    env.pop("HWDISPLAY_GL", None)
    done = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, cwd=tmp_path)
    assert done.returncode == 1, done.stderr
    assert "no OpenGL for the virtual panel" in done.stdout
    assert "libosmesa6" in done.stdout and "egl" in done.stdout


def test_panel_resolution_must_match_the_layers():
    seq = sequence(rank=1, shape=(8, 8))
    prototype = Prototype([PanelSpec("front", (9, 8)), PanelSpec("back", (8, 8))])
    with VirtualOutput(prototype, 2, VblankClock(60, realtime=False)) as out, \
            pytest.raises(InputError, match="'front' is 9x8 but the result's front layer is 8x8"):
        play(out, seq, 1)


def test_pause_holds_a_subframe_and_step_advances():
    seq = sequence(rank=3, shape=(8, 8))
    prototype = Prototype.virtual(seq.shapes)
    shown = []
    with VirtualOutput(prototype, 6, VblankClock(60, realtime=False)) as out:
        script = {1: "space", 4: "right", 6: "space", 12: "q"}

        def on_flip(flip):
            shown.append(flip.subframe)
            if flip.index in script:
                out.press(script[flip.index])

        record = play(out, seq, None, on_flip)
    # flips 0-1 run, paused from flip 2 holding subframe 2, one step at flip 5, resumed at flip 7
    assert shown[:13] == [0, 1, 2, 2, 2, 2, 0, 0, 1, 2, 0, 1, 2]
    assert record.summary()["frames"] == 13


def test_a_panel_larger_than_the_gl_limits_is_one_clear_error():
    """A panel wider than GL_MAX_TEXTURE_SIZE / GL_MAX_RENDERBUFFER_SIZE (16384 on llvmpipe): a DeviceError
    naming the panel and the limit, before anything is drawn (it was moderngl's 'framebuffer is not
    complete'); a panel at the limit's edge is fine."""
    from hwdisplay.drivers.gl import virtual_context

    gl = virtual_context()
    try:
        largest = min(int(gl.ctx.info["GL_MAX_TEXTURE_SIZE"]), int(gl.ctx.info["GL_MAX_RENDERBUFFER_SIZE"]))
    finally:
        gl.close()
    wide = Prototype([PanelSpec("front", (largest + 16, 2), 60)], name="wide")
    with pytest.raises(DeviceError, match=rf"panel 'front' is {largest + 16}x2: this OpenGL .* at most {largest}"):
        VirtualOutput(wide, 2)
    with VirtualOutput(Prototype([PanelSpec("front", (largest, 2), 60)], name="edge"), 2) as output:
        assert output.renderers()["front"].spec.width == largest


def test_hooks_run_once_right_after_each_flip_in_order_and_the_loop_closes_nothing():
    """The one output loop's hooks: a before-flip hook before every flip; ``call_on_flip`` (PsychoPy's
    ``callOnFlip``, the HDR latch) once, right after the next flip only; every ``on_flip`` hook once right after
    each flip, in the order registered, before the next bank's subframe is uploaded. A hook's error reaches
    the caller and leaves the output open: the loop closes nothing it did not open."""
    from hwdisplay.drivers.loop import OutputLoop, Subframes

    seq = sequence(frames=2, rank=2, shape=(8, 8))
    events: list[tuple] = []
    with VirtualOutput(Prototype.virtual(seq.shapes), 4, VblankClock(60, realtime=False), readback=False) as out:
        flip, upload = out.flip, out.upload

        def logged_flip():
            presented = flip()
            events.append(("flip", presented.timestamp))
            return presented

        def logged_upload(slot, key, images):
            events.append(("upload", slot, key))
            upload(slot, key, images)

        out.flip, out.upload = logged_flip, logged_upload
        loop = OutputLoop(out, Subframes(seq))
        loop.before_flip(lambda k, first: events.append(("before", k, first)))
        loop.on_flip(lambda r: events.append(("a", r.index, r.position, r.timestamp)))
        loop.on_flip(lambda r: events.append(("b", r.index)))
        loop.on_flip(lambda r: loop.call_on_flip(events.append, ("once", r.index + 1)) if r.index == 1 else None)
        loop.call_on_flip(events.append, ("once", 0))
        record = loop.run(4)
        t = record.timestamps
        assert t == [k / 60 for k in range(4)]
        expected = [("upload", 0, (0, 0)), ("upload", 1, (0, 1))]  # bank 0 before the first flip
        for k in range(4):
            expected += [("before", k, True), ("flip", t[k]), *([("once", k)] if k in (0, 2) else []),
                         ("a", k, k, t[k]), ("b", k)]
            if k + 2 < 4:  # the same subframe of the next frame, into the other bank
                expected.append(("upload", 2 + k, (1, k)))
        assert events == expected

        def fail(refresh):
            if refresh.index == 2:
                raise RuntimeError("hook failed at flip 2")

        failing = OutputLoop(out, Subframes(seq))
        failing.on_flip(fail)
        with pytest.raises(RuntimeError, match="flip 2"):
            failing.run(None)
        assert not out.closed and len(failing.record.timestamps) == 3
        assert len(play(out, seq, 1).timestamps) == 2  # the caller's output still plays
    assert out.closed
