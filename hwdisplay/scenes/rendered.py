"""Physically based targets: a Mitsuba 3 scene rendered ray by ray behind the renderer protocol (issue 19).

The paper rendered its targets with PBRT and saved most of the rays; here the modern PBRT, Mitsuba 3, renders
exactly the rays the sampler asks for. ``--scene PATH.xml`` opens a Mitsuba scene file, ``builtin:cornell``
Mitsuba's own ``cornell_box()`` description (nothing downloaded); both take ``?key=value`` options
(:data:`OPTIONS`).

Geometry (the layout of the HCI benchmark): the views sit on a plane through the scene's first sensor, one view
step apart by ``baseline`` scene units along the sensor's right and down axes (view row ``vy`` grows downwards,
like pixel rows), and look through sheared frusta that all frame the same rectangle of the display plane,
``focus`` scene units in front of them: ``fov`` degrees wide as seen from the central view, ``height/width``
as tall. The ray of lattice point ``(vy, vx, y, x)`` leaves the centre of projection of its view and passes
through pixel ``(y, x)`` of that rectangle, so a point at depth ``z`` has the disparity of the lattice,
``d = baseline · width · (1/z - 1/focus) / (2 tan(fov/2))`` pixels per view step (0 on the display plane,
positive in front of it, ``x + d·ν`` in every view, see :mod:`hwdisplay.rays`).

Rendering: each ray is the mean of ``spp`` samples, each a ray through a uniformly jittered point of the
pixel's footprint on the display plane, traced by the scene's own integrator
(``SamplingIntegrator.sample`` on one batch of rays per call). Seeding is counter-based, so a ray's radiance
is a function of its index alone, whichever batch and lane it is traced in: sample ``j`` of ray ``r`` draws
every random number (the jitter first, then the integrator's) from its own PCG32 stream, with state
``s = mix(mix(r ⊕ mix(seed)) + j·φ)`` and increment ``2·mix(s) + 1`` (``mix`` the SplitMix64 finaliser, a
bijection of 64-bit words, ``φ`` the golden-ratio constant), handed to the integrator through
:class:`_StreamSampler`, a Mitsuba ``Sampler`` that draws from these per-lane streams (Mitsuba's own samplers
seed lanes by their position in the wavefront, which would tie a ray's noise to its batch).

Set-up (:mod:`hwdisplay.scenes.mitsuba_backend`): the CUDA variant where a CUDA device works, else the LLVM one
on a ``libLLVM`` 16 or newer found in the usual library folders; a backend that cannot load is a one-line
:class:`~hwdisplay.errors.DeviceError` naming what to install.

A scene is rebuilt in another process from its specification alone (``open_scene(scene.name)``; a relative
path resolves against that process's working directory) and renders the same radiance there.
"""

from __future__ import annotations

import re
from pathlib import Path
from types import ModuleType

import numpy as np

from hwdisplay.rays import RayLattice
from hwdisplay.scenes.base import Scene, scene_error
from hwdisplay.scenes.mitsuba_backend import load_backend

#: Options of a Mitsuba scene: name -> (type, default, meaning). ``None`` defaults come from the scene.
OPTIONS = {
    "views_y": (int, 5, "views vertically"),
    "views_x": (int, 5, "views horizontally"),
    "height": (int, None, "pixels per view vertically (default: width times the sensor film's aspect)"),
    "width": (int, 32, "pixels per view horizontally"),
    "spp": (int, 16, "samples per ray"),
    "fov": (float, None, "horizontal field of view of the central view in degrees (default: the sensor's, else 40)"),
    "baseline": (float, None, "scene units between neighbouring views (default: focus / 100)"),
    "focus": (float, None, "distance of the display plane from the views' plane in scene units (default: the median "
                           "first-hit depth of the central view)"),
    "seed": (int, 0, "seed of the rays' random streams"),
    "view_slope": (float, None, "baseline / focus, the slope between neighbouring views (set by --prototype)"),
}
#: The most samples per ray (a ray's samples are traced in one kernel launch).
MAX_SPP = 1 << 16
#: Samples traced per kernel launch at most (Mitsuba takes 2^32; this bounds the memory of a launch).
MAX_LANES = 1 << 20
#: Rays per axis of the pixel grid, and views per axis, of the sample that finds the focus and depth range.
DEPTH_GRID, DEPTH_VIEWS = 16, 3
#: The percentiles of the sampled disparities taken as the depth range's ends, so that the odd ray slipping
#: through a seam between two surfaces (a miss: infinitely far) does not set it.
DEPTH_PERCENTILE = 1.0
#: The field of view of a scene whose sensor says none, and the narrowest taken, in degrees.
DEFAULT_FOV, MIN_FOV = 40.0, 0.01
#: The range of ``baseline`` and ``focus``, scene units.
LENGTHS = (1e-6, 1e6)
#: The largest disparity magnitude, pixels per view step, the geometry may give the layers (as for the
#: built-in scenes' depths: beyond it spreading layers over the range overflows).
MAX_DISPARITY = 1e6
_GOLDEN = np.uint64(0x9E3779B97F4A7C15)


