"""The subframes a result shows, per panel: frames × M images of 16-bit levels."""

from __future__ import annotations

import tempfile
from pathlib import Path

import numpy as np

from hwdisplay.errors import InputError
from hwdisplay.io.images import read_png_levels
from hwdisplay.io.numbered import numbered
from hwdisplay.io.record import check_kind, read_record, record_kind
from hwdisplay.io.schema import check_animation_record, check_layer_files, check_light_field_record

#: Bytes of subframes an animation may hold in memory before it is memory-mapped from a temporary file.
MEMORY_LIMIT = 1 << 30


class SubframeSequence:
    """Time-multiplexed subframes of every layer: frame ``f``, subframe ``m`` of layer ``name``.

    Parameters
    ----------
    layers
        Per layer name, uint16 levels of shape ``(frames, M, height, width, 3)``; all layers share
        ``frames`` and ``M``.
    """

    def __init__(self, layers: dict[str, np.ndarray]) -> None:
        if not layers:
            raise InputError("a subframe sequence needs at least one layer")
        shapes = {name: np.shape(a) for name, a in layers.items()}
        for name, shape in shapes.items():
            if len(shape) != 5 or shape[-1] != 3:
                raise InputError(f"layer {name!r}: expected (frames, M, height, width, 3), got {shape}")
        if len({shape[:2] for shape in shapes.values()}) != 1:
            raise InputError(f"layers disagree on frames × subframes: {shapes}")
        self.layers = {name: np.asanyarray(a).astype(np.uint16, copy=False) for name, a in layers.items()}
        self.frames, self.rank = next(iter(shapes.values()))[:2]
        #: What keeps memory-mapped subframes alive (a temporary directory), if any.
        self.storage: tempfile.TemporaryDirectory | None = None

    @property
    def names(self) -> list[str]:
        """The layer names, in the order given."""
        return list(self.layers)

    @property
    def shapes(self) -> dict[str, tuple[int, int]]:
        """``(height, width)`` of each layer."""
        return {name: a.shape[2:4] for name, a in self.layers.items()}

    def position(self, k: int) -> tuple[int, int]:
        """Frame and subframe shown at position ``k`` of the (looping) sequence."""
        return divmod(k % (self.frames * self.rank), self.rank)

    def get(self, name: str, frame: int, subframe: int) -> np.ndarray:
        """The 16-bit image ``(height, width, 3)`` of subframe ``subframe`` of frame ``frame``."""
        return self.layers[name][frame, subframe]

    @classmethod
    def from_transmittance(cls, layers: dict[str, np.ndarray]) -> SubframeSequence:
        """From float layers in [0, 1], ``(M, h, w, 3)`` (one frame), quantised to 16 bits as the result
        files are."""
        return cls({name: np.rint(np.clip(a, 0, 1) * 65535).astype(np.uint16)[None] for name, a in layers.items()})


def read_result_layers(result_dir: str | Path, memory_limit: int = MEMORY_LIMIT) -> SubframeSequence:
    """The subframes of a result directory (``layers/NAME_MM.png``, M from ``result.json``), or of an
    animation (``frames/NNN/``, one result directory per frame, played in order); a record of any format
    version this hwdisplay reads (:mod:`hwdisplay.io.record`).

    An animation whose subframes take more than ``memory_limit`` bytes is decoded once into a
    memory-mapped file in the temporary directory (removed with the sequence), so long animations play
    from the page cache instead of filling memory.

    Raises
    ------
    InputError
        If the directory, its ``result.json`` or any subframe file is missing, or the files disagree.
    """
    result_dir = Path(result_dir)
    record = result_dir / "result.json"
    summary = read_record(result_dir)
    if record_kind(summary, result_dir) == "animation":
        check_animation_record(summary, record)
        return _read_animation(result_dir, memory_limit)
    rank = check_light_field_record(summary, record)["rank"]
    check_kind(summary, record, "light-field")
    names = sorted({p.name.rsplit("_", 1)[0] for p in (result_dir / "layers").glob("*_[0-9][0-9].png")},
                   key=lambda n: (n != "front", n != "back", n))
    if not names:
        raise InputError(f"{result_dir}/layers: no subframe images (NAME_MM.png)")
    layers = {}
    for name in names:
        frames = []
        for m in range(rank):
            path = result_dir / "layers" / f"{name}_{m:02d}.png"
            if not path.is_file():
                raise InputError(f"{path}: subframe {m} of layer {name!r} is missing (result.json says M = {rank})")
            levels = read_png_levels(path)
            frames.append(levels.astype(np.uint16) * 257 if levels.dtype == np.uint8 else levels)
        if len({f.shape for f in frames}) != 1:
            raise InputError(f"{result_dir}/layers: the subframes of {name!r} differ in size")
        layers[name] = np.stack(frames)[None]
    check_layer_files(summary, record, {name: a.shape[2:4] for name, a in layers.items()})
    return SubframeSequence(layers)


def _read_animation(result_dir: Path, memory_limit: int) -> SubframeSequence:
    frames = numbered((p for p in (result_dir / "frames").iterdir() if p.is_dir()), lambda p: p.name,
                      f"{result_dir}/frames", "frame result directories")  # by number: 1000 after 999
    first = read_result_layers(frames[0])
    total = len(frames) * sum(a.nbytes for a in first.layers.values())
    storage = tempfile.TemporaryDirectory(prefix="hwdisplay-frames-") if total > memory_limit else None
    layers = {}
    for name, a in first.layers.items():
        shape = (len(frames), *a.shape[1:])
        layers[name] = (np.empty(shape, dtype=np.uint16) if storage is None else
                        np.lib.format.open_memmap(Path(storage.name) / f"{name}.npy", "w+", np.uint16, shape))
        layers[name][0] = a[0]
    for n, path in enumerate(frames[1:], start=1):
        seq = read_result_layers(path)
        if seq.names != first.names or seq.shapes != first.shapes or seq.rank != first.rank:
            raise InputError(f"{path}: its layers ({seq.names}, {seq.shapes}, M = {seq.rank}) differ from "
                             f"{frames[0].name}'s ({first.names}, {first.shapes}, M = {first.rank})")
        for name in first.names:
            layers[name][n] = seq.layers[name][0]
    sequence = SubframeSequence(layers)
    sequence.storage = storage  # the memory-mapped file lives as long as the sequence
    return sequence
