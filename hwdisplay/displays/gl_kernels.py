"""The dual-layer multiplicative update (Eq. 9, with the temporal rows of Eq. 10) as a GLSL compute shader.

The GPU path of the dual-layer display (``kernels="gl"``, ``--kernels gl``), through moderngl on GL 4.3+: the
headless context of the virtual panel (:func:`hwdisplay.drivers.gl.virtual_context`, EGL first, llvmpipe here)
unless a caller hands in the context its panels already use. It is the numba kernel's algorithm
(:func:`hwdisplay.displays.kernels.dual_layer_step`): one invocation per touched pixel of the layer being
updated sums over that pixel's ray pairs (:class:`~hwdisplay.solvers.multiplicative.RayPairs`), a gather that
needs no atomics, and writes the pixel's new value. Both layers' touched pixels stay in GPU buffers across
the iterations of an update and are read back once at its end (:meth:`ComputeUpdate.run`), or stay there
from one solve to the next (:meth:`ComputeUpdate.bind`, :meth:`ComputeUpdate.iterate`: the solve on the
panels' own context, :mod:`hwdisplay.gl_show`). The arithmetic is float32.
"""

from __future__ import annotations

import contextlib
import ctypes
import ctypes.util

import numpy as np

from hwdisplay.errors import DeviceError

#: Invocations per work group (``local_size_x``).
GROUP = 64
#: The most work groups one dispatch may have along x (GL's guaranteed minimum of the limit).
_MAX_GROUPS = 65535

_SOURCE = """
layout(local_size_x = GROUP) in;
const int K = RANK * CHANNELS;
layout(std430, binding = 0) buffer Layer { float layer[]; };
layout(std430, binding = 1) readonly buffer Other { float other[]; };
layout(std430, binding = 2) readonly buffer Start { int start[]; };
layout(std430, binding = 3) readonly buffer Theirs { int theirs[]; };
layout(std430, binding = 4) readonly buffer Target { float target[]; };
layout(std430, binding = 5) readonly buffer Weight { float weight[]; };
layout(std430, binding = 6) readonly buffer Terms { float mixing[RANK * RANK]; float inverse_weight[K]; };
uniform int pixels;
uniform int first;
uniform float regularization;

void main() {
    int p = first + int(gl_GlobalInvocationID.x);
    if (p >= pixels) return;
    float numerator[K];
    float denominator[K];
    float seen[K];
    for (int j = 0; j < K; ++j) { numerator[j] = 0.0; denominator[j] = 0.0; }
    for (int r = start[p]; r < start[p + 1]; ++r) {
        int q = theirs[r];
        float w = weight[r];
        for (int j = 0; j < K; ++j) seen[j] = layer[p * K + j] * other[q * K + j];
        for (int m = 0; m < RANK; ++m) {
            for (int c = 0; c < CHANNELS; ++c) {
                float estimate = 0.0;
                for (int n = 0; n < RANK; ++n) estimate += mixing[n * RANK + m] * seen[n * CHANNELS + c];
                int j = m * CHANNELS + c;
                float g = other[q * K + j];
                denominator[j] += w * estimate * g;
                numerator[j] += target[r * COLUMNS + (COLUMNS == K ? j : c)] * g;
            }
        }
    }
    for (int j = 0; j < K; ++j) {
        float value = layer[p * K + j];
        float below = denominator[j] + regularization * value * inverse_weight[j];
        float ratio = below > 1e-12 ? numerator[j] / below : 1.0;
        layer[p * K + j] = clamp(value * ratio, 0.0, 1.0);
    }
}
"""

_context = None


def _leave_egl_current() -> None:
    """Make no EGL context current on this thread. libglvnd lets a thread have only one window system's
    context current: an idle EGL one left current makes a live panel's ``glXMakeCurrent`` fail (BadAccess,
    and Xlib exits the process)."""
    egl = ctypes.CDLL(ctypes.util.find_library("EGL") or "libEGL.so.1")
    egl.eglGetCurrentDisplay.restype = ctypes.c_void_p
    egl.eglMakeCurrent.argtypes = [ctypes.c_void_p] * 4
    display = egl.eglGetCurrentDisplay()
    if display:
        egl.eglMakeCurrent(display, None, None, None)


def context():
    """The process's headless GL context for the solver (made on first use), as a moderngl context, current
    only while :class:`ComputeUpdate` works in it (``with``).

    Raises
    ------
    DeviceError
        Where no GL 4.3 context can be made (the message names what is missing).
    """
    global _context
    if _context is None:
        from hwdisplay.drivers.gl import virtual_context

        made = virtual_context(order=("egl", "osmesa"))  # kept for the process: not on GLFW where EGL works
        if made.ctx.version_code < 430:
            made.close()
            raise DeviceError(f"kernels gl needs OpenGL 4.3 compute shaders, {made.backend} gives "
                              f"{made.ctx.info['GL_VERSION']}", field="kernels")
        if made.backend == "egl":
            _leave_egl_current()
        _context = made.ctx
    return _context


#: Renderers that rasterise on the CPU cores (Mesa's software drivers), not on a GPU.
SOFTWARE_RENDERERS = ("llvmpipe", "softpipe", "swrast", "lavapipe")


def device() -> tuple[str, bool]:
    """The renderer of :func:`context` (``GL_RENDERER``) and whether it is a GPU: ``False`` for Mesa's
    software rasterisers (:data:`SOFTWARE_RENDERERS`, llvmpipe where no GPU is), which run the shaders on
    the CPU cores."""
    with context() as ctx:  # current only while used
        renderer = str(ctx.info["GL_RENDERER"])
    return renderer, not any(name in renderer.lower() for name in SOFTWARE_RENDERERS)


