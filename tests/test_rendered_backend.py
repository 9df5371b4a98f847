"""Mitsuba 3's backend (hwdisplay.scenes.mitsuba_backend, issue 19 item 3): the CUDA variant chosen where a CUDA
device works, else the LLVM one on a libLLVM >= 16; a device that fails falls back; a render worker renders with
its parent's variant; a backend that cannot load is one line naming what to install. No GPU here: the CUDA
choice is checked on Mitsuba's real variant list and on injected ones, and Dr.Jit's CUDA report is injected (on a
machine whose CUDA device works, the fallback test makes its variant fail)."""

from __future__ import annotations

import pytest

from hwdisplay.errors import DeviceError
from hwdisplay.scenes import mitsuba_backend, open_scene
from hwdisplay.scenes.mitsuba_backend import VARIANTS, find_libllvm, load_backend, variant_candidates
from hwdisplay.scenes.workers import SceneSource

LLVM = "/usr/lib/x86_64-linux-gnu/libLLVM.so.19.1"
SMALL = "builtin:cornell?views_y=3&views_x=3&height=8&width=8&spp=1"


@pytest.fixture
def fresh(monkeypatch):
    """The real backend loaded once, then forgotten for this test (restored after it, with Mitsuba's variant),
    so that :func:`load_backend` chooses again; Mitsuba and Dr.Jit stay imported."""
    mi, dr, variant = load_backend()
    set_variant = mi.set_variant  # the real one: a test may replace it (undone after this fixture's end)
    monkeypatch.setattr(mitsuba_backend, "_backend", None)
    monkeypatch.delenv(mitsuba_backend.VARIANT_ENV, raising=False)
    yield mi, dr
    set_variant(variant)  # a test's choice (llvm_ad_rgb) is not left under a process that renders with CUDA


def test_the_variant_is_cuda_where_a_device_works_on_mitsubas_real_variant_list():
    mi, _, _ = load_backend()
    real = mi.variants()
    assert set(VARIANTS) <= set(real)  # the registry's wheel has both
    assert variant_candidates(real, cuda=True, llvm=LLVM) == ["cuda_ad_rgb", "llvm_ad_rgb"]
    assert variant_candidates(real, cuda=False, llvm=LLVM) == ["llvm_ad_rgb"]
    assert variant_candidates(real, cuda=True, llvm=None) == ["cuda_ad_rgb"]
    assert variant_candidates(real, cuda=False, llvm=None) == []
    assert variant_candidates(real, cuda=True, llvm=LLVM, wanted="llvm_ad_rgb") == ["llvm_ad_rgb"]
    assert variant_candidates(real, cuda=False, llvm=LLVM, wanted="cuda_ad_rgb") == []  # no device: not tried


@pytest.mark.parametrize("available, cuda, llvm, expected", [
    (["scalar_rgb", "cuda_ad_rgb"], True, LLVM, ["cuda_ad_rgb"]),  # a build without the LLVM backend
    (["scalar_rgb", "cuda_ad_rgb"], False, LLVM, []),
    (["scalar_rgb", "llvm_ad_rgb", "cuda_ad_spectral"], True, LLVM, ["llvm_ad_rgb"]),  # CUDA, but not in RGB
    (["cuda_ad_rgb", "llvm_ad_rgb"], True, LLVM, ["cuda_ad_rgb", "llvm_ad_rgb"]),
    (["llvm_ad_rgb", "cuda_ad_rgb"], True, LLVM, ["cuda_ad_rgb", "llvm_ad_rgb"]),  # the preference, not the order
    (["scalar_rgb", "scalar_spectral"], True, LLVM, []),
], ids=["cuda-only-build", "cuda-only-build-no-device", "no-cuda-rgb", "both", "both-reversed", "scalar-only"])
def test_the_variant_choice_on_injected_variant_lists(available, cuda, llvm, expected):
    assert variant_candidates(available, cuda, llvm) == expected


def test_this_machine_renders_with_cuda_where_a_device_works_else_llvm():
    _, dr, variant = load_backend()
    assert variant == ("cuda_ad_rgb" if dr.has_backend(dr.JitBackend.CUDA) else "llvm_ad_rgb")
    assert open_scene(SMALL).metadata["variant"] == variant


def test_a_cuda_device_that_fails_its_first_kernel_falls_back_to_llvm(fresh, monkeypatch, caplog):
    mi, dr = fresh
    if dr.has_backend(dr.JitBackend.CUDA):  # a machine whose CUDA device works: its variant made to fail
        set_variant = mi.set_variant

        def failing(variant: str) -> None:
            if variant == "cuda_ad_rgb":
                raise RuntimeError("cuda_ad_rgb: injected failure")
            set_variant(variant)

        monkeypatch.setattr(mi, "set_variant", failing)
    monkeypatch.setattr(dr, "has_backend", lambda backend: True)  # Dr.Jit claims a CUDA device; here none works
    with caplog.at_level("DEBUG", logger="hwdisplay.scenes.mitsuba_backend"):
        assert load_backend()[2] == "llvm_ad_rgb"
    assert "Mitsuba variant cuda_ad_rgb failed" in caplog.text  # tried first
    assert mi.variant() == "llvm_ad_rgb"


