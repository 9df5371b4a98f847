"""Built-in procedural scenes: analytic, exact and vectorised light fields of textured planes.

A scene is a stack of planes, front to back. Plane ``k`` sits at disparity ``d_k`` (pixels of shift per
view step, positive in front of the screen plane); the ray through pixel ``(y, x)`` of the view at offset
``ν`` meets it at ``(y + d_k ν_y, x + d_k ν_x)`` (the parametrisation of Eq. 6), and sees the colour of the
front-most plane whose opacity mask covers that point. Masks are binary, so depth edges are sharp, and
textures are evaluated exactly at the hit point, so the light field has fine texture at any resolution.
Shapes are defined in coordinates normalised by the image width, so the layout is the same at any
pixel count, and textures in pixels, so detail per pixel is too; disparities are in pixels per view.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from hwdisplay.errors import InputError
from hwdisplay.rays import RayLattice
from hwdisplay.scenes.base import Scene

Texture = Callable[[np.ndarray, np.ndarray], np.ndarray]
Mask = Callable[[np.ndarray, np.ndarray], np.ndarray]


@dataclass(frozen=True)
class Plane:
    """One textured plane of a procedural scene.

    Parameters
    ----------
    disparity
        Shift of the plane's image per view step, in pixels (0: on the screen plane).
    texture
        ``(u, v) -> (n, 3)`` linear RGB at plane coordinates in pixels (origin at the image centre), so
        texture detail is the same per pixel at any resolution.
    mask
        ``(s, t) -> (n,) bool`` where the plane is opaque, at normalised coordinates ``s = u / width``,
        ``t = v / width``; ``None`` for an opaque infinite plane. Shapes scale with the image.
    velocity
        ``(s, t)`` displacement per animation frame in normalised coordinates: the plane (texture and
        mask) moves by it from one frame to the next.
    """

    disparity: float
    texture: Texture
    mask: Mask | None = None
    velocity: tuple[float, float] = (0.0, 0.0)


def _checker(period: float, dark: np.ndarray, light: np.ndarray) -> Texture:
    def texture(s: np.ndarray, t: np.ndarray) -> np.ndarray:
        cell = (np.floor(s / period) + np.floor(t / period)) % 2
        return np.where(cell[:, None] > 0, light, dark)

    return texture


def _grating(frequency: float, base: np.ndarray, amplitude: float) -> Texture:
    def texture(s: np.ndarray, t: np.ndarray) -> np.ndarray:
        r = np.hypot(s, t)
        wave = 0.5 + 0.5 * np.cos(2 * np.pi * frequency * r)
        return np.clip(base[None, :] * (1 - amplitude + amplitude * wave[:, None]), 0.0, 1.0)

    return texture


def _stripes(frequency: float, base: np.ndarray) -> Texture:
    def texture(s: np.ndarray, t: np.ndarray) -> np.ndarray:
        wave = 0.75 + 0.25 * np.sign(np.sin(2 * np.pi * frequency * (s + 0.3 * t)))
        return base[None, :] * wave[:, None]

    return texture


def _box(half_width: float, half_height: float, centre: tuple[float, float] = (0.0, 0.0)) -> Mask:
    return lambda s, t: (np.abs(s - centre[0]) <= half_width) & (np.abs(t - centre[1]) <= half_height)


def _disc(radius: float, centre: tuple[float, float]) -> Mask:
    return lambda s, t: np.hypot(s - centre[0], t - centre[1]) <= radius


class PlanesScene(Scene):
    """A light field of textured planes, rendered analytically per ray.

    Parameters
    ----------
    lattice
        The ray lattice to render on.
    planes
        The planes, front to back; the last should be opaque everywhere (``mask=None``).
    name
        The scene specification.
    """

    def __init__(self, lattice: RayLattice, planes: list[Plane], name: str) -> None:
        super().__init__(lattice, name)
        self.planes = planes

    def _radiance(self, index: np.ndarray) -> np.ndarray:
        frame, vy, vx, y, x = self.lattice.coords(index)
        nu_y, nu_x = self.lattice.view_offsets(vy, vx)
        scale = 1.0 / self.lattice.width
        cx, cy = (self.lattice.width - 1) / 2.0, (self.lattice.height - 1) / 2.0
        out = np.zeros((index.size, 3), dtype=np.float32)
        open_ = np.ones(index.size, dtype=bool)
        for plane in self.planes:
            s = (x - cx + plane.disparity * nu_x) * scale - plane.velocity[0] * frame
            t = (y - cy + plane.disparity * nu_y) * scale - plane.velocity[1] * frame
            hit = open_ if plane.mask is None else open_ & plane.mask(s, t)
            out[hit] = plane.texture(s[hit] * self.lattice.width, t[hit] * self.lattice.width)
            open_ &= ~hit
        if self.lattice.channels == 1:
            return out.mean(axis=1, keepdims=True)
        return out

    def peak(self) -> float:
        """Textures are bounded by 1."""
        return 1.0

    def depth_range(self) -> tuple[float, float]:
        """``(nearest, farthest)`` plane disparity."""
        disparities = [plane.disparity for plane in self.planes]
        return max(disparities), min(disparities)


def _three_planes(depth: float, occluder: Mask, card: Mask, velocity: tuple[float, float] = (0.0, 0.0)) -> list[Plane]:
    """The planes of the built-in light fields, nearest first: a striped occluder at ``+depth`` pixels/view
    (moving by ``velocity`` image widths per frame), a card with a radial grating at the screen plane and a
    colour checkerboard background at ``-depth``; ``occluder`` and ``card`` are their outlines."""
    return [
        Plane(depth, _stripes(1 / 8, np.array([0.85, 0.35, 0.15])), occluder, velocity),
        Plane(0.0, _grating(1 / 24, np.array([0.2, 0.7, 0.55]), 0.7), card),
        Plane(-depth, _checker(12.0, np.array([0.12, 0.1, 0.3]), np.array([0.8, 0.8, 0.65]))),
    ]


def planes4d(views_y: int = 21, views_x: int = 21, height: int = 48, width: int = 64, depth: float = 0.15,
             channels: int = 3, name: str = "builtin:planes") -> PlanesScene:
    """The default 4D scene: a textured background, a textured card and an occluder.

    Three depths: a colour checkerboard background at ``-depth`` pixels/view, a card with a radial grating
    at the screen plane (disparity 0) and a striped disc occluder at ``+depth`` that overlaps the card, so
    there are depth edges between all three and fine texture on each.
    """
    lattice = RayLattice(views_y, views_x, height, width, channels=channels)
    return PlanesScene(lattice, _three_planes(depth, _disc(0.16, (0.17, 0.05)), _box(0.26, 0.2, (-0.06, 0.0))), name)


def moving(frames: int = 8, speed: float = 0.02, views_y: int = 9, views_x: int = 9, height: int = 32,
           width: int = 48, depth: float = 0.3, channels: int = 3, name: str = "builtin:moving") -> PlanesScene:
    """The animated scene: the planes of :func:`planes4d`, the striped occluder starting at the centre and
    moving to the right by ``speed`` image widths per frame (``speed=0``: a static sequence), over ``frames``
    frames."""
    lattice = RayLattice(views_y, views_x, height, width, frames=frames, channels=channels)
    planes = _three_planes(depth, _disc(0.16, (0.0, 0.05)), _box(0.26, 0.2, (-0.06, 0.0)), (speed, 0.0))
    return PlanesScene(lattice, planes, name)


def slice2d(views: int = 256, width: int = 256, depth: float = 0.05, channels: int = 3,
            name: str = "builtin:slice2d") -> PlanesScene:
    """A 2D spatio-angular slice (one row of pixels, one row of views): the experiment of Fig. 3/4.

    The same three planes as :func:`planes4d` seen along ``y = 0``: its epipolar image has lines of three
    slopes, textured, with occlusion edges where they cross.
    """
    lattice = RayLattice(1, views, 1, width, channels=channels)
    return PlanesScene(lattice, _three_planes(depth, _box(0.12, 1.0, (0.2, 0.0)), _box(0.22, 1.0, (-0.08, 0.0))), name)


def _edges_texture(s: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Sharp edges on a smooth ground: a ring chart, a patch of bars of falling width, two solid discs and
    a thin cross over a soft colour gradient (pixel coordinates, origin at the centre)."""
    colour = np.stack([0.35 + 0.25 * np.tanh(s / 120), 0.4 + 0.2 * np.tanh(t / 90), 0.45 - 0.15 * np.tanh(s / 150)],
                      axis=1)
    r = np.hypot(s + 60, t + 20)
    rings = r < 36
    colour[rings] = (0.1 + 0.8 * (np.floor(r[rings] / 3.0) % 2))[:, None]
    bars = (s > 30) & (s < 110) & (t > -80) & (t < -20)
    width = 1 + (s[bars] - 30) / 16
    colour[bars] = (0.15 + 0.7 * (np.floor((t[bars] + 80) / width) % 2))[:, None] * np.array([1.0, 0.9, 0.6])
    for cx, cy, rad, rgb in ((70, 45, 22, (0.9, 0.25, 0.2)), (10, 60, 14, (0.15, 0.2, 0.75))):
        disc = np.hypot(s - cx, t - cy) < rad
        colour[disc] = rgb
    cross = ((np.abs(s + 5) < 1) & (np.abs(t - 20) < 30)) | ((np.abs(t - 20) < 1) & (np.abs(s + 5) < 30))
    colour[cross] = 0.95
    return np.clip(colour, 0.0, 1.0)


