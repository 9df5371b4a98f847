"""Animated targets: a sequence of still scenes, one per frame.

A sequence is either an animated built-in scene (``builtin:moving?frames=N…``), split into its frames, or
a folder of numbered light-field folders (``frame_00/``, ``frame_01/``, … — any names ending in their
number), each in a layout :func:`hwdisplay.scenes.open_scene` reads. Every frame must have the same views
and pixels, and the numbering must have no gaps; both are checked before any work starts.
"""

from __future__ import annotations

import re
from pathlib import Path

from hwdisplay.errors import InputError
from hwdisplay.scenes import open_scene
from hwdisplay.scenes.base import Scene


def open_sequence(spec: str) -> list[Scene]:
    """The frames of the animated target named by ``spec`` (see the module docstring)."""
    from hwdisplay.animation import FrameScene

    if spec.startswith("builtin:"):
        scene = open_scene(spec)
        return [FrameScene(scene, n) for n in range(scene.lattice.frames)]
    folder = Path(spec.partition("?")[0])
    if not folder.is_dir():
        raise InputError(f"--scene {spec}: not a folder of numbered light-field folders")
    numbered = {}
    for child in folder.iterdir():
        match = re.search(r"(\d+)$", child.name)
        if child.is_dir() and match:
            number = int(match.group(1))
            if number in numbered:
                raise InputError(f"--scene {spec}: two frames numbered {number}: {numbered[number].name}, {child.name}")
            numbered[number] = child
    if not numbered:
        raise InputError(f"--scene {spec}: no numbered frame folders (frame_00/, frame_01/, …)")
    first, last = min(numbered), max(numbered)
    missing = sorted(set(range(first, last + 1)) - set(numbered))
    if missing:
        raise InputError(f"--scene {spec}: frame numbering has a gap: no frame {missing[0]} between "
                         f"{numbered[first].name} and {numbered[last].name}")
    query = spec.partition("?")[2]
    frames = [FrameScene(open_scene(str(numbered[n]) + (f"?{query}" if query else "")), 0, str(numbered[n]))
              for n in range(first, last + 1)]
    reference = frames[0].lattice
    for n, frame in zip(range(first, last + 1), frames, strict=True):
        lat = frame.lattice
        if (lat.views_y, lat.views_x, lat.height, lat.width) != (reference.views_y, reference.views_x,
                                                                 reference.height, reference.width):
            raise InputError(f"--scene {spec}: {numbered[n].name} has {lat.views_y}x{lat.views_x} views of "
                             f"{lat.width}x{lat.height} px, {numbered[first].name} has {reference.views_y}x"
                             f"{reference.views_x} of {reference.width}x{reference.height}")
    return frames
