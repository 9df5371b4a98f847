"""A dual-layer display re-solved on the GPU that drives its panels, its layers shown without a CPU round trip.

A live prototype re-synthesizes on its own GPU (issue 21, the GPU path): :class:`PanelSolve` runs the
dual-layer update of Eq. 9 (:class:`~hwdisplay.displays.gl_kernels.ComputeUpdate`) on the GL context of a
panel output (the :class:`~hwdisplay.drivers.panels.VirtualOutput`, or a
:class:`~hwdisplay.drivers.panels.LiveOutput`'s window), keeps both layers in that context's buffers from
one frame's solve to the next (each frame starts from the last: a warm start), and turns them into the
panels' subframes on the GPU:

1. a compute pass scatters the solved pixels (those the sample set touches) into the whole layer;
2. a second quantises subframe m of a layer to the panels' 16-bit levels as
   :meth:`~hwdisplay.drivers.sequence.SubframeSequence.from_transmittance` does (``rint(clip(v, 0, 1) ·
   65535)`` in float32, ``roundEven``; a grey layer repeated on R, G and B), two levels to a ``uint``, in
   the panel image's order (rows from the top, RGB);
3. a buffer→texture copy (a pixel-unpack transfer inside GL) puts them into the panel's texture slot, which
   the panel shader (``shaders/panel.frag``: warp, LUT, dither) draws as it draws uploaded subframes.

Nothing is read back on this path (:meth:`PanelSolve.read` is the one read-back, for saving a result). A
panel on another context than the solve's (a ``windows`` layout's other windows; their contexts share
nothing) gets its layer through the CPU: the layer is read back once per frame for it.
"""

from __future__ import annotations

import numpy as np

from hwdisplay.displays.dual_layer import DualLayerDisplay
from hwdisplay.displays.gl_kernels import GROUP, ComputeUpdate, dispatch
from hwdisplay.errors import DeviceError, InputError

#: The layer of a dual-layer display each panel shows, by panel name.
LAYERS = {"front": 0, "back": 1}

_SCATTER = """
layout(local_size_x = GROUP) in;
layout(std430, binding = 0) writeonly buffer Whole { float whole[]; };
layout(std430, binding = 1) readonly buffer Touched { float touched[]; };
layout(std430, binding = 2) readonly buffer Pixel { int pixel[]; };
uniform int count;
uniform int first;

void main() {
    int t = first + int(gl_GlobalInvocationID.x);
    if (t >= count) return;
    for (int j = 0; j < K; ++j) whole[pixel[t] * K + j] = touched[t * K + j];
}
"""

_PACK = """
layout(local_size_x = GROUP) in;
layout(std430, binding = 0) readonly buffer Whole { float whole[]; };
layout(std430, binding = 1) writeonly buffer Levels { uint levels[]; };
uniform int count;
uniform int first;
uniform int subframe;

uint level(int e) {  // level e of the panel image (pixel e / 3, channel e % 3): SubframeSequence.from_transmittance
    if (e >= 3 * count) return 0u;
    float v = clamp(whole[(e / 3) * K + subframe * CHANNELS + (CHANNELS == 1 ? 0 : e % 3)], 0.0, 1.0);
    return uint(roundEven(v * 65535.0));
}

void main() {
    int i = first + int(gl_GlobalInvocationID.x);
    if (2 * i >= 3 * count) return;
    levels[i] = level(2 * i) | (level(2 * i + 1) << 16);
}
"""


def _program(ctx, source: str, rank: int, channels: int):
    header = (f"#version 430\n#define GROUP {GROUP}\n#define RANK {rank}\n#define CHANNELS {channels}\n"
              f"#define K {rank * channels}\n")
    return ctx.compute_shader(header + source)


def _surface_of(output) -> object:
    """The output's surface (context) that draws the most panels: where the solve runs."""
    return max(output.surfaces, key=lambda surface: len(surface.targets))


