"""Animated targets: a sequence of still scenes, one per frame.

A sequence is either an animated built-in scene (``builtin:moving?frames=N…``), split into its frames, or
a folder of numbered light-field folders (``frame_00/``, ``frame_01/``, … — any names ending in their
number), each in a layout :func:`hwdisplay.scenes.open_scene` reads. Every frame must have the same views
and pixels, and the numbering must have no gaps; both are checked before any work starts.
"""

from __future__ import annotations

from pathlib import Path

from hwdisplay.errors import InputError
from hwdisplay.io.numbered import numbered
from hwdisplay.scenes import open_scene
from hwdisplay.scenes.base import Scene


def sequence_frames(spec: str) -> int:
    """How many frames ``spec`` names if it is a folder of numbered light-field folders (the first of them
    opens as a scene), else 0: for ``synth`` to point such a folder to ``animate``."""
    folder = Path(spec.partition("?")[0])
    if spec.startswith("builtin:") or not folder.is_dir():
        return 0
    try:
        folders = numbered((c for c in folder.iterdir() if c.is_dir()), lambda c: c.name, spec, "frame folders")
        open_scene(str(folders[0]))
    except InputError:
        return 0
    return len(folders)


def open_sequence(spec: str) -> list[Scene]:
    """The frames of the animated target named by ``spec`` (see the module docstring)."""
    from hwdisplay.animation import FrameScene

    if spec.startswith("builtin:"):
        scene = open_scene(spec)
        return [FrameScene(scene, n) for n in range(scene.lattice.frames)]
    folder = Path(spec.partition("?")[0])
    if not folder.is_dir():
        raise InputError(f"scene {spec}: not a folder of numbered light-field folders", field="scene")
    broken = next((c for c in folder.iterdir() if c.is_symlink() and not c.exists()), None)
    if broken is not None:  # else skipped as not a folder: the animation would silently be shorter
        raise InputError(f"scene {spec}: {broken.name} is a broken link", field="scene")
    folders = numbered((c for c in folder.iterdir() if c.is_dir()), lambda c: c.name, f"scene {spec}",
                       "numbered frame folders (frame_00/, frame_01/, …)", field="scene")
    query = spec.partition("?")[2]
    frames = [FrameScene(open_scene(str(f) + (f"?{query}" if query else "")), 0, str(f)) for f in folders]
    reference = frames[0].lattice
    for child, frame in zip(folders, frames, strict=True):
        lat = frame.lattice
        if (lat.views_y, lat.views_x, lat.height, lat.width) != (reference.views_y, reference.views_x,
                                                                 reference.height, reference.width):
            raise InputError(f"scene {spec}: {child.name} has {lat.views_y}x{lat.views_x} views of "
                             f"{lat.width}x{lat.height} px, {folders[0].name} has {reference.views_y}x"
                             f"{reference.views_x} of {reference.width}x{reference.height}", field="scene")
    return frames