def edges(height: int = 192, width: int = 256, channels: int = 3, name: str = "builtin:edges") -> PlanesScene:
    """A still image (one view) with sharp, fine edges on a smooth ground, for 2D displays such as optical
    pixel sharing: a ring chart, bars of falling width, solid discs, a thin cross; exact at any size."""
    return PlanesScene(RayLattice(1, 1, height, width, channels=channels), [Plane(0.0, _edges_texture)], name)


#: Built-in scenes: name -> (factory, option types). Options are the factory's keyword arguments.
BUILTIN = {
    "planes": (planes4d, {"views_y": int, "views_x": int, "height": int, "width": int, "depth": float,
                          "channels": int}),
    "slice2d": (slice2d, {"views": int, "width": int, "depth": float, "channels": int}),
    "edges": (edges, {"height": int, "width": int, "channels": int}),
    "moving": (moving, {"frames": int, "speed": float, "views_y": int, "views_x": int, "height": int,
                        "width": int, "depth": float, "channels": int}),
}
#: Built-in scenes Mitsuba 3 renders (:mod:`hwdisplay.scenes.rendered`), not procedural ones.
RENDERED_BUILTIN = ("cornell",)


#: The largest magnitude of a float option (``depth``, ``speed``): beyond it a scene shows nothing but its
#: nearest plane's texture torn apart, and spreading layers over its depths overflows.
MAX_FLOAT_OPTION = 1e6


