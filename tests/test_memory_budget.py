"""The memory budget (hwdisplay/memory.py): every size read from input that would exhaust memory is one line
naming the input, the size it implies and the budget, before anything of that size is allocated."""

import struct
import zlib

import numpy as np
import OpenEXR
import pytest

from hwdisplay.cli import main
from hwdisplay.errors import InputError
from hwdisplay.memory import ENV_VAR, budget, check_allocation, default_budget, format_size, parse_size, set_budget


@pytest.fixture(autouse=True)
def _default_budget():
    yield
    set_budget(None)  # main() sets it per run; leave the process as it was


def one_line_error(capfd, argv, code=2):
    """Run ``hwdisplay argv`` in-process; assert the exit status and one line on standard error (file descriptor
    2, where libraries write too); return that line."""
    try:
        status = main(argv)
    except SystemExit as exit_:  # argparse's usage errors
        status = exit_.code
    err = capfd.readouterr().err
    assert status == code, err
    assert len(err.splitlines()) == 1 and "Traceback" not in err, err
    return err.strip()


def png_chunk(kind: bytes, data: bytes) -> bytes:
    return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))


def grey_png(path, width: int, height: int) -> None:
    """A valid 8-bit grey PNG of zeros, written by hand (zlib, row by row): small on disk at any size."""
    deflate, row, parts = zlib.compressobj(1), bytes(1 + width), []
    for _ in range(height):
        parts.append(deflate.compress(row))
    parts.append(deflate.flush())
    path.write_bytes(b"\x89PNG\r\n\x1a\n" + png_chunk(b"IHDR", struct.pack(">IIBBBBB", width, height, 8, 0, 0, 0, 0))
                     + png_chunk(b"IDAT", b"".join(parts)) + png_chunk(b"IEND", b""))


def test_sizes_parse_in_binary_units():
    assert parse_size("4G") == 4 << 30 and parse_size("512m") == 512 << 20 and parse_size("1.5GiB") == 3 << 29
    assert parse_size("1000000") == 1000000 and parse_size("2 KB") == 2048
    for bad in ("", "4x", "-1G", "0", "G"):
        with pytest.raises(ValueError):
            parse_size(bad)
    assert format_size(112 << 30) == "112.0 GiB" and format_size(800) == "800 B"


def test_the_budget_comes_from_the_option_the_environment_or_half_the_memory(monkeypatch):
    monkeypatch.delenv(ENV_VAR, raising=False)
    assert budget() == default_budget() > 0
    monkeypatch.setenv(ENV_VAR, "3G")
    assert budget() == 3 << 30
    set_budget(1 << 20)
    assert budget() == 1 << 20
    with pytest.raises(Exception, match=r"a\.png: 600 x 600 pixels needs 1\.0 MiB of memory, more than the budget "
                                        r"of 1\.0 MiB \(max_memory SIZE or HWDISPLAY_MAX_MEMORY"):
        check_allocation("a.png: 600 x 600 pixels", (1 << 20) + 1)
    check_allocation("exactly the budget", 1 << 20)


def test_a_bad_environment_budget_is_one_line(tmp_path, capfd, monkeypatch):
    monkeypatch.setenv(ENV_VAR, "lots")
    grey_png(tmp_path / "a.png", 8, 8)
    err = one_line_error(capfd, ["synth", "--display", "pixel-sharing", "--scene", str(tmp_path / "a.png"),
                                 "--out", str(tmp_path / "o")])
    assert err.startswith("hwdisplay synth: error: HWDISPLAY_MAX_MEMORY=lots: expected a size")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.png"]


def test_max_memory_is_an_option_of_every_subcommand(tmp_path, capfd):
    grey_png(tmp_path / "a.png", 64, 64)
    for argv in (["--max-memory", "10K", "synth"], ["synth", "--max-memory", "10K"]):
        err = one_line_error(capfd, [*argv, "--display", "pixel-sharing", "--scene", str(tmp_path / "a.png"),
                                     "--out", str(tmp_path / "o")])
        assert f"{tmp_path / 'a.png'}: a PNG of 64 x 64 pixels needs 76.0 KiB of memory" in err
        assert "more than the budget of 10.0 KiB" in err
    err = one_line_error(capfd, ["hdr", "play", str(tmp_path), "--virtual", "--max-memory", "lots"])
    assert "argument --max-memory: expected a size such as 4G" in err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.png"]


