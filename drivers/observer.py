"""The virtual observer: what an eye sees through the stacked layers, integrated over the M subframes.

It runs ``shaders/observer.frag`` on a headless context, on the layers as the panels show them (decode the
virtual panel's read-back with :meth:`hwdisplay.drivers.calibration.PanelCalibration.transmittance`), so a dry run
measures what the quantised, calibrated output looks like, not the solver's floating-point layers. An eye
is orthographic, like the views of the target light field; a fractional view position is an eye between
two views.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass

import moderngl
import numpy as np
from hwdisplay.drivers.gl import virtual_context

from hwdisplay import shaders
from hwdisplay.errors import InputError
from hwdisplay.metrics import psnr_from_mse
from hwdisplay.rays import RayLattice

MAX_LAYERS = 8


@dataclass(frozen=True)
class LayerGeometry:
    """Where the layers sit relative to the target's views (the dual-layer model's ``config()``).

    Attributes
    ----------
    depths
        ``d_n`` per layer, front first, in target pixels per view step.
    margin
        ``(y, x)`` target pixels by which the layers extend beyond the view.
    layer_scale
        Layer pixels per target pixel.
    """

    depths: tuple[float, ...]
    margin: tuple[int, int]
    layer_scale: float = 1.0

    @classmethod
    def from_config(cls, config: dict) -> LayerGeometry:
        """From a result's ``display_config``."""
        try:
            return cls(tuple(float(d) for d in config["layer_depths"]), tuple(int(m) for m in config["margin"]),
                       float(config.get("layer_scale", 1.0)))
        except (KeyError, TypeError, ValueError) as error:
            raise InputError(f"result display_config lacks the layer geometry ({error!r})") from None


class _HeadlessRenderer:
    """A GL program of the observer family on a given context, or on a virtual one it opens and closes."""

    def __init__(self, ctx: moderngl.Context | None) -> None:
        self._gl = None if ctx is not None else virtual_context()
        self.ctx = ctx if ctx is not None else self._gl.ctx
        self._owned: list = []

    def _own(self, obj):
        """Remember a GL object to release on :meth:`close`; return it."""
        self._owned.append(obj)
        return obj

    def close(self) -> None:
        """Free the GL objects (and the context the observer opened)."""
        for obj in reversed(self._owned):
            obj.release()
        self._owned = []
        if self._gl is not None:
            self._gl.close()
            self._gl = None

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()


