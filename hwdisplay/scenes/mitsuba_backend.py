"""Mitsuba 3's backend for rendered scenes (issue 19, item 3): which variant renders, and where its libraries are.

Variant choice (:func:`variant_candidates`): ``cuda_ad_rgb`` where the Mitsuba build has it and Dr.Jit finds a
working CUDA device, then ``llvm_ad_rgb`` where a ``libLLVM`` of version :data:`MIN_LLVM` or newer is found;
the first that compiles and runs a kernel is used. ``HWDISPLAY_MITSUBA_VARIANT`` (or a render worker's
parent, :class:`~hwdisplay.scenes.workers.SceneSource`) names one instead.

Dr.Jit's LLVM backend needs ``libLLVM`` 16 or newer (Debian 12's default 15 aborts on a missing instruction);
:func:`find_libllvm` looks in the usual library folders and sets ``DRJIT_LIBLLVM_PATH`` before Mitsuba is
imported, unless it is set already. A backend that cannot load is a one-line
:class:`~hwdisplay.errors.DeviceError` naming what to install.
"""

from __future__ import annotations

import ctypes.util
import logging
import os
import re
from collections.abc import Sequence
from glob import glob
from types import ModuleType

from hwdisplay.errors import DeviceError

#: The oldest LLVM whose ``libLLVM`` Dr.Jit's LLVM backend runs on (15 lacks ``fminimum`` on x86).
MIN_LLVM = 16
#: Where distributions put ``libLLVM`` (the versioned ``/usr/lib/llvm-N/lib`` folders are searched too).
LIBRARY_DIRS = ("/usr/lib/x86_64-linux-gnu", "/usr/lib/aarch64-linux-gnu", "/usr/lib64", "/usr/lib",
                "/usr/local/lib", "/opt/homebrew/opt/llvm/lib", "/usr/local/opt/llvm/lib")
LLVM_INSTALL = ("install libLLVM 16 or newer (Debian 12: apt-get install libllvm19; elsewhere the distribution's "
                "libllvm16-or-newer package), or point DRJIT_LIBLLVM_PATH at one")
MITSUBA_INSTALL = "pip install 'mitsuba>=3.7,<4'"
VARIANT_ENV = "HWDISPLAY_MITSUBA_VARIANT"
#: The Mitsuba variants a scene renders with (vectorised, RGB), preferred first where both work.
VARIANTS = ("cuda_ad_rgb", "llvm_ad_rgb")

_LIBLLVM = re.compile(r"libLLVM(?:-(\d+)[^/]*\.so[.\d]*|\.so\.(\d+)[.\d]*|\.(\d+)[.\d]*\.dylib)$")
_log = logging.getLogger(__name__)
_backend: tuple[ModuleType, ModuleType, str] | None = None


def find_libllvm(dirs: Sequence[str] | None = None) -> str | None:
    """The newest ``libLLVM`` of version :data:`MIN_LLVM` or later (``libLLVM.so.N[.M]``, ``libLLVM-N.so``,
    ``libLLVM.N.dylib``) in ``dirs``, by default :data:`LIBRARY_DIRS` and ``/usr/lib/llvm-N/lib``; else ``None``."""
    found = []
    for folder in dirs if dirs is not None else (*LIBRARY_DIRS, *sorted(glob("/usr/lib/llvm-*/lib"))):
        for path in glob(os.path.join(folder, "libLLVM*")):
            version = _llvm_version(path)
            if version is not None and version >= MIN_LLVM and os.path.isfile(path):
                found.append((version, path))
    return max(found)[1] if found else None


def _llvm_version(path: str) -> int | None:
    """The major version in a ``libLLVM`` file name, ``None`` for another name."""
    match = _LIBLLVM.search(path)
    return int(next(g for g in match.groups() if g)) if match else None


def variant_candidates(available: Sequence[str], cuda: bool, llvm: str | None,
                       wanted: str | None = None) -> list[str]:
    """The Mitsuba variants to try, best first.

    Parameters
    ----------
    available
        The variants the Mitsuba build has (``mitsuba.variants()``).
    cuda
        Whether Dr.Jit has a working CUDA device (``drjit.has_backend(drjit.JitBackend.CUDA)``).
    llvm
        The ``libLLVM`` the LLVM backend would load (``None``: none of version :data:`MIN_LLVM` or newer).
    wanted
        One of :data:`VARIANTS` asked for by name (``HWDISPLAY_MITSUBA_VARIANT``, a render worker's parent): the
        only one considered.

    Returns
    -------
    list of str
        Those of :data:`VARIANTS` (or ``wanted``) in the build whose device works, ``cuda_ad_rgb`` first.
    """
    usable = {"cuda_ad_rgb": cuda, "llvm_ad_rgb": llvm is not None}
    return [variant for variant in ([wanted] if wanted else VARIANTS) if usable[variant] and variant in available]