def test_an_exr_whose_display_window_is_huge_is_refused_from_its_header(tmp_path, capfd):
    path = tmp_path / "big.exr"
    header = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage,
              "displayWindow": ((0, 0), (99999, 99999))}
    OpenEXR.File(header, {"RGB": np.ones((4, 4, 3), np.float32)}).write(str(path))
    for argv in (["synth", "--display", "pixel-sharing", "--scene", str(path)],
                 ["synth", "--scene", f"{path}?views_y=1&views_x=1"], ["hdr", "synth", str(path)]):
        err = one_line_error(capfd, [*argv, "--out", str(tmp_path / "o"), "--max-memory", "4G"])
        assert f"{path}: an OpenEXR data window of 4 x 4 pixels x 3 channels in a display window of 100000 x 100000 " \
               "needs 223.5 GiB of memory, more than the budget of 4.0 GiB" in err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["big.exr"]


def test_builtin_sizes_are_checked_before_the_image_is_made(tmp_path, capfd):
    err = one_line_error(capfd, ["hdr", "synth", "builtin:hdr?height=100000&width=100000", "--out",
                                 str(tmp_path / "o")])
    assert "builtin:hdr?height=100000&width=100000: 1 frame(s) of 100000 x 100000 pixels needs 1.6 TiB" in err
    assert f"budget of {format_size(default_budget())}" in err
    err = one_line_error(capfd, ["synth", "--display", "pixel-sharing", "--scene",
                                 "builtin:edges?height=20000&width=20000", "--out", str(tmp_path / "o"),
                                 "--max-memory", "2G"])
    assert "an image of 20000 x 20000 pixels for pixel sharing needs 89.4 GiB" in err
    assert list(tmp_path.iterdir()) == []


def test_a_valid_20000_square_png_as_a_pixel_sharing_scene(tmp_path, capfd):
    path = tmp_path / "big.png"
    grey_png(path, 20000, 20000)
    err = one_line_error(capfd, ["synth", "--display", "pixel-sharing", "--scene", str(path), "--out",
                                 str(tmp_path / "o"), "--max-memory", "2G"])
    assert f"{path}: a PNG of 20000 x 20000 pixels needs 7.1 GiB of memory, more than the budget of 2.0 GiB" in err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["big.png"]


def test_a_pattern_field_wider_than_a_file_name(tmp_path, capfd):
    err = one_line_error(capfd, ["synth", "--scene", str(tmp_path / "v_{y}_{x:>1000000000}.png"), "--out",
                                 str(tmp_path / "o")])
    assert "field {x:>1000000000} pads to 1000000000 characters, more than a file name may have (255)" in err


def test_a_prototype_lcd_of_60000_square(tmp_path, capfd):
    (tmp_path / "p.toml").write_text("[[panels]]\nname = 'lcd'\nresolution = [60000, 60000]\n"
                                     "[backlight]\nurl = 'virtual'\nleds = [4, 2]\n")
    err = one_line_error(capfd, ["hdr", "synth", "builtin:hdr?height=8&width=8", "--prototype",
                                 str(tmp_path / "p.toml"), "--out", str(tmp_path / "o"), "--max-memory", "8G"])
    assert f"{tmp_path / 'p.toml'}: panels[0].resolution 60000x60000 needs 221.3 GiB of memory, more than the " \
           "budget of 8.0 GiB" in err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["p.toml"]


def test_the_default_budget_under_an_address_space_limit_is_half_of_it(tmp_path):
    """The audit ran under ``ulimit -v``: a default of half the physical memory let the 20000² PNG through to a
    ``MemoryError``; under a limit the default is half of it (here 4 GiB: 2 GiB), so the PNG is one line."""
    import os
    import resource
    import subprocess
    import sys

    path = tmp_path / "big.png"
    grey_png(path, 12000, 12000)
    env = {k: v for k, v in os.environ.items() if k != ENV_VAR}
    limit = 4 << 30
    done = subprocess.run(
        [sys.executable, "-c", "import sys; from hwdisplay.memory import default_budget; print(default_budget()); "
         "from hwdisplay.cli import main; sys.exit(main(sys.argv[1:]))", "synth", "--display", "pixel-sharing",
         "--scene", str(path), "--out", str(tmp_path / "o")], env=env, capture_output=True, text=True, timeout=120,
        preexec_fn=lambda: resource.setrlimit(resource.RLIMIT_AS, (limit, limit)))
    assert int(done.stdout.split()[0]) == limit // 2
    assert done.returncode == 2 and done.stderr == (
        f"hwdisplay synth: error: {path}: a PNG of 12000 x 12000 pixels needs 2.5 GiB of memory, more than the budget "
        "of 2.0 GiB (--max-memory SIZE or HWDISPLAY_MAX_MEMORY to change it)\n")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["big.png"]