class PanelSolve:
    """A dual-layer display solved on a panel output's GL context and shown from there (module docstring).

    Parameters
    ----------
    display
        A :class:`~hwdisplay.displays.dual_layer.DualLayerDisplay` on ``kernels="gl"``, still frames (no
        temporal model, no prior); its layers are the warm start of the first solve.
    output
        A :class:`~hwdisplay.drivers.panels.PanelOutput` whose panels ``front`` and ``back`` have the
        layers' resolution, with at least M texture slots (2 M: frames alternate between two banks).
    index, weights
        The sample set every frame solves on (default: every ray of the lattice) and its weights.
    """

    def __init__(self, display, output, index: np.ndarray | None = None, weights: np.ndarray | None = None) -> None:
        if not isinstance(display, DualLayerDisplay) or display.kernels != "gl":
            raise InputError("solving on the panels' GPU takes a dual-layer display on kernels gl", field="kernels")
        hl, wl = display.layer_shape
        output.prototype.check_layers({name: (hl, wl) for name in LAYERS})
        if output.slots < display.rank:
            raise InputError(f"the panel output holds {output.slots} subframes, the display shows {display.rank}")
        self.display, self.output = display, output
        self.surface = _surface_of(output)
        self.surface.current()
        #: The context the solve, the layers and the panels' textures share.
        self.ctx = self.surface.ctx
        if self.ctx.version_code < 430:
            raise DeviceError(f"solving on the panels needs OpenGL 4.3 compute shaders, the panels' context gives "
                              f"{self.ctx.info['GL_VERSION']}", field="kernels")
        self.solver = display.default_solver().set_samples(
            np.arange(display.lattice.size) if index is None else index, None, weights)
        self.frames = 0
        self._compute: ComputeUpdate | None = None
        self._resident = None
        rank, channels = display.rank, display.lattice.channels
        self._scatter = _program(self.ctx, _SCATTER, rank, channels)
        self._pack = _program(self.ctx, _PACK, rank, channels)
        design = self.solver.design
        self._whole = [self.ctx.buffer(np.ascontiguousarray(layer, dtype=np.float32).tobytes())
                       for layer in (display.front, display.back)]
        self._pixels = [self.ctx.buffer(np.ascontiguousarray(p, dtype=np.int32).tobytes() or b"\0" * 4)
                        for p in (design.front, design.back)]
        self._levels = [self.ctx.buffer(reserve=4 * (-(-3 * hl * wl // 2))) for _ in range(rank)]

    def solve(self, target: np.ndarray, iterations: int = 1) -> None:
        """``iterations`` updates of Eq. 9 towards ``target`` (the sample set's radiance, ``(rays, channels)``),
        from the layers on the GPU (the last frame's, or the display's for the first); nothing is read back."""
        self.surface.current()
        steps, mixing, inverse_weight, columns = self.solver.gl_problem(target)
        if self._resident is None:
            d, design = self.display, self.solver.design
            k = d.rank * d.lattice.channels
            self._compute = ComputeUpdate(d.rank, d.lattice.channels, columns, ctx=self.ctx)
            self._resident = self._compute.bind(d.front[design.front].reshape(-1, k),
                                                d.back[design.back].reshape(-1, k), steps, mixing, inverse_weight)
        else:
            self._resident.write_targets([step[2] for step in steps])
        self._compute.iterate(self._resident, self.display.regularization, iterations)
        for layer in (0, 1):  # the solved pixels into the whole layers
            self._resident.layers[layer].bind_to_storage_buffer(1)
            self._whole[layer].bind_to_storage_buffer(0)
            self._pixels[layer].bind_to_storage_buffer(2)
            self._scatter["count"] = self._resident.sizes[layer]
            dispatch(self._scatter, self._resident.sizes[layer])
        self.ctx.memory_barrier()
        self.frames += 1

    def upload(self, bank: int = 0) -> list[int]:
        """Subframe m of each layer into texture slot ``bank · M + m`` of its panel (on the GPU where the panel
        is on the solve's context, else through the CPU); returns the slots."""
        rank = self.display.rank
        slots = [bank * rank + m for m in range(rank)]
        keys = [("panel solve", id(self), self.frames, m) for m in range(rank)]
        for surface in self.output.surfaces:
            names = [t.renderer.spec.name for t in surface.targets]
            images = {} if surface is self.surface else {name: self._cpu_subframes(LAYERS[name]) for name in names}
            surface.current()
            for t in surface.targets:
                renderer, layer = t.renderer, LAYERS[t.renderer.spec.name]
                for m, slot in enumerate(slots):
                    if surface is self.surface:
                        self._copy(layer, m, renderer, slot)
                        renderer.resident[slot] = keys[m]
                    else:
                        renderer.upload(slot, keys[m], images[renderer.spec.name][m])
        self.surface.current()
        return slots

    def _copy(self, layer: int, m: int, renderer, slot: int) -> None:
        """Quantise subframe ``m`` of ``layer`` into a levels buffer and copy it into ``renderer``'s ``slot``."""
        w, h = renderer.spec.resolution
        self._whole[layer].bind_to_storage_buffer(0)
        self._levels[m].bind_to_storage_buffer(1)
        self._pack["subframe"], self._pack["count"] = m, w * h
        dispatch(self._pack, -(-3 * w * h // 2))
        self.ctx.memory_barrier()
        renderer.texture.write(self._levels[m], viewport=(0, 0, slot, w, h, 1))

    def _cpu_subframes(self, layer: int) -> np.ndarray:
        """The M subframes of ``layer`` read back and quantised on the CPU, ``(M, h, w, 3)`` uint16 (for a panel
        on another context; leaves the solve's context current)."""
        self.surface.current()
        hl, wl = self.display.layer_shape
        whole = np.frombuffer(self._whole[layer].read(), dtype=np.float32).reshape(hl, wl, self.display.rank, -1)
        image = np.broadcast_to(np.moveaxis(whole, 2, 0), (self.display.rank, hl, wl, 3))  # grey on R, G and B
        return np.rint(np.clip(image, 0, 1) * 65535).astype(np.uint16)

    def show(self, target: np.ndarray, iterations: int = 1) -> list:
        """Re-solve towards ``target`` from a warm start (:meth:`solve`), upload (:meth:`upload`, the banks
        alternating) and present the M subframes on every panel (one flip each); returns the
        :class:`~hwdisplay.drivers.panels.Presented` of each flip."""
        self.solve(target, iterations)
        slots = self.upload((self.frames - 1) % max(1, self.output.slots // self.display.rank))
        presented = []
        for slot in slots:
            self.output.show(slot)
            presented.append(self.output.flip())
        return presented

    def read(self) -> None:
        """The layers on the GPU read back into the display's ``front`` and ``back`` (to save or judge them)."""
        self.surface.current()
        d = self.display
        for layer, whole in zip((d.front, d.back), self._whole, strict=True):
            layer[:] = np.frombuffer(whole.read(), dtype=np.float32).reshape(layer.shape)

    def close(self) -> None:
        """Free the GPU buffers and programs (before the output closes); safe to call twice."""
        if self._pack is None:
            return
        self.surface.current()
        if self._resident is not None:
            self._resident.release()
            self._compute.program.release()
        for made in (*self._whole, *self._pixels, *self._levels, self._scatter, self._pack):
            made.release()
        self._resident = self._scatter = self._pack = None

    def __enter__(self) -> PanelSolve:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
