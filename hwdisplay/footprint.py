"""What a synthesis run holds at least, from the target's lattice and the options alone, checked against the memory
budget (:mod:`hwdisplay.memory`) before the target is read, a display made or a ray rendered.

The estimate is a lower bound: it refuses no run that would fit, and a run it lets through may still be refused
later by a check where the memory is allocated (a display's layers with their margin,
:meth:`~hwdisplay.displays.dual_layer.DualLayerDisplay.__init__`; the rays an adaptive run renders,
:meth:`~hwdisplay.rays.RayStore.flush`). It counts the layers, at the target's resolution, of every display the
run holds at once (the candidates a choice of placement or count keeps, :mod:`hwdisplay.selection`; dual-layer,
Eq. 8: two layers of ``rank`` subframes; multilayer, Eq. 6: ``layers`` attenuation maps in float64) and, for
``--method full`` (Algorithm 1, which takes every ray), the render cache and the sample set, each one ray store
of the whole target (:class:`~hwdisplay.rays.RayStore`).
"""

from __future__ import annotations

from collections.abc import Sequence

from hwdisplay.memory import check_allocation
from hwdisplay.rays import RayLattice, RayStore

#: Bytes per pixel and channel a pixel-sharing run holds at its peak (measured with tracemalloc on builtin:edges:
#: 69-72; its target, pre-pass and panel images in float64): checked on its image before the image is read
#: (:func:`hwdisplay.scenes.open_target`) and when the display is made.
PIXEL_SHARING_BYTES = 80


def dual_layer_bytes(pixels: int, count: int, channels: int, itemsize: int) -> int:
    """Bytes of a dual-layer display's layers: two of ``count`` subframes in ``itemsize``-byte floats, while it
    draws its float64 start noise per layer (:meth:`~hwdisplay.displays.dual_layer.DualLayerDisplay.__init__`)."""
    return pixels * count * channels * (2 * itemsize + 2 * 8)


def multilayer_bytes(pixels: int, count: int, channels: int, itemsize: int) -> int:
    """Bytes of a multilayer display's layers: ``count`` float64 attenuation maps."""
    return pixels * count * channels * 8


def layer_bytes(display: str, pixels: int, count: int, channels: int, itemsize: int) -> int:
    """Bytes of the layers of ``pixels`` pixels each that a ``display`` holds (its registry entry's
    ``layer_bytes``: :func:`dual_layer_bytes`, :func:`multilayer_bytes`). 0 for a display without one (pixel
    sharing: checked on its image, :func:`hwdisplay.scenes.open_target`)."""
    from hwdisplay import registry

    count_bytes = registry.get(display).get("layer_bytes")
    return 0 if count_bytes is None else count_bytes(pixels, count, channels, itemsize)


def check_run(spec: str, lattice: RayLattice, display: str, method: str, counts: Sequence[int], itemsize: int = 4,
              layer_scale: float = 1.0, frames: int = 1, why: str = "") -> None:
    """Raise ``InputError`` (one line naming the fields ``scene`` and ``method``, the lattice and the displays) if a run
    of ``method`` that holds a ``display`` of each of ``counts`` subframes or layers at once (``why``: the choice
    that makes them, :func:`hwdisplay.selection.choose_display`) needs more than the budget (see the module
    docstring for what is counted); an animation of ``frames`` stills on ``lattice`` keeps every frame's display
    until its result is written (:func:`hwdisplay.io.results.write_animation`)."""
    from hwdisplay import registry

    scale = layer_scale if 0 < layer_scale <= 16 else 1.0  # another is refused by name (LayerStack)
    pixels = max(1, round(lattice.height * scale)) * max(1, round(lattice.width * scale))  # without a margin
    nbytes = frames * sum(layer_bytes(display, pixels, n, lattice.channels, itemsize) for n in counts)
    if method == "full":
        nbytes += 2 * RayStore.merge_bytes(lattice.size, lattice.channels)  # the render cache and the sample set
    animation = f"{frames} frames of " if frames > 1 else ""
    low, high = min(counts), max(counts)
    count = f"{low}" if low == high else f"{low}-{high}"
    counted = registry.get(display).count
    kind = f"{display} display {counted.phrase.format(count)}" if counted else f"{display} display"
    what = f"a {kind}" if len(counts) == 1 else f"{len(counts)} {kind.replace('display', 'displays', 1)} at once"
    check_allocation(f"scene {spec}: {animation}{lattice.views_y} x {lattice.views_x} views of {lattice.width} x "
                     f"{lattice.height} pixels for {what}{f' ({why})' if why else ''} with method {method}", nbytes,
                     field=("scene", "method"))