PLANES = "builtin:planes?views_y=2&views_x=2&height=20000&width=20000"


@pytest.mark.parametrize("options, needs", [
    (["--layer-depths", "1,-1"], "for a dual-layer display of rank 3 with --method adaptive needs 80.5 GiB"),
    # 4e8 px x 3 x 3 x (2·4 + 16) B; without --layer-depths the 9 placements tried, each with its display
    ([], "for 9 dual-layer displays of rank 3 at once (the layer placements tried without --layer-depths) with "
         "--method adaptive needs 724.2 GiB"),
    (["--rank", "auto", "--layer-depths", "1,-1", "--dtype", "float64"],
     "for 6 dual-layer displays of rank 1-6 at once (the counts tried for --rank auto) with --method adaptive needs "
     "751.0 GiB"),  # 4e8 x (1 + … + 6) x 3 x (2·8 + 16) B
    (["--display", "multilayer", "--layers", "5", "--layer-depths", "1,0,-1,-2,-3"],
     "for a multilayer display of 5 layers with --method adaptive needs 44.7 GiB"),  # 4e8 x 5 x 3 x 8 B
    (["--display", "multilayer", "--layers", "auto"], "for 9 multilayer displays of 4 layers at once (the layer "
                                                      "placements tried without --layer-depths) with --method "
                                                      "adaptive needs 321.9 GiB"),
    (["--layer-scale", "0.5", "--method", "full", "--layer-depths", "1,-1"],
     "for a dual-layer display of rank 3 with --method full needs 139.3 GiB"),  # 1e8 x 216 B + 2 x 1.6e9 x 40 B
])
def test_a_run_on_a_large_lattice_is_refused_before_any_work(tmp_path, capfd, options, needs):
    """The audit's 2 × 2 views of 20000² (a ``MemoryError`` in the check of identical views, even with
    ``--max-memory 2G``): the layers, and for ``full`` every ray twice, are counted from the lattice alone."""
    err = one_line_error(capfd, ["synth", "--scene", PLANES, *options, "--out", str(tmp_path / "o"),
                                 "--max-memory", "2G"])
    assert err == f"hwdisplay synth: error: --scene {PLANES}: 2 x 2 views of 20000 x 20000 pixels {needs} of " \
                  "memory, more than the budget of 2.0 GiB (--max-memory SIZE or HWDISPLAY_MAX_MEMORY to change it)"
    assert list(tmp_path.iterdir()) == []


def test_full_on_a_lattice_whose_layers_fit_is_refused_for_its_rays(tmp_path, capfd):
    scene = "builtin:planes?views_y=2&views_x=2&height=500&width=500"  # layers 51.5 MiB, rays 2 stores x 38.1 MiB
    for argv in (["dryrun"], ["synth"]):  # the layers alone would fit
        err = one_line_error(capfd, [*argv, "--scene", scene, "--out", str(tmp_path / "o"), "--max-memory", "100M",
                                     "--method", "full", "--layer-depths", "1,-1", "--quiet"])
        assert err == f"hwdisplay {argv[0]}: error: --scene {scene}: 2 x 2 views of 500 x 500 pixels for a " \
                      "dual-layer display of rank 3 with --method full needs 127.8 MiB of memory, more than the " \
                      "budget of 100.0 MiB (--max-memory SIZE or HWDISPLAY_MAX_MEMORY to change it)"
    assert list(tmp_path.iterdir()) == []