class Observer(_HeadlessRenderer):
    """Perceived views of a layer stack, rendered in GL.

    Parameters
    ----------
    lattice
        The target's lattice (one frame): which views and pixels to render.
    geometry
        The layers' depths, margin and scale.
    layers
        Transmittance per layer, front first, each ``(M, layer_height, layer_width, 3)`` in [0, 1].
    ctx
        A GL context to use; by default a virtual (headless) one is opened and closed with the observer.
    shader
        The fragment shader (a file of :mod:`hwdisplay.shaders` with the uniforms of ``observer.frag``).
    """

    def __init__(self, lattice: RayLattice, geometry: LayerGeometry, layers: Sequence[np.ndarray],
                 ctx: moderngl.Context | None = None, shader: str = "observer.frag") -> None:
        if len(layers) != len(geometry.depths) or not 1 <= len(layers) <= MAX_LAYERS:
            raise InputError(f"observer: {len(layers)} layers for {len(geometry.depths)} depths (1-{MAX_LAYERS})")
        if len({np.shape(a) for a in layers}) != 1 or np.ndim(layers[0]) != 4 or np.shape(layers[0])[-1] != 3:
            raise InputError(f"observer: layers must share one shape (M, h, w, 3), got "
                             f"{[np.shape(a) for a in layers]}")
        self.lattice, self.geometry = lattice, geometry
        self.rank, lh, lw = np.shape(layers[0])[:3]
        super().__init__(ctx)
        stack = np.ascontiguousarray(np.concatenate([np.asarray(a, dtype=np.float32) for a in layers]))
        self.texture = self._own(self.ctx.texture_array((lw, lh, stack.shape[0]), 3, stack.tobytes(), dtype="f4"))
        self.texture.filter = (moderngl.NEAREST, moderngl.NEAREST)
        self.program = self._own(self.ctx.program(vertex_shader=shaders.source("panel.vert"),
                                                  fragment_shader=shaders.source(shader)))
        self.vao = self._own(self.ctx.vertex_array(self.program, []))
        p = self.program
        p["layers"], p["rank"], p["layer_count"] = 0, self.rank, len(layers)
        p["depths"] = tuple(geometry.depths) + (0.0,) * (MAX_LAYERS - len(layers))
        p["margin"] = (geometry.margin[1], geometry.margin[0])
        p["layer_scale"], p["height"], p["views_x"] = geometry.layer_scale, lattice.height, lattice.views_x
        p["centre"] = ((lattice.views_x - 1) / 2, (lattice.views_y - 1) / 2)
        max_rows = min(self.ctx.info["GL_MAX_TEXTURE_SIZE"], 8192)
        pixels = lattice.height * lattice.width
        self.batch = max(1, min(lattice.views, max_rows // lattice.height, (1 << 26) // pixels))
        colour = self._own(self.ctx.texture((lattice.width, lattice.height * self.batch), 4, dtype="f4"))
        self.fbo = self._own(self.ctx.framebuffer(color_attachments=[colour]))

    def _render(self, first: int, count: int, eye: tuple[float, float]) -> np.ndarray:
        lat = self.lattice
        self.fbo.use()
        self.fbo.viewport = (0, 0, lat.width, lat.height * count)
        self.texture.use(0)
        self.program["first_view"], self.program["eye"] = first, (eye[1], eye[0])
        self.vao.render(moderngl.TRIANGLES, vertices=3)
        data = self.fbo.read(viewport=(0, 0, lat.width, lat.height * count), components=3, dtype="f4",
                             alignment=1)
        return np.frombuffer(data, dtype=np.float32).reshape(count, lat.height, lat.width, 3)

    def views(self) -> Iterator[tuple[int, np.ndarray]]:
        """All views of the lattice in row-major batches: ``(first flat view, images (B, h, w, 3))``."""
        for first in range(0, self.lattice.views, self.batch):
            yield first, self._render(first, min(self.batch, self.lattice.views - first), (0.0, 0.0))

    def view(self, view_y: float, view_x: float) -> np.ndarray:
        """What an eye at (fractional) view position ``(view_y, view_x)`` sees, ``(h, w, 3)``."""
        return self._render(0, 1, (float(view_y), float(view_x)))[0]


class SharingObserver(_HeadlessRenderer):
    """What a viewer sees of an optical pixel-sharing projector (``shaders/sharing.frag``, Eq. 13): one image.

    Parameters
    ----------
    lattice
        The target image's lattice (one view).
    factor
        Target pixels per panel pixel, per axis (the upsampling ``u``).
    front, back
        Transmittance of each panel in each time step, ``(steps, h, w, 3)``.
    back_pixel
        The jumbling function h: the flat back pixel ``by · w + bx`` each target pixel sees, ``(height,
        width)`` integers (:func:`hwdisplay.displays.pixel_sharing.back_pixel_map`), uploaded as an integer
        texture, so the observer shows whatever jumble the numpy model defines.
    ctx
        A GL context; by default a virtual one, closed with the observer.
    shader
        The fragment shader (a file of :mod:`hwdisplay.shaders` with the uniforms of ``sharing.frag``).
    """

    def __init__(self, lattice: RayLattice, factor: int, front: np.ndarray, back: np.ndarray,
                 back_pixel: np.ndarray, ctx: moderngl.Context | None = None, shader: str = "sharing.frag") -> None:
        if np.shape(front) != np.shape(back) or np.ndim(front) != 4:
            raise InputError(f"observer: front and back must both be (steps, h, w, 3), got {np.shape(front)}, "
                             f"{np.shape(back)}")
        steps, h, w = np.shape(front)[:3]
        back_pixel = np.asarray(back_pixel)
        if back_pixel.shape != (lattice.height, lattice.width) or not np.issubdtype(back_pixel.dtype, np.integer):
            raise InputError(f"observer: the jumble map must be ({lattice.height}, {lattice.width}) integers, got "
                             f"{back_pixel.shape} {back_pixel.dtype}")
        if back_pixel.size and (back_pixel.min() < 0 or back_pixel.max() >= h * w):
            raise InputError(f"observer: the jumble map points outside the {h}x{w} back panel")
        self.lattice = lattice
        super().__init__(ctx)
        self.textures = [self._own(self.ctx.texture_array((w, h, steps), 3,
                                                          np.ascontiguousarray(a, dtype=np.float32).tobytes(),
                                                          dtype="f4")) for a in (front, back)]
        self.textures.append(self._own(self.ctx.texture((lattice.width, lattice.height), 1,
                                                        np.ascontiguousarray(back_pixel, dtype=np.int32).tobytes(),
                                                        dtype="i4")))
        for texture in self.textures:  # (an integer texture is incomplete with linear filtering)
            texture.filter = (moderngl.NEAREST, moderngl.NEAREST)
        self.program = self._own(self.ctx.program(vertex_shader=shaders.source("panel.vert"),
                                                  fragment_shader=shaders.source(shader)))
        self.vao = self._own(self.ctx.vertex_array(self.program, []))
        self.program["front"], self.program["back"], self.program["jumble"] = 0, 1, 2
        self.program["steps"], self.program["factor"] = steps, int(factor)
        colour = self._own(self.ctx.texture((lattice.width, lattice.height), 4, dtype="f4"))
        self.fbo = self._own(self.ctx.framebuffer(color_attachments=[colour]))

    def views(self) -> Iterator[tuple[int, np.ndarray]]:
        """The one view: ``(0, image (1, h, w, 3))``."""
        self.fbo.use()
        for unit, texture in enumerate(self.textures):
            texture.use(unit)
        self.vao.render(moderngl.TRIANGLES, vertices=3)
        data = self.fbo.read(components=3, dtype="f4", alignment=1)
        yield 0, np.frombuffer(data, dtype=np.float32).reshape(1, self.lattice.height, self.lattice.width, 3)


def stack_observer(lattice: RayLattice, config: dict, layers: dict[str, np.ndarray],
                   shader: str = "observer.frag") -> Observer:
    """The observer of stacked attenuating layers (dual-layer, multilayer; a registry entry's ``observer``):
    ``layers`` by name, front first, each ``(M, h, w, 3)`` transmittance, at the geometry of the result's
    ``display_config``."""
    return Observer(lattice, LayerGeometry.from_config(config), list(layers.values()), shader=shader)


def sharing_observer(lattice: RayLattice, config: dict, layers: dict[str, np.ndarray],
                     shader: str = "sharing.frag") -> SharingObserver:
    """The observer of a pixel-sharing projector (a registry entry's ``observer``): its ``front`` and ``back``
    panels' time steps add up, the back imaged through the jumbling function of ``display_config`` (a
    ``result.json`` from before the jumble was configurable used the tiled one)."""
    from hwdisplay.displays.pixel_sharing import back_pixel_map

    jumble = back_pixel_map(str(config.get("jumble", "tile")), lattice.height, lattice.width,
                            layers["back"].shape[1:3])
    return SharingObserver(lattice, int(config["factor"]), layers["front"], layers["back"], jumble, shader=shader)


@dataclass
class PerceivedQuality:
    """How the perceived views compare with the target.

    Attributes
    ----------
    view_psnr_db
        PSNR of each view, ``(views_y, views_x)``.
    psnr_db
        PSNR over all views together (the same definition as ``psnr_db`` of a result).
    """

    view_psnr_db: np.ndarray
    psnr_db: float

    def summary(self) -> dict[str, object]:
        """JSON-ready: overall, worst, best and central-view PSNR and every view's."""
        v = self.view_psnr_db
        centre = v[(v.shape[0] - 1) // 2, (v.shape[1] - 1) // 2]
        finite = lambda x: float(x) if np.isfinite(x) else None  # noqa: E731
        return {"psnr_db": finite(self.psnr_db), "view_psnr_min_db": finite(v.min()),
                "view_psnr_max_db": finite(v.max()), "view_psnr_centre_db": finite(centre),
                "view_psnr_db": [[finite(x) for x in row] for row in v]}


def perceived_quality(observer: Observer | SharingObserver,
                      target: Callable[[np.ndarray], np.ndarray]) -> PerceivedQuality:
    """Render every view with ``observer`` and compare it with ``target(ray_indices) -> radiance``."""
    lat = observer.lattice
    errors = np.zeros(lat.views, dtype=np.float64)
    y, x = np.mgrid[0 : lat.height, 0 : lat.width]
    for first, images in observer.views():
        flat = np.arange(first, first + images.shape[0])
        index = lat.index(0, (flat // lat.views_x)[:, None, None], (flat % lat.views_x)[:, None, None], y, x)
        diff = images.reshape(-1, 3).astype(np.float64) - target(index.ravel())
        errors[flat] = np.sum((diff * diff).reshape(flat.size, -1), axis=1)
    per_view = errors / (lat.height * lat.width * lat.channels)
    return PerceivedQuality(np.array([psnr_from_mse(e) for e in per_view]).reshape(lat.views_y, lat.views_x),
                            psnr_from_mse(float(per_view.mean())))