def _mix(z: np.ndarray) -> np.ndarray:
    """The SplitMix64 finaliser, a bijection of ``uint64`` words (Steele et al. 2014)."""
    z = z.astype(np.uint64, copy=True)
    z ^= z >> np.uint64(30)
    z *= np.uint64(0xBF58476D1CE4E5B9)
    z ^= z >> np.uint64(27)
    z *= np.uint64(0x94D049BB133111EB)
    z ^= z >> np.uint64(31)
    return z  # uint64 arithmetic wraps modulo 2^64


def ray_streams(index: np.ndarray, spp: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """PCG32 ``(initstate, initseq)`` of every sample of rays ``index``, ray-major (``index.size * spp``):
    ``s = mix(mix(r ⊕ mix(seed)) + j·φ)``, ``mix(s)`` for sample ``j`` of ray ``r``; a function of ``(r, j,
    seed)`` alone, distinct for distinct rays and samples (``mix`` is a bijection)."""
    ray = _mix(np.asarray(index, dtype=np.uint64) ^ _mix(np.array([seed], dtype=np.uint64)))
    state = _mix(ray[:, None] + np.arange(spp, dtype=np.uint64)[None, :] * _GOLDEN).ravel()
    return state, _mix(state)


def _aligned(values: np.ndarray, dtype: type) -> np.ndarray:
    """A contiguous copy at a 64-byte boundary: Dr.Jit reads NumPy memory in place and compiles the alignment
    into the kernel, so unaligned inputs would miss its kernel cache on every call."""
    values = np.asarray(values, dtype=dtype).ravel()
    buffer = np.empty(values.nbytes + 64, dtype=np.uint8)
    start = -buffer.ctypes.data % 64
    out = buffer[start:start + values.nbytes].view(dtype)
    out[:] = values
    return out


def _stream_sampler(mi: ModuleType, dr: ModuleType):
    """A Mitsuba ``Sampler`` drawing each lane's numbers from its own PCG32 stream (:func:`ray_streams`).
    One instance serves every batch: a new sampler per call would recompile the integrator's kernel."""

    class StreamSampler(mi.Sampler):
        def __init__(self, props=None):
            super().__init__(props if props is not None else mi.Properties())
            self.rng = mi.PCG32()

        def reset(self, state, seq) -> None:
            """Give lane ``i`` the stream ``(state[i], seq[i])`` (Dr.Jit ``UInt64`` arrays)."""
            self.rng = mi.PCG32(dr.width(state))
            self.rng.seed(state, seq)  # unlike the constructor, seed() adds no lane offset

        def next_1d(self, active=True):
            return self.rng.next_float32(active) if dr.is_array_v(active) else self.rng.next_float32()

        def next_2d(self, active=True):
            return mi.Point2f(self.next_1d(active), self.next_1d(active))

        def schedule_state(self):
            dr.schedule(self.rng.state, self.rng.inc)

        def clone(self):
            copy = StreamSampler()
            copy.rng = mi.PCG32(self.rng)
            return copy

        def fork(self):
            return StreamSampler()

    return StreamSampler()


def _parse(options: dict[str, str], spec: str) -> dict[str, float | int | None]:
    """The options of :data:`OPTIONS` parsed and checked, defaults ``None`` where the scene decides."""
    values: dict[str, float | int | None] = {key: default for key, (_, default, _) in OPTIONS.items()}
    for key, text in options.items():
        if key not in OPTIONS:
            raise scene_error(spec, f"unknown option {key!r} for a Mitsuba scene (accepted: "
                                    f"{', '.join(OPTIONS)})")
        kind = OPTIONS[key][0]
        try:
            value = kind(text)
        except ValueError:
            raise scene_error(spec, f"option {key}={text!r} is not a valid {kind.__name__}") from None
        if key == "seed" and not 0 <= value < 2**64:
            raise scene_error(spec, f"option seed must be in [0, 2^64), got {value}")
        if kind is int and key != "seed" and value < 1:
            raise scene_error(spec, f"option {key} must be a positive integer, got {value}")
        if kind is float and key != "fov" and not LENGTHS[0] <= value <= LENGTHS[1]:
            raise scene_error(spec, f"option {key} must be in [{LENGTHS[0]:g}, {LENGTHS[1]:g}] scene units, "
                                    f"got {text!r}")
        values[key] = value
    if values["spp"] > MAX_SPP:
        raise scene_error(spec, f"option spp={values['spp']} is above the {MAX_SPP} samples per ray taken")
    if values["baseline"] is not None and values["view_slope"] is not None:
        raise scene_error(spec, "options baseline and view_slope both set the views' spacing: give one")
    if values["fov"] is not None and not MIN_FOV <= values["fov"] < 180:  # NaN too
        raise scene_error(spec, f"option fov must be at least {MIN_FOV:g} and below 180 degrees, got "
                                f"{values['fov']:g}")
    return values


def _load(mi: ModuleType, path: str, spec: str):
    """The Mitsuba scene of ``path`` (``builtin:cornell``: ``mi.cornell_box()``), load errors as one line."""
    if path == "builtin:cornell":
        return mi.load_dict(mi.cornell_box())
    if not Path(path).is_file():
        raise scene_error(spec, "no such scene file")
    try:
        return mi.load_file(path)
    except (RuntimeError, ValueError) as error:  # Mitsuba names the file, line and plugin; drop its source locations
        message = " ".join(re.sub(r"\[[\w.]+:\d+\]\s*", "", str(error)).split())
        raise scene_error(spec, f"Mitsuba cannot load it: {message}") from None


class RenderedScene(Scene):
    """A Mitsuba 3 scene rendered per ray on the lattice of a plane of sheared views (module docstring).

    Parameters
    ----------
    mi_scene
        The loaded Mitsuba scene (its first sensor places the central view).
    lattice
        The ray lattice to render (RGB, one frame).
    name
        The scene specification.
    spp
        Samples per ray.
    fov
        Horizontal field of view of the central view in degrees; ``None``: the sensor's (else 40).
    baseline
        Scene units per view step; ``None``: ``focus · view_slope`` (``focus / 100`` without it).
    focus
        Distance of the display plane; ``None``: the median first-hit depth of a grid of central rays (1 where
        they hit nothing).
    seed
        Seed of the rays' random streams (:func:`ray_streams`).
    view_slope
        ``baseline / focus`` where ``baseline`` is ``None`` (``None``: 1/100).

    Attributes
    ----------
    samples_traced : int
        Samples traced for the rays :meth:`render` rendered (``rays_rendered * spp``).
    reference_cache : RayStore
        Rays :meth:`reference` rendered beyond the render cache (uncounted), so evaluating twice renders once.
    """

    def __init__(self, mi_scene, lattice: RayLattice, name: str, spp: int = 16, fov: float | None = None,
                 baseline: float | None = None, focus: float | None = None, seed: int = 0,
                 view_slope: float | None = None) -> None:
        super().__init__(lattice, name)
        self._mi, self._dr, self.variant = load_backend()
        self._scene = mi_scene
        self._integrator = mi_scene.integrator()
        self._sampler = _stream_sampler(self._mi, self._dr)
        self.spp, self.seed = int(spp), int(seed)
        self.reference_cache = type(self.cache)(lattice.channels)
        sensor = mi_scene.sensors()[0]
        frame = np.asarray(sensor.world_transform().matrix, dtype=np.float64).reshape(4, 4)
        # a Mitsuba camera looks along +z with +x to the left of the image and +y up
        self.position = frame[:3, 3]
        self.right, self.up, self.forward = (v / np.linalg.norm(v) for v in (-frame[:3, 0], frame[:3, 1], frame[:3, 2]))
        params = self._mi.traverse(sensor)
        sensor_fov = float(np.ravel(params["x_fov"])[0]) if "x_fov" in params else DEFAULT_FOV
        self.fov = float(fov) if fov is not None else sensor_fov
        self._tan = np.tan(np.radians(self.fov) / 2)
        self.focus, self.baseline = float(focus) if focus is not None else 1.0, 0.0
        if focus is None:  # seen from the sensor itself: the central view's rays do not depend on the focus
            depths = self._first_hit_depths(self._depth_sample(central=True))
            hit = np.isfinite(depths)
            self.focus = float(np.median(depths[hit])) if hit.any() else 1.0
        self.baseline = float(baseline) if baseline is not None else self.focus * (view_slope or 0.01)
        sample = self._depth_sample(central=False)
        disparity = self.disparity(self._first_hit_depths(sample))
        far, near = np.percentile(disparity, [DEPTH_PERCENTILE, 100 - DEPTH_PERCENTILE])
        worst = float(np.max(np.abs([near, far])))
        if not worst <= MAX_DISPARITY:
            raise scene_error(name, f"baseline {self.baseline:g}, focus {self.focus:g} and fov {self.fov:g} "
                                    f"give disparities up to {worst:g} px per view step, beyond ±{MAX_DISPARITY:g}")
        self._depths = (float(near), float(far))
        self.metadata = {"renderer": f"Mitsuba {self._mi.__version__}", "variant": self.variant, "spp": self.spp,
                         "fov_deg": self.fov, "focus": self.focus, "baseline": self.baseline, "seed": self.seed,
                         "depth_range": list(self._depths), "depth_range_rays": int(sample.size),
                         "samples_traced": 0}

    @property
    def samples_traced(self) -> int:
        """Samples traced for the rays rendered through :meth:`render`."""
        return self.rays_rendered * self.spp

    @property
    def pixel_pitch(self) -> float:
        """Width of a pixel's footprint on the display plane, scene units."""
        return 2 * self.focus * self._tan / self.lattice.width

    def disparity(self, depth: np.ndarray) -> np.ndarray:
        """Disparity in pixels per view step of points ``depth`` scene units in front of the views' plane
        (``inf``: at infinity)."""
        return self.baseline * self.lattice.width * (1 / np.asarray(depth) - 1 / self.focus) / (2 * self._tan)

    def _depth_sample(self, central: bool) -> np.ndarray:
        """Ray indices of a regular grid of pixels in the central view, or in the corner, edge and central
        views (:data:`DEPTH_VIEWS` per axis)."""
        lat = self.lattice
        ys = np.unique(np.linspace(0, lat.height - 1, DEPTH_GRID).round().astype(np.int64))
        xs = np.unique(np.linspace(0, lat.width - 1, DEPTH_GRID).round().astype(np.int64))
        vys = [(lat.views_y - 1) // 2] if central else np.unique(np.linspace(0, lat.views_y - 1, DEPTH_VIEWS).round())
        vxs = [(lat.views_x - 1) // 2] if central else np.unique(np.linspace(0, lat.views_x - 1, DEPTH_VIEWS).round())
        vy, vx, y, x = np.meshgrid(vys, vxs, ys, xs, indexing="ij")
        return lat.index(0, vy.ravel(), vx.ravel(), y.ravel(), x.ravel())

    def _rays(self, index: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(origin, corner)`` of rays, each ``(n, 3)``: the view's centre of projection and the top-left
        corner of the pixel's footprint on the display plane."""
        lat = self.lattice
        _, vy, vx, y, x = lat.coords(index)
        nu_y, nu_x = lat.view_offsets(vy, vx)
        origin = self.position + self.baseline * (nu_x[:, None] * self.right - nu_y[:, None] * self.up)
        centre = self.position + self.focus * self.forward
        corner = (centre + ((x - lat.width / 2) * self.pixel_pitch)[:, None] * self.right
                  - ((y - lat.height / 2) * self.pixel_pitch)[:, None] * self.up)
        return origin, corner

    def _vectors(self, values: np.ndarray):
        """``(n, 3)`` NumPy rows as a Dr.Jit ``Vector3f``."""
        return self._mi.Vector3f(*(self._mi.Float(_aligned(values[:, k], np.float32)) for k in range(3)))

    def _first_hit_depths(self, index: np.ndarray) -> np.ndarray:
        """Depth along the view direction of the first surface each ray meets through its pixel's centre
        (``inf`` where it meets none), from ``scene.ray_intersect``."""
        origin, corner = self._rays(index)
        direction = corner + 0.5 * self.pixel_pitch * (self.right - self.up) - origin
        direction /= np.linalg.norm(direction, axis=1, keepdims=True)
        ray = self._mi.Ray3f(self._mi.Point3f(self._vectors(origin)), self._vectors(direction))
        hit = self._scene.ray_intersect(ray)
        distance = np.array(self._dr.select(hit.is_valid(), hit.t, self._dr.inf), dtype=np.float64)
        return distance * (direction @ self.forward)

    def _radiance(self, index: np.ndarray) -> np.ndarray:
        """Mean radiance of ``spp`` jittered samples per ray, traced in launches of :data:`MAX_LANES`."""
        per_launch = max(1, MAX_LANES // self.spp)
        out = np.empty((index.size, 3), dtype=np.float32)
        for start in range(0, index.size, per_launch):
            part = index[start:start + per_launch]
            out[start:start + part.size] = self._trace(part)
        return out

    def _trace(self, index: np.ndarray) -> np.ndarray:
        """One launch: every sample of rays ``index`` through the integrator, averaged per ray."""
        mi, dr = self._mi, self._dr
        origin, corner = self._rays(index)
        state, seq = ray_streams(index, self.spp, self.seed)
        self._sampler.reset(mi.UInt64(_aligned(state, np.uint64)), mi.UInt64(_aligned(seq, np.uint64)))
        ray_of_lane = dr.arange(mi.UInt32, index.size * self.spp) // self.spp
        o = dr.gather(mi.Point3f, mi.Point3f(self._vectors(origin)), ray_of_lane)
        c = dr.gather(mi.Point3f, mi.Point3f(self._vectors(corner)), ray_of_lane)
        across, down = (mi.ScalarVector3f(*(self.pixel_pitch * axis)) for axis in (self.right, -self.up))
        jitter = self._sampler.next_2d()  # the sample's point in the pixel footprint, from the ray's stream
        target = c + across * jitter.x + down * jitter.y
        spectrum, _, _ = self._integrator.sample(self._scene, self._sampler, mi.Ray3f(o, dr.normalize(target - o)),
                                                 None, mi.Bool(True))
        dr.eval(spectrum)
        samples = np.array(spectrum, dtype=np.float64).T.reshape(index.size, self.spp, 3)
        return samples.mean(axis=1)

    def render(self, index: np.ndarray) -> np.ndarray:
        """:meth:`Scene.render`, also recording ``samples_traced`` in :attr:`metadata`."""
        values = super().render(index)
        self.metadata["samples_traced"] = self.samples_traced
        return values

    def reference(self, index: np.ndarray) -> np.ndarray:
        """Radiance of rays, uncounted: from the render cache where rendered, else rendered once and kept in
        :attr:`reference_cache` (a ray's radiance is the same however often it is rendered)."""
        index = self.lattice.check(index)
        unique, inverse = np.unique(index, return_inverse=True)
        found, values = self.cache.lookup(unique)
        kept, rest = self.reference_cache.lookup(unique[~found])
        new = unique[~found][~kept]
        if new.size:
            fresh = self._compute(new)  # on the render workers where there are (hwdisplay.scenes.workers)
            self.reference_cache.add(new, fresh)
            rest[~kept] = fresh
        values[~found] = rest
        return values[inverse.ravel()]

    def peak(self) -> float | None:
        """The 99.9th percentile of the radiance rendered so far (``None`` before any ray is): a light source
        seen directly would otherwise set the scale of everything else."""
        self.cache.flush()
        return float(np.quantile(self.cache.values, 0.999)) if self.cache.values.size else None

    def depth_range(self) -> tuple[float, float]:
        """``(nearest, farthest)`` disparity of the first hits of a grid of rays over the corner, edge and
        central views: their :data:`DEPTH_PERCENTILE` and ``100 - DEPTH_PERCENTILE`` percentiles (misses count as
        infinitely far); also ``metadata['depth_range']``."""
        return self._depths


def open_rendered(path: str, options: dict[str, str], spec: str) -> RenderedScene:
    """Open a Mitsuba scene file (or ``builtin:cornell``) with the options of :data:`OPTIONS`."""
    values = _parse(options, spec)
    mi, _, _ = load_backend()
    mi_scene = _load(mi, path, spec)
    if not mi_scene.sensors():
        raise scene_error(spec, "the scene has no sensor to place the views at")
    if not isinstance(mi_scene.integrator(), mi.SamplingIntegrator):
        raise scene_error(spec, f"its integrator {mi_scene.integrator().class_name()} traces no single rays "
                                "(use a sampling integrator such as path)")
    width = values["width"]
    height = values["height"]
    if height is None:
        film = mi_scene.sensors()[0].film().size()
        height = max(1, round(width * int(film[1]) / int(film[0])))
    lattice = RayLattice(values["views_y"], values["views_x"], height, width)
    return RenderedScene(mi_scene, lattice, spec, spp=values["spp"], fov=values["fov"], baseline=values["baseline"],
                         focus=values["focus"], seed=values["seed"], view_slope=values["view_slope"])
