"""Renderers behind one protocol (:class:`~hwdisplay.scenes.base.Scene`) and the scene specification.

A specification is ``builtin:NAME[?key=value&…]`` for a procedural scene, ``builtin:cornell`` or a Mitsuba 3
scene file ``PATH.xml`` for a physically based one (:mod:`hwdisplay.scenes.rendered`), or a path (with optional
``?key=value`` options) for a light field on disk (``height`` and ``width`` resample its views:
:func:`hwdisplay.scenes.fitted.open_resampled`).
"""

from __future__ import annotations

from urllib.parse import parse_qsl

from hwdisplay import registry
from hwdisplay.errors import InputError
from hwdisplay.memory import check_allocation
from hwdisplay.scenes.base import Scene
from hwdisplay.scenes.procedural import BUILTIN, RENDERED_BUILTIN, open_builtin

__all__ = ["BUILTIN", "Scene", "open_scene", "open_target"]


def _rendered(path: str) -> bool:
    """Whether a specification's path names a scene Mitsuba 3 renders: ``builtin:cornell`` or a ``.xml`` file."""
    return path in {f"builtin:{name}" for name in RENDERED_BUILTIN} or path.lower().endswith(".xml")


def open_scene(spec: str) -> Scene:
    """Open the scene named by a specification string (see the module docstring)."""
    path, _, query = spec.partition("?")
    try:
        pairs = parse_qsl(query, keep_blank_values=True, strict_parsing=bool(query))
    except ValueError:
        raise InputError(f"scene {spec}: malformed options {query!r} (expected key=value&…)", field="scene") from None
    options = dict(pairs)
    if len(options) < len(pairs):
        twice = next(key for i, (key, _) in enumerate(pairs) if key in dict(pairs[:i]))
        raise InputError(f"scene {spec}: option {twice!r} given twice", field="scene")
    if _rendered(path):
        from hwdisplay.scenes.rendered import open_rendered

        return open_rendered(path, options, spec)
    if path.startswith("builtin:"):
        return open_builtin(path[len("builtin:"):], options, spec)
    from hwdisplay.scenes.fitted import open_resampled

    scene = open_resampled(path, options, spec)  # height and width: resampled (synth --prototype names it so)
    if query:  # named with its options, so that result.json's scene reopens these views (export, play --observe)
        scene.name = spec
    return scene


def open_target(spec: str, display: str) -> Scene:
    """The target of a run on ``display`` (a name of :mod:`hwdisplay.registry`): :func:`open_scene`, except that a
    2D display (``image_target``: pixel sharing) also takes a plain PNG or EXR image, and a display that holds
    images of the whole target (``target_bytes``) has them checked against the memory budget."""
    entry = registry.get(display)
    if entry.image_target and not (spec.startswith("builtin:") or _rendered(spec.partition("?")[0])):
        from hwdisplay.scenes.lightfield import open_image

        scene = open_image(spec)
    else:
        scene = open_scene(spec)
    if entry.target_bytes:  # pixel sharing: its pre-pass and solve hold images of the whole target
        lat = scene.lattice
        check_allocation(f"scene {spec}: an image of {lat.width} x {lat.height} pixels for {entry.label}",
                         lat.size * lat.channels * entry.target_bytes, field="scene")
    return scene