def _import_mitsuba(llvm: str | None) -> tuple[ModuleType, ModuleType]:
    """Import Dr.Jit and Mitsuba with ``DRJIT_LIBLLVM_PATH`` set to ``llvm`` (unless set), or a one-line error."""
    if llvm is not None:
        os.environ.setdefault("DRJIT_LIBLLVM_PATH", llvm)
    try:
        import drjit as dr
        import mitsuba as mi
    except ImportError as error:
        raise DeviceError(f"Mitsuba 3 is not installed ({error}): {MITSUBA_INSTALL}") from None
    return mi, dr


def load_backend(variant: str | None = None) -> tuple[ModuleType, ModuleType, str]:
    """Import Mitsuba 3 and Dr.Jit with a working variant, once per process: ``(mitsuba, drjit, variant)``.

    Parameters
    ----------
    variant
        The variant to render with (``None``: ``HWDISPLAY_MITSUBA_VARIANT``, else the best of
        :func:`variant_candidates` that compiles and runs a kernel).

    Raises
    ------
    DeviceError
        Mitsuba is not installed, or no variant's backend loads: naming what to install; or this process
        renders with another variant than ``variant`` already.
    """
    global _backend
    named = variant or os.environ.get(VARIANT_ENV)
    label = f"Mitsuba variant {named}" if variant else f"{VARIANT_ENV}={named}: that Mitsuba variant"
    if named and named not in VARIANTS:
        raise DeviceError(f"{label} is not one hwdisplay renders with ({' or '.join(VARIANTS)})")
    if _backend is not None:
        if variant and variant != _backend[2]:
            raise DeviceError(f"this process renders with Mitsuba variant {_backend[2]}, not {variant}")
        return _backend
    llvm = os.environ.get("DRJIT_LIBLLVM_PATH") or find_libllvm()
    if (_llvm_version(llvm or "") or MIN_LLVM) < MIN_LLVM:  # the user's, by its name
        raise DeviceError(f"DRJIT_LIBLLVM_PATH={llvm} is LLVM {_llvm_version(llvm)}, on which Mitsuba's CPU backend "
                          f"aborts: {LLVM_INSTALL}")
    if llvm is None and ctypes.util.find_library("cuda") is None:  # Dr.Jit would load an LLVM 15 and abort
        raise DeviceError(f"Mitsuba's CPU backend needs libLLVM >= {MIN_LLVM} and none was found: {LLVM_INSTALL}")
    mi, dr = _import_mitsuba(llvm)
    for candidate in variant_candidates(mi.variants(), dr.has_backend(dr.JitBackend.CUDA), llvm, named):
        try:
            mi.set_variant(candidate)
            dr.eval(mi.Float(1.0) + 1.0)  # the backend compiles and runs a kernel
        except (ImportError, RuntimeError, AttributeError) as error:
            _log.debug("Mitsuba variant %s failed: %s", candidate, error)
            continue
        _route_log(mi)
        _backend = (mi, dr, candidate)
        return _backend
    if named:
        need = LLVM_INSTALL if named == "llvm_ad_rgb" else "it needs a working CUDA device and driver"
        raise DeviceError(f"{label} does not load here: {need}")
    if not set(VARIANTS) & set(mi.variants()):
        raise DeviceError(f"this Mitsuba build has neither of {' and '.join(VARIANTS)}: {MITSUBA_INSTALL}")
    raise DeviceError(f"no Mitsuba backend loads here (CUDA: no working device; LLVM: {llvm or 'none found'}): "
                      f"{LLVM_INSTALL}")


def _route_log(mi: ModuleType) -> None:
    """Mitsuba's warnings as this package's one-line log records (the command line prints them as warnings)."""

    class Appender(mi.Appender):
        def append(self, level, text):
            if level >= mi.LogLevel.Warn:
                _log.warning("Mitsuba: %s", " ".join(text.split()))

        def log_progress(self, *args):
            pass

    logger = mi.logger()
    for setting in ("set_has_date", "set_has_thread", "set_has_class"):
        getattr(logger.formatter(), setting)(False)
    logger.clear_appenders()
    logger.add_appender(Appender())
