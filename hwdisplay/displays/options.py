"""The options of the built-in light-field displays, one dataclass each (:class:`~hwdisplay.registry.DisplayOptions`).

Each field carries its default and its help text (:func:`~hwdisplay.registry.option`); the command line builds
``--rank``, ``--layers``, ``--factor``, … from them (:func:`hwdisplay.registry.command_options`), and
:meth:`make` builds the display they describe. The layer geometry (``layer_depths``, ``layer_scale``) and the
solver's path (``kernels``) are declared once and shared.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hwdisplay.errors import InputError
from hwdisplay.registry import DisplayOptions, option


def parse_depths(text: str) -> tuple[float, ...]:
    """Comma-separated layer disparities ``D1,D2,…`` (finite numbers)."""
    try:
        values = tuple(float(v) for v in text.split(","))
    except ValueError:
        raise ValueError(f"expected comma-separated numbers D1,D2,…, got {text!r}") from None
    if not all(np.isfinite(values)):
        raise ValueError(f"expected finite numbers D1,D2,…, got {text!r}")
    return values


def parse_count(text: str) -> int | str:
    """A positive count (``rank``, ``layers``) or ``auto`` (chosen by :mod:`hwdisplay.selection`)."""
    if text == "auto":
        return text
    try:
        return int(text)
    except ValueError:
        raise ValueError(f"expected an integer or auto, got {text!r}") from None


def _layer_depths() -> tuple[float, ...] | None:
    return option(None, "layer disparities, front first, in target pixels per view step: two for dual-layer, "
                        "--layers for multilayer (default: chosen among 9 placements around the content's depth "
                        "range, which the scene or its parameters.cfg gives or the views show, by their PSNR "
                        "estimates on the early samples; a negative D1 may be written --layer-depths -1,1)",
                  metavar="D1,D2", parse=parse_depths)


def _layer_scale() -> float:
    return option(1.0, "layer pixels per target pixel: the layers' resolution relative to the target (default 1)",
                  metavar="S")


def _kernels() -> str | None:
    return option(None, "the solver's path: numba, fused CPU kernels on every core; numpy, the reference; or gl, "
                        "the dual-layer update as a GL 4.3 compute shader (float32, no animations' prior) "
                        "(default numba where it is installed)", metavar="{numba,numpy,gl}")


@dataclass
class DualLayerOptions(DisplayOptions):
    """The low-rank dual-layer display (Eq. 8–9): :class:`~hwdisplay.displays.dual_layer.DualLayerDisplay`."""

    rank: int | str = option(3, "time-multiplexed subframes M, or auto: the smallest of 1-6 whose PSNR estimate on "
                                "the early samples is within 0.25 dB of the next larger rank's (synth, dryrun; "
                                "default 3; with --ray-budget on fewer samples, within it)", metavar="M",
                               parse=parse_count)
    layer_depths: tuple[float, ...] | None = _layer_depths()
    layer_scale: float = _layer_scale()
    regularization: float = option(1e-4, "Tikhonov weight λ of Γ = λM(‖F‖² + ‖G‖²) over the layer pixels the "
                                         "samples touch, M the rank (default 1e-4)", metavar="LAMBDA")
    dtype: str = option("float32", "floating type of the solver (default float32)", choices=("float32", "float64"))
    kernels: str | None = _kernels()

    def make(self, scene, seed: int = 0):
        """The dual-layer display of rank :attr:`rank` for ``scene`` (its depth range where no depths are given)."""
        from hwdisplay.displays.dual_layer import DualLayerDisplay

        return DualLayerDisplay.for_scene(scene, self.layer_depths, rank=self.rank, layer_scale=self.layer_scale,
                                          regularization=self.regularization, dtype=np.dtype(self.dtype), seed=seed,
                                          kernels=self.kernels)


@dataclass
class MultilayerOptions(DisplayOptions):
    """The tomographic multilayer display (Eq. 6–7):
    :class:`~hwdisplay.displays.multilayer.MultilayerDisplay`, and its print-ready transparencies."""

    layers: int | str = option(4, "attenuation layers N, 2-8, or auto: the smallest of 2-6 whose PSNR estimate on "
                                  "the early samples is within 0.25 dB of the next larger count's (synth, dryrun; "
                                  "default 4; with --ray-budget on fewer samples, within it)", metavar="N",
                                 parse=parse_count)
    layer_depths: tuple[float, ...] | None = _layer_depths()
    layer_scale: float = _layer_scale()
    min_transmittance: float = option(1e-3, "the darkest a layer gets and the floor of the target, so -log stays "
                                            "finite (default 1e-3)", metavar="T")
    relaxation: float = option(1.0, "SART relaxation λ in (0, 2) (default 1)", metavar="LAMBDA")
    sart_subsets: int = option(16, "SART ordered subsets: views dealt round-robin into S groups (default 16)",
                               metavar="S")
    print_dpi: float = option(600.0, "DPI of the print-ready transparencies (default 600)", metavar="DPI")
    print_dots: int = option(4, "printer dots per layer pixel on the transparencies (default 4)", metavar="K")
    kernels: str | None = _kernels()

    def make(self, scene, seed: int = 0):
        """The multilayer display of :attr:`layers` layers for ``scene``; the print settings checked against its
        layers before any work (:func:`hwdisplay.io.transparencies.check_print`)."""
        from hwdisplay.displays.multilayer import MultilayerDisplay
        from hwdisplay.io.transparencies import check_print

        if self.layer_depths is not None and len(self.layer_depths) != self.layers:
            raise InputError(f"layer_depths gives {len(self.layer_depths)} depths for layers {self.layers}",
                             field=("layer_depths", "layers"))
        if not 2 <= self.layers <= 8:
            raise InputError(f"layers must be 2-8, got {self.layers}", field="layers")
        display = MultilayerDisplay.for_scene(scene, self.layers, self.layer_depths, layer_scale=self.layer_scale,
                                              min_transmittance=self.min_transmittance, relaxation=self.relaxation,
                                              subsets=self.sart_subsets, kernels=self.kernels)
        check_print(self.print_dpi, self.print_dots, display.stack.shape)
        return display


@dataclass
class PixelSharingOptions(DisplayOptions):
    """Optical pixel sharing (Eq. 13): :class:`~hwdisplay.displays.pixel_sharing.PixelSharingDisplay`."""

    factor: int = option(2, "super-resolution per axis: K x K target pixels per panel pixel (default 2)",
                         metavar="K")
    low_resolution: str = option("min", "step 1's low-resolution image, subtracted before the edge image is "
                                        "fitted: min is each K x K block's minimum where the edge image is fitted "
                                        "(its mean elsewhere), leaving a remainder >= 0 the edge image can add; mean "
                                        "is the block mean everywhere (default min)", choices=("min", "mean"))
    jumble: str = option("tile", "the jumbling function h that images the back panel over the front: tile (side by "
                                 "side K x K times) or mirror (every other tile flipped, as folding optics image it); "
                                 "diagrams in hwdisplay/displays/pixel_sharing.py (default tile)",
                         choices="hwdisplay.displays.jumbles:JUMBLES")
    sparsity: float = option(0.0, "L1 weight per sampled pixel on the edge image's front panel (default 0)",
                             metavar="LAMBDA")
    kernels: str | None = _kernels()

    def make(self, scene, seed: int = 0):
        """The pixel-sharing display for ``scene``'s image."""
        return pixel_sharing_for_scene(scene, factor=self.factor, jumble=self.jumble,
                                       low_resolution=self.low_resolution, sparsity=self.sparsity,
                                       kernels=self.kernels)


def pixel_sharing_for_scene(scene, **options):
    """:class:`~hwdisplay.displays.pixel_sharing.PixelSharingDisplay` for ``scene``'s lattice with its keyword
    ``options`` (``factor``, ``jumble``, ``low_resolution``, ``sparsity``, ``kernels``)."""
    from hwdisplay.displays.pixel_sharing import PixelSharingDisplay

    return PixelSharingDisplay(scene.lattice, **options)
