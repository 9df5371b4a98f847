"""The GLSL sources of hwdisplay, shipped as package data so a non-editable install finds them too.

=================  ==========================================================================
``panel.vert``     a full-viewport triangle (no vertex buffer)
``panel.frag``     panel output: homography warp, per-channel inverse response LUT, dithering
``observer.frag``  the virtual observer: what an eye sees through stacked layers over M subframes
=================  ==========================================================================
"""

from __future__ import annotations

from importlib import resources

SOURCES = ("panel.vert", "panel.frag", "observer.frag")


def source(name: str) -> str:
    """The text of the shader ``name`` (one of :data:`SOURCES`)."""
    if name not in SOURCES:
        raise KeyError(f"unknown shader {name!r}; have {', '.join(SOURCES)}")
    return resources.files(__name__).joinpath(name).read_text(encoding="utf-8")
