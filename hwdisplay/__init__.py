"""hwdisplay: adaptive image synthesis for compressive displays, and the drivers that show the result.

The data flow (see ``docs/architecture.md``): scene → renderer → sampler → display model → synthesis
loop → display parameters → output.

The Python API (README, "Python API"), imported on first use so that ``import hwdisplay`` stays cheap:

- :func:`open_scene`, :func:`scene_from_array`: a scene from a specification or an array;
- :func:`make_display`: a display by name (``dual-layer``, ``multilayer``, ``pixel-sharing``);
- :func:`synthesize` with :class:`SynthesisOptions`: Algorithm 1 or 2, a :class:`SynthesisResult`;
- :func:`write_result`, :func:`read_result`: a result directory;
- :func:`play_virtual`: a result on the virtual panel, judged by the virtual observer.
"""

from __future__ import annotations

__version__ = "0.1.0"

#: Where each name of the API lives.
_SOURCES = {"open_scene": "hwdisplay.api", "scene_from_array": "hwdisplay.api", "make_display": "hwdisplay.api",
            "read_result": "hwdisplay.api", "play_virtual": "hwdisplay.api", "StoredResult": "hwdisplay.api",
            "solve_on_panels": "hwdisplay.api",
            "synthesize": "hwdisplay.synthesis", "SynthesisOptions": "hwdisplay.synthesis",
            "SynthesisResult": "hwdisplay.synthesis", "write_result": "hwdisplay.io.results",
            "InputError": "hwdisplay.errors", "DeviceError": "hwdisplay.errors"}

__all__ = ["__version__", *_SOURCES]


def __getattr__(name: str) -> object:
    """The API's names, imported from their modules on first use."""
    if name not in _SOURCES:
        raise AttributeError(f"module 'hwdisplay' has no attribute {name!r}")
    from importlib import import_module

    value = getattr(import_module(_SOURCES[name]), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted({*globals(), *_SOURCES})
