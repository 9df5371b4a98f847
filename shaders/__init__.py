"""The GLSL sources of hwdisplay, shipped as package data so a non-editable install finds them too.

=================  ==========================================================================
``panel.vert``     a full-viewport triangle (no vertex buffer)
``panel.frag``     panel output: homography warp, per-channel inverse response LUT, dithering
``observer.frag``  the virtual observer: what an eye sees through stacked layers over M subframes
``sharing.frag``   the virtual observer of a pixel-sharing projector: the sum of its time steps
``camera.frag``    the virtual camera: each camera ray traced through the misplaced panel planes of a rig
=================  ==========================================================================
"""

from __future__ import annotations

from importlib import resources

SOURCES = ("panel.vert", "panel.frag", "observer.frag", "sharing.frag", "camera.frag")


def source(name: str, defines: dict[str, int] | None = None) -> str:
    """The text of the shader ``name`` (one of :data:`SOURCES`), with ``#define KEY VALUE`` lines for
    ``defines`` inserted after its ``#version`` line (compile-time specialisation)."""
    if name not in SOURCES:
        raise KeyError(f"unknown shader {name!r}; have {', '.join(SOURCES)}")
    text = resources.files(__name__).joinpath(name).read_text(encoding="utf-8")
    if not defines:
        return text
    version, _, rest = text.partition("\n")
    return "\n".join([version, *(f"#define {k} {int(v)}" for k, v in defines.items()), rest])