class ComputeUpdate:
    """Runs :data:`_SOURCE` for one display configuration (rank, channels, still or temporal target).

    Parameters
    ----------
    ctx
        The moderngl context (GL 4.3+); by default :func:`context`.
    """

    def __init__(self, rank: int, channels: int, columns: int, ctx=None) -> None:
        self.ctx = ctx or context()
        #: Ours current while we work in it (and no longer); a caller's context is the caller's to make current.
        self._current = (lambda: self.ctx) if ctx is None else contextlib.nullcontext
        header = f"#version 430\n#define GROUP {GROUP}\n#define RANK {rank}\n#define CHANNELS {channels}\n"
        with self._current():
            self.program = self.ctx.compute_shader(header + f"#define COLUMNS {columns}\n" + _SOURCE)

    def run(self, front: np.ndarray, back: np.ndarray, steps, mixing: np.ndarray, inverse_weight: np.ndarray,
            regularization: float, iterations: int) -> None:
        """``iterations`` updates of both layers (touched pixels ``front``, ``back``, ``(pixels, k)`` float32,
        updated in place), each layer step over ``steps[0]`` (front) and ``steps[1]`` (back): ``(start,
        theirs, target, weight)`` of :class:`~hwdisplay.solvers.multiplicative.PairGroups` with the pairs'
        weighted targets in its order."""
        with self._current():
            resident = self.bind(front, back, steps, mixing, inverse_weight)
            try:
                self.iterate(resident, regularization, iterations)
                front[:], back[:] = resident.read(0, front.shape), resident.read(1, back.shape)
            finally:
                resident.release()

    def bind(self, front: np.ndarray, back: np.ndarray, steps, mixing: np.ndarray,
             inverse_weight: np.ndarray) -> Resident:
        """The arrays of :meth:`run` in GPU buffers of this context (current), for :meth:`iterate`."""
        resident = Resident(self.ctx)
        resident.layers = [resident.buffer(front, np.float32), resident.buffer(back, np.float32)]
        resident.sizes = (front.shape[0], back.shape[0])
        resident.terms = resident.buffer(np.concatenate([mixing.ravel(), inverse_weight]), np.float32)
        resident.steps = [[resident.buffer(a, dtype) for a, dtype in zip(step, _STEP_TYPES, strict=True)]
                          for step in steps]
        return resident

    def iterate(self, resident: Resident, regularization: float, iterations: int) -> None:
        """``iterations`` updates of both layers held in ``resident``, which stay on the GPU (context current)."""
        self.program["regularization"] = float(regularization)
        layers, sizes = resident.layers, resident.sizes
        for _ in range(iterations):
            for mine, other in ((0, 1), (1, 0)):
                layers[mine].bind_to_storage_buffer(0)
                layers[other].bind_to_storage_buffer(1)
                for binding, made in enumerate(resident.steps[mine], start=2):
                    made.bind_to_storage_buffer(binding)
                resident.terms.bind_to_storage_buffer(6)
                self.program["pixels"] = sizes[mine]
                dispatch(self.program, sizes[mine])
                self.ctx.memory_barrier()


def dispatch(program, invocations: int) -> None:
    """Run compute ``program`` (``local_size_x = GROUP``, a ``first`` uniform: its first invocation's number)
    over ``invocations`` invocations, in dispatches of at most :data:`_MAX_GROUPS` groups."""
    for first in range(0, invocations, GROUP * _MAX_GROUPS):
        program["first"] = first
        program.run(min(_MAX_GROUPS, -(-(invocations - first) // GROUP)))


#: The element types of a layer step's arrays ``(start, theirs, target, weight)``.
_STEP_TYPES = (np.int32, np.int32, np.float32, np.float32)


class Resident:
    """The GPU buffers of one sample set's update (:meth:`ComputeUpdate.bind`): ``layers`` (front, back:
    touched pixels, ``(pixels, k)`` float32), ``sizes`` (their pixel counts), ``terms`` (mixing and inverse
    weights), ``steps`` (per layer, the buffers of ``(start, theirs, target, weight)``)."""

    def __init__(self, ctx) -> None:
        self.ctx = ctx
        self.made: list = []
        self.layers: list = []
        self.sizes: tuple[int, int] = (0, 0)
        self.terms = None
        self.steps: list[list] = []

    def buffer(self, array: np.ndarray, dtype) -> object:
        """A buffer of ``array`` as ``dtype`` (at least 4 bytes), released with the others."""
        made = self.ctx.buffer(np.ascontiguousarray(array, dtype=dtype).tobytes() or b"\0" * 4)
        self.made.append(made)
        return made

    def write_targets(self, targets) -> None:
        """New weighted pair targets (one per layer step, in its order): the next frame of a warm re-solve."""
        for step, target in zip(self.steps, targets, strict=True):
            step[2].write(np.ascontiguousarray(target, dtype=np.float32).tobytes())

    def read(self, layer: int, shape: tuple[int, ...]) -> np.ndarray:
        """Layer ``layer``'s touched pixels read back to the CPU, ``shape`` float32."""
        return np.frombuffer(self.layers[layer].read(), dtype=np.float32).reshape(shape)

    def release(self) -> None:
        """Free the buffers."""
        for made in self.made:
            made.release()
        self.made = []