def test_the_library_checks_its_own_allocations():
    """Without the command line: a display's layers (with their margin), the strata, a pixel-sharing display's
    images and a ray store's merge."""
    from hwdisplay.displays.dual_layer import DualLayerDisplay
    from hwdisplay.displays.multilayer import MultilayerDisplay
    from hwdisplay.displays.pixel_sharing import PixelSharingDisplay
    from hwdisplay.rays import RayLattice, RayStore
    from hwdisplay.sampling import StratifiedSampler

    lattice = RayLattice(3, 3, 1000, 1000)
    set_budget(100 << 20)
    with pytest.raises(InputError, match=r"^a dual-layer display of rank 2: two layers of 1002 x 1002 pixels x 3 "
                                         r"channels needs 137\.9 MiB of memory, more than the budget of 100\.0 MiB"):
        DualLayerDisplay(lattice, 2, (1.0, -1.0))  # 1002² x 2 x 3 x (2·4 + 16) B
    with pytest.raises(InputError, match=r"^a multilayer display of 4 layers of 1000 x 1000 pixels x 3 channels "
                                         r"needs 91\.6 MiB .* budget of 80\.0 MiB"):
        set_budget(80 << 20)
        MultilayerDisplay(lattice, (0.0,) * 4)
    with pytest.raises(InputError, match=r"^strata \(1, 1, 1, 1, 1\): 9000000 strata of the lattice needs 549\.3 "
                                         r"MiB"):
        StratifiedSampler(lattice, 100, lambda index: np.zeros(index.shape, bool), (1, 1, 1, 1, 1))
    set_budget(80 << 20)
    with pytest.raises(InputError, match=r"^a pixel-sharing display of an image of 1000 x 400 pixels x 3 channels "
                                         r"needs 91\.6 MiB"):  # 4e5 x 3 x 80 B
        PixelSharingDisplay(RayLattice(1, 1, 400, 1000))
    store = RayStore(3)
    for block in range(4):
        store.add(np.arange(block * 100000, (block + 1) * 100000), np.zeros((100000, 3), np.float32))
    set_budget(10 << 20)
    with pytest.raises(InputError, match=r"^the rays rendered and stored \(500000 rays x 3 channels; ray_budget "
                                         r"limits them\) needs 19\.1 MiB of memory, more than the budget of 10\.0 MiB"):
        store.add(np.arange(400000, 500000), np.zeros((100000, 3), np.float32))  # the fifth pending: merged


def test_the_check_of_identical_views_reads_a_view_in_chunks(monkeypatch):
    """A view of 1000² read whole holds its 1e6 indices and radiance (20 MiB a view, a ``MemoryError`` at
    20000²); in chunks of 16384 rays, a fraction of one."""
    import tracemalloc

    from hwdisplay import content
    from hwdisplay.rays import RayLattice
    from hwdisplay.scenes.base import Scene

    class Flat(Scene):
        """The same grey in every view, but for one pixel of the last view near its end."""

        def __init__(self, odd: int) -> None:
            super().__init__(RayLattice(1, 2, 1000, 1000), "flat")
            self.odd = odd

        def _radiance(self, index):
            values = np.full((index.size, 3), 0.5, np.float32)
            values[index == self.odd] = 1.0
            return values

    monkeypatch.setattr(content, "CHUNK_RAYS", 1 << 14)
    tracemalloc.start()
    try:
        assert content.views_identical(Flat(-1))
        assert not content.views_identical(Flat(2 * 1000 * 1000 - 7))
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert peak < 4 << 20, format_size(peak)


def test_the_audit_case_under_an_address_space_limit(tmp_path):
    """As the audit ran it: ``ulimit -v`` of about 6 GB, the default budget (half of it)."""
    import os
    import resource
    import subprocess
    import sys

    env = {k: v for k, v in os.environ.items() if k != ENV_VAR}
    limit = 6_000_000 << 10
    done = subprocess.run([sys.executable, "-m", "hwdisplay.cli", "synth", "--scene", PLANES, "--out",
                           str(tmp_path / "o")], env=env, capture_output=True, text=True, timeout=120,
                          preexec_fn=lambda: resource.setrlimit(resource.RLIMIT_AS, (limit, limit)))
    assert done.returncode == 2 and done.stderr == (
        f"hwdisplay synth: error: --scene {PLANES}: 2 x 2 views of 20000 x 20000 pixels for 9 dual-layer displays of "
        "rank 3 at once (the layer placements tried without --layer-depths) with --method adaptive needs 724.2 GiB "
        f"of memory, more than the budget of {format_size(limit // 2)} "
        "(--max-memory SIZE or HWDISPLAY_MAX_MEMORY to change it)\n")
    assert list(tmp_path.iterdir()) == []


def test_an_animation_counts_the_layers_of_every_frame(tmp_path, capfd):
    """``animate`` keeps each frame's display until the result is written: 2 frames, twice one frame's layers."""
    scene = "builtin:moving?frames=2&height=20000&width=20000"
    err = one_line_error(capfd, ["animate", "--scene", scene, "--out", str(tmp_path / "o"), "--max-memory", "2G"])
    assert err == f"hwdisplay animate: error: --scene {scene}: 2 frames of 9 x 9 views of 20000 x 20000 pixels for a " \
                  "dual-layer display of rank 3 with --method adaptive needs 160.9 GiB of memory, more than the " \
                  "budget of 2.0 GiB (--max-memory SIZE or HWDISPLAY_MAX_MEMORY to change it)"
    assert list(tmp_path.iterdir()) == []