def open_builtin(name: str, options: dict[str, str], spec: str) -> PlanesScene:
    """Make the built-in scene ``name`` with string ``options`` parsed to the factory's argument types."""
    if name not in BUILTIN:
        raise InputError(f"scene {spec}: unknown built-in scene {name!r} (known: "
                         f"{', '.join([*BUILTIN, *RENDERED_BUILTIN])})", field="scene")
    factory, types = BUILTIN[name]
    kwargs = {}
    for key, text in options.items():
        if key not in types:
            raise InputError(f"scene {spec}: unknown option {key!r} for builtin:{name} "
                             f"(accepted: {', '.join(types)})", field="scene")
        try:
            value = types[key](text)
        except ValueError:
            raise InputError(f"scene {spec}: option {key}={text!r} is not a valid "
                             f"{types[key].__name__}", field="scene") from None
        if types[key] is int and value < 1:
            raise InputError(f"scene {spec}: option {key} must be a positive integer, got {value}", field="scene")
        if not np.isfinite(value):
            raise InputError(f"scene {spec}: option {key} must be finite, got {text!r}", field="scene")
        if types[key] is float and abs(value) > MAX_FLOAT_OPTION:
            raise InputError(f"scene {spec}: option {key}={text} is beyond ±{MAX_FLOAT_OPTION:g} (disparities "
                             "are target pixels per view step, speeds image widths per frame)", field="scene")
        kwargs[key] = value
    from hwdisplay.scenes.lightfield import MAX_VIEWS  # as many views as a light field of files may have

    views = kwargs.get("views", 1) * kwargs.get("views_y", 1) * kwargs.get("views_x", 1)
    if views > MAX_VIEWS:
        raise InputError(f"scene {spec}: {views} views, more than {MAX_VIEWS}", field="scene")
    if kwargs.get("channels", 3) not in (1, 3):
        raise InputError(f"scene {spec}: channels must be 1 or 3", field="scene")
    return factory(**kwargs, name=spec)