def test_a_render_worker_renders_with_its_parents_variant(fresh):
    parent = open_scene(SMALL)  # loads the backend again (llvm_ad_rgb here)
    source = SceneSource.of(parent)
    assert source.variant == parent.variant == parent.metadata["variant"]
    assert source.open().variant == parent.variant
    assert SceneSource.of(open_scene("builtin:planes?views_y=3&views_x=3&height=8&width=8")).variant is None
    other = next(variant for variant in VARIANTS if variant != parent.variant)  # a parent on another kind of node
    elsewhere = SceneSource(source.spec, source.display, source.lattice, variant=other)
    with pytest.raises(DeviceError, match=rf"^a render worker cannot render builtin:cornell\S+ as the parent does: "
                                          rf"this process renders with Mitsuba variant {parent.variant}, not {other}$"):
        elsewhere.open()


def test_a_named_variant_that_cannot_load_is_one_line(fresh, monkeypatch):
    monkeypatch.setattr(fresh[1], "has_backend", lambda backend: False)  # no CUDA device, as here
    with pytest.raises(DeviceError, match=r"^Mitsuba variant cuda_ad_rgb does not load here: it needs a working "
                                          r"CUDA device and driver$"):
        load_backend("cuda_ad_rgb")  # a render worker on a node without a GPU, its parent on one
    monkeypatch.setenv(mitsuba_backend.VARIANT_ENV, "scalar_rgb")
    with pytest.raises(DeviceError, match=r"^HWDISPLAY_MITSUBA_VARIANT=scalar_rgb: that Mitsuba variant is not one "
                                          r"hwdisplay renders with \(cuda_ad_rgb or llvm_ad_rgb\)$"):
        load_backend()


def test_no_variant_loading_is_one_line_naming_what_to_install(fresh, monkeypatch):
    mi, dr = fresh
    monkeypatch.setattr(dr, "has_backend", lambda backend: False)  # no CUDA device, as here
    monkeypatch.setattr(mitsuba_backend, "find_libllvm", lambda: None)
    monkeypatch.delenv("DRJIT_LIBLLVM_PATH", raising=False)
    monkeypatch.setattr(mitsuba_backend.ctypes.util, "find_library", lambda name: "libcuda.so.1")  # a driver only
    with pytest.raises(DeviceError) as error:
        load_backend()
    assert str(error.value) == ("no Mitsuba backend loads here (CUDA: no working device; LLVM: none found): install "
                                "libLLVM 16 or newer (Debian 12: apt-get install libllvm19; elsewhere the "
                                "distribution's libllvm16-or-newer package), or point DRJIT_LIBLLVM_PATH at one")
    monkeypatch.setenv("DRJIT_LIBLLVM_PATH", LLVM)
    monkeypatch.setattr(mi, "variants", lambda: ["scalar_rgb", "scalar_spectral"])  # a build without them
    with pytest.raises(DeviceError, match=r"^this Mitsuba build has neither of cuda_ad_rgb and llvm_ad_rgb: "
                                          r"pip install 'mitsuba>=3.7,<4'$"):
        load_backend()


def test_find_libllvm_takes_the_newest_llvm_16_or_later(tmp_path):
    for name in ("libLLVM-15.so.1", "libLLVM.so.18.1", "libLLVM-17.so", "libLLVM.so.19.1", "libLLVMSupport.a"):
        (tmp_path / name).write_bytes(b"")
    assert find_libllvm((str(tmp_path),)) == str(tmp_path / "libLLVM.so.19.1")
    for name in ("libLLVM.so.18.1", "libLLVM-17.so", "libLLVM.so.19.1"):
        (tmp_path / name).unlink()
    assert find_libllvm((str(tmp_path),)) is None  # 15 lacks an instruction Dr.Jit emits


def test_no_llvm_and_no_cuda_is_one_line_naming_what_to_install(monkeypatch):
    monkeypatch.setattr(mitsuba_backend, "_backend", None)
    monkeypatch.setattr(mitsuba_backend, "find_libllvm", lambda: None)
    monkeypatch.setattr(mitsuba_backend.ctypes.util, "find_library", lambda name: None)
    monkeypatch.delenv("DRJIT_LIBLLVM_PATH", raising=False)
    with pytest.raises(DeviceError, match="apt-get install libllvm19") as error:
        load_backend()
    assert "\n" not in str(error.value)
    monkeypatch.setenv("DRJIT_LIBLLVM_PATH", "/usr/lib/x86_64-linux-gnu/libLLVM-15.so.1")
    with pytest.raises(DeviceError, match=r"^DRJIT_LIBLLVM_PATH=\S+ is LLVM 15, on which Mitsuba's CPU backend aborts"):
        load_backend()
