"""The README's commands, run as written on content the program did not make (issue 18): HCI folders written
from ``builtin:planes`` at three disparity ranges (8-bit sRGB PNGs; only the ±0.8 folder's ``parameters.cfg``
gives ``disp_min``/``disp_max``), a light field rendered by Mitsuba 3 and written as an HCI folder, a sequence
of such folders, a PNG photograph and a lossy EXR made from the render. Each command is taken from the README's
code blocks and given one of these in place of its built-in scene (``--scene``, the image, the result
directories under a temporary folder); the assertions are what the README says of it, with the figures it
states for such content.

The folders are small (7 × 7 views of 32 × 24 px; the render 5 × 5 views of 64 × 48 px) so that the module
stays within a few CPU-seconds: the convergence and density figures are not drawn (``hwdisplay.plots._save``
writes a 1-pixel PNG instead; ``tests/test_plots.py`` checks the figures), every other part is the real one.
"""

from __future__ import annotations

import contextlib
import io
import json
import re
import shlex
import warnings
from pathlib import Path

import numpy as np
import OpenEXR
import pytest
from test_selection import widest_within_noise
from undrawn import not_drawn

from benchmarks.placement import write_cards, write_hci
from hwdisplay import plots
from hwdisplay.animation import FrameScene
from hwdisplay.cli import main
from hwdisplay.errors import DeviceError
from hwdisplay.io.images import write_png
from hwdisplay.scenes import open_scene

README = Path(__file__).resolve().parents[1] / "README.md"
#: The folders' scene (``depth``: disparity per view step) and whether parameters.cfg gives the range.
FOLDER_SCENE = "builtin:planes?views_y=7&views_x=7&height=24&width=32&depth={depth}"
FOLDERS = ((0.3, False), (0.8, True), (1.6, False))
#: The Mitsuba render (benchmarks.placement's cards, 5 × 5 views of 64 × 48 px, 16 samples per ray).
CARDS = "views_y=5&views_x=5&width=64&spp=16&focus=5&baseline=0.06"
#: The sequence: builtin:moving's frames, each written as an HCI folder.
SEQUENCE = "builtin:moving?frames=2&views_y=5&views_x=5&height=24&width=32&speed=0.03"
#: README commands not run here, and why (each is run on built-in content by the test named).
NOT_RUN = {
    "--ray-address": "needs a Ray cluster (tests/test_render_workers.py runs it on a local one)",
    "--prototype": "makes or plays 1920 x 1080 layers for the example prototype (tests/test_prototype_synthesis.py), "
                   "or needs live panels (tests/test_live_window.py)",
    "udp://wled.local:21324": "needs a WLED controller on the network (tests/test_backlight_network.py)",
    "builtin:comet": "an HDR animation the program makes (tests/test_hdr.py)",
}


def readme_commands() -> list[list[str]]:
    """Every ``hwdisplay`` command line of the README's ``sh`` and ``bash`` blocks, continuation lines joined,
    comments dropped, without the leading ``.venv/bin/hwdisplay``."""
    commands = []
    for block in re.findall(r"```(?:sh|bash)\n(.*?)```", README.read_text(), re.S):
        for line in re.sub(r"\\\n\s*", " ", block).splitlines():
            for part in line.split(" ; "):
                words = shlex.split(part, comments=True)
                if words[:1] == [".venv/bin/hwdisplay"]:
                    commands.append(words[1:])
    return commands


def readme_command(*words: str) -> list[str]:
    """The one README command that holds all of ``words``."""
    found = [c for c in readme_commands() if all(w in c for w in words)]
    assert len(found) == 1, (words, found)
    return found[0]


def as_run(command: list[str], root: Path, scene: str | None = None, **words: str) -> list[str]:
    """``command`` with ``--scene``'s value replaced by ``scene``, the README's placeholders replaced by
    ``words`` (``image="…"`` for ``image.exr``, ``photo="…"`` for ``photo.png``), and its output paths
    (``results/…``, ``rec…/``) put under ``root``."""
    placeholders = {"image.exr": words.get("image"), "photo.png": words.get("photo"),
                    "path/to/hci_folder": scene, "path/to/sequence": scene}
    out = []
    for i, word in enumerate(command):
        if scene is not None and i and command[i - 1] == "--scene":
            word = scene
        elif placeholders.get(word) is not None:
            word = placeholders[word]
        elif word.startswith(("results/", "rec")):
            word = str(root / word)
        out.append(word)
    return out


def run(argv: list[str]) -> tuple[str, list[str]]:
    """``hwdisplay ARGV`` in this process (exit 0 asserted): its standard output and its ``hwdisplay:`` lines
    on standard error (the progress bar left out)."""
    stdout, stderr = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(stdout), contextlib.redirect_stderr(stderr), warnings.catch_warnings():
        warnings.simplefilter("always")  # whatever pytest's filters: the command line prints each as a line
        code = main(argv)
    lines = [line for line in stderr.getvalue().replace("\r", "\n").splitlines() if line.startswith("hwdisplay")]
    assert code == 0, (argv, stdout.getvalue(), lines)
    return stdout.getvalue(), lines


def record(result: str | Path) -> dict:
    return json.loads((Path(result) / "result.json").read_text())


@pytest.fixture(autouse=True, scope="module")
def no_figures():
    """The figures are written as a 1-pixel PNG (their drawing is most of a small run's time)."""
    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(plots, "_save", not_drawn)
        yield


@pytest.fixture(scope="module")
def folders(tmp_path_factory) -> dict[float, tuple[Path, tuple[float, float]]]:
    """The three HCI folders by disparity, with their true range (nearest, farthest)."""
    root = tmp_path_factory.mktemp("hci")
    out = {}
    for depth, with_range in FOLDERS:
        source = open_scene(FOLDER_SCENE.format(depth=depth))
        truth = source.depth_range()
        out[depth] = write_hci(source, root / f"planes-{depth:g}", truth if with_range else None), truth
    return out


def chose_line(stdout: str, command: str, source: str) -> re.Match:
    """The first line ``synth``/``dryrun`` print: the range with its source, the placement chosen, the rays."""
    found = re.match(rf"hwdisplay {command}: content depth range (\S+),(\S+) px/view \({source}\); layers (\S+),(\S+) "
                     r"chosen of 9 placements in \d+\.\d s; (\d+\.\d\d)% of the rays rendered for it \(the run's "
                     r"first samples\)\n", stdout)
    assert found, stdout
    return found


def check_choice(result: dict, stdout: str, command: str, source: str) -> None:
    """What the README's "What the display models" says is chosen, and recorded, without --layer-depths."""
    found = chose_line(stdout, command, source)
    assert result["depth_range_source"] == source and result["layer_depths_source"] == "chosen"
    assert [float(found[1]), float(found[2])] == pytest.approx(result["depth_range"], abs=0.006)
    placement = result["layer_placement"]
    candidates = [c["layer_depths"] for c in placement["candidates"]]
    depths = result["display_config"]["layer_depths"]
    assert len(candidates) == 9 and [depths[0], depths[-1]] in candidates  # a stack spreads over front and back
    rounds = max(len(c["estimates_db"]) for c in placement["candidates"])
    last = [c for c in placement["candidates"] if len(c["estimates_db"]) == rounds]
    # the widest within the noise of the last round's leader (tests/test_selection.py: the documented rule)
    assert widest_within_noise(last)["layer_depths"] == placement["layer_depths"]
    assert [float(found[3]), float(found[4])] == pytest.approx(placement["layer_depths"], abs=0.006)
    choice_rays = round(float(found[5]) / 100 * result["rays_total"])
    assert choice_rays <= result["rays_rendered"]  # counted in the run's rays


def check_target(result: dict, stdout: str, target: float) -> None:
    """A run given --target-psnr says whether it reached it, and why it stopped (Usage, "Stopping rules")."""
    reached = result["psnr_estimate_db"] >= target
    assert result["target_reached"] is reached
    summary = stdout.splitlines()[1]
    assert (f"target {target:.2f} dB not reached" in summary) is not reached, summary
    assert f"(stop: {result['stop_reason']})" in summary


def within(found, truth, tolerance: float) -> bool:
    return all(abs(f - t) <= tolerance * abs(t) for f, t in zip(found, truth, strict=True))


def test_synth_to_a_target_on_a_folder_says_what_it_chose_and_that_the_target_was_missed(folders, tmp_path):
    """``synth --scene path/to/hci_folder --target-psnr 30`` on the ±0.8 folder: the range from parameters.cfg
    (``file``), the placement chosen of nine; 30 dB is beyond this content (``full`` reaches 22.74 dB), so the run
    says the target was not reached and why. The result then plays on the virtual panel (the README's ``play
    results/hci --virtual``) and exports as quilts that reopen to the views."""
    folder = folders[0.8][0]
    out, _ = run(as_run(readme_command("synth", "path/to/hci_folder"), tmp_path, str(folder)))
    result = record(tmp_path / "results/hci")
    check_choice(result, out, "synth", "file")
    check_target(result, out, 30.0)
    assert result["depth_range"] == [0.8, -0.8] and result["target_reached"] is False
    assert "(target 30.00 dB not reached: --max-iterations ran out (stop: max-iterations))" in out
    out, _ = run(as_run(readme_command("play", "results/hci", "--virtual"), tmp_path))
    observed = json.loads((tmp_path / "results/hci/observer.json").read_text())
    assert abs(observed["psnr_db"] - result["psnr_estimate_db"]) < 3 * result["psnr_estimate_se_db"] + 0.5
    assert len(list((tmp_path / "rec").glob("front_*.png"))) == 20 * result["display_config"]["rank"]
    export = readme_command("export", "--quilt")
    out, _ = run(as_run(export, tmp_path))
    assert re.fullmatch(r"perceived views of row 3 as a 1 x 7 quilt -> (.*_qs1x7a1\.333\.png)\n", out), out
    out, _ = run(as_run(export, tmp_path) + ["--source", "target", "--out", str(tmp_path / "target.png")])
    quilt = open_scene(out.split(" -> ")[1].strip())
    views = open_scene(str(folder))
    lat = views.lattice
    row = np.concatenate([views.reference(lat.view_indices(0, 3, x)) for x in range(lat.views_x)])
    np.testing.assert_array_equal(quilt.reference(np.arange(quilt.lattice.size)), row)  # 8-bit levels exactly


def test_budgeted_and_full_synth_on_a_folder(folders, tmp_path):
    """The Usage block's ``--ray-budget 0.2`` runs (default batch, and ``--sampler stratified
    --samples-per-iteration 500``) and its ``--method full`` run, on the ±0.3 folder in place of the built-ins:
    the stratified sampler chosen for the dual-layer display, the choice's rays within half the budget and the
    runs within it, full stopping by itself (measured 0.06 dB under 30 fixed iterations, after 6)."""
    folder = str(folders[0.3][0])
    budget = readme_command("synth", "--ray-budget", "0.2", "results/slice")
    out, _ = run(as_run(budget, tmp_path, folder))
    result = record(tmp_path / "results/slice")
    check_choice(result, out, "synth", "estimated")
    assert result["options"]["sampler"] == "stratified" and result["stop_reason"] == "ray-budget"
    # without a budget the choice's first round would be 2000 rays here (no --samples-per-iteration); the budget
    # caps the choice's rays (range estimate, last round, held-out) at half of it (selection.EARLY_BUDGET_SHARE),
    # so the sampler has rays to place and the run keeps to the budget (measured: 10.0 %, then 7 iterations)
    chosen = round(float(chose_line(out, "synth", "estimated")[5]) / 100 * result["rays_total"])
    assert result["layer_placement"]["rays_per_round"] == [512, 1024] and chosen <= 0.1 * result["rays_total"]
    assert result["iterations"] > 1 and result["rays_rendered"] <= 0.2 * result["rays_total"]
    capped = readme_command("synth", "--sampler", "stratified", "--ray-budget", "0.2")
    out, _ = run(as_run(capped, tmp_path, folder))
    result = record(tmp_path / "results/slice-stratified")
    check_choice(result, out, "synth", "estimated")
    assert result["layer_placement"]["rays_per_round"] == [500, 1000]  # the first round is one batch
    assert result["rays_rendered"] <= 0.2 * result["rays_total"] and result["stop_reason"] == "ray-budget"
    full = readme_command("synth", "--method", "full", "results/full")
    out, _ = run(as_run(full, tmp_path, folder))
    result = record(tmp_path / "results/full")
    check_choice(result, out, "synth", "estimated")
    assert result["stop_reason"] == "converged" and result["iterations"] < 30  # 30 fixed: benchmarks.stops


def test_multilayer_stack_on_a_folder(folders, tmp_path):
    """The multilayer section's command on the ±1.6 folder: the four layers spread evenly between the chosen
    placement's front and back, the print-ready sheets at 600 dpi."""
    command = readme_command("synth", "--display", "multilayer")
    out, _ = run(as_run(command, tmp_path, str(folders[1.6][0])))
    result = record(tmp_path / "results/stack")
    check_choice(result, out, "synth", "estimated")
    assert within(result["depth_range"], folders[1.6][1], 0.15), result["depth_range"]
    depths = result["display_config"]["layer_depths"]
    assert len(depths) == 4 and np.allclose(np.diff(depths), (depths[-1] - depths[0]) / 3)
    assert [depths[0], depths[-1]] == pytest.approx(result["layer_placement"]["layer_depths"])
    assert result["options"]["sampler"] == "stratified" and result["psnr_db"] is not None
    sheets = sorted(p.name for p in (tmp_path / "results/stack/transparencies").glob("layer_*.png"))
    assert sheets == [f"layer_{n}.png" for n in range(4)]


def test_dryrun_on_the_folder_with_a_cfg_range(folders, tmp_path):
    """``dryrun`` (synth + play + report) on the ±0.8 folder: the range from parameters.cfg, and the virtual
    observer on the 8-bit panels within 0.01 dB of the numpy forward model, as the README says of the demo."""
    out, _ = run(as_run(readme_command("dryrun"), tmp_path, str(folders[0.8][0])))
    check_choice(record(tmp_path / "results/dry"), out, "dryrun", "file")
    found = re.search(r"virtual observer on the 8-bit panels: PSNR (\S+) dB over all views \(numpy forward model on "
                      r"the float layers: (\S+) dB\)", out)
    assert found and abs(float(found[1]) - float(found[2])) <= 0.01, out
    observed = json.loads((tmp_path / "results/dry/observer.json").read_text())
    assert np.shape(observed["view_psnr_db"]) == (7, 7)


def test_a_mitsuba_render_as_a_folder_and_its_centre_view_as_a_photograph(tmp_path):
    """A light field path-traced by Mitsuba 3 (benchmarks.placement's cards), written as an HCI folder without
    a range: the range estimated within 15 % of the renderer's first hits, the placement chosen; the target
    run says it was missed. Its centre view as ``photo.png`` on the pixel-sharing display (the README's
    ``--method full`` command): the shared panels beat the plain low-resolution display."""
    try:
        render = open_scene(f"{write_cards(tmp_path / 'cards.xml')}?{CARDS}")
    except DeviceError as error:  # no Mitsuba backend on this machine
        pytest.skip(str(error))
    folder = write_hci(render, tmp_path / "cards")
    out, _ = run(as_run(readme_command("synth", "path/to/hci_folder"), tmp_path, str(folder)))
    result = record(tmp_path / "results/hci")
    check_choice(result, out, "synth", "estimated")
    check_target(result, out, 30.0)
    assert within(result["depth_range"], render.depth_range(), 0.15), (result["depth_range"], render.depth_range())
    lat = render.lattice
    centre = render.reference(lat.view_indices(0, lat.views_y // 2, lat.views_x // 2))
    write_png(tmp_path / "photo.png", np.clip(centre.reshape(lat.height, lat.width, -1), 0, 1), bits=8, srgb=True)
    command = readme_command("synth", "--display", "pixel-sharing")
    run(as_run(command, tmp_path, str(tmp_path / "photo.png")))
    shared = record(tmp_path / "results/ops")
    assert shared["psnr_db"] > shared["baseline_psnr_db"] + 2 and shared["edge_psnr_db"] > shared[
        "baseline_edge_psnr_db"] + 2


def test_animate_on_a_sequence_of_folders_and_play_it(tmp_path):
    """The Animations section's commands on a sequence of HCI folders without a range (``builtin:moving``'s
    frames, ±0.3): without ``--layer-depths`` the layers sit at the range estimated from the first frame (as a
    built-in's sit at its known range), and every frame reaches ``--target-psnr 25`` (measured 25.15 and 25.04
    dB estimates; at the ±0.5 default 18.5 and 18.7 dB after 30 iterations); ``--layer-depths=0.3,-0.3`` is
    recorded as given; the animation plays on the virtual panel, 16 frames recorded."""
    scene = open_scene(SEQUENCE)
    for n in range(scene.lattice.frames):
        write_hci(FrameScene(scene, n), tmp_path / "sequence" / f"frame_{n:02d}")
    sequence = str(tmp_path / "sequence")
    run(as_run(readme_command("animate", "--target-psnr", "25"), tmp_path, sequence))
    frames = [record(tmp_path / f"results/anim/frames/{n:03d}") for n in range(scene.lattice.frames)]
    assert all(f["depth_range_source"] == "estimated" for f in frames)
    assert all(f["display_config"]["layer_depths"] == f["depth_range"] == frames[0]["depth_range"] for f in frames)
    assert all(f["target_reached"] is True and f["psnr_estimate_db"] >= 25 for f in frames)
    run(as_run(readme_command("animate", "path/to/sequence"), tmp_path, sequence))
    given = record(tmp_path / "results/ind")
    assert given["display_config"]["layer_depths"] == [0.3, -0.3] and given["temporal"] == "independent"
    out, _ = run(as_run(readme_command("play", "results/anim"), tmp_path))
    assert "48 flips at 60 Hz" in out and len(list((tmp_path / "rec-anim").glob("front_*.png"))) == 48


def test_hdr_synth_on_a_lossy_exr_render_and_play_it_virtually(tmp_path):
    """``hdr synth image.exr`` on the Cornell box's view rendered by Mitsuba and written as half floats with
    lossy DWAA compression (without the README's ``--prototype``, which resamples it to 1920 × 1080): its
    slightly negative values clamped in one warning line with their count and minimum, adaptive above greedy;
    then ``hdr play … --virtual --backlight virtual`` on the result."""
    try:
        render = open_scene("builtin:cornell?views_y=1&views_x=1&height=48&width=48&spp=4")
    except DeviceError as error:
        pytest.skip(str(error))
    image = render.render(np.arange(render.lattice.size)).reshape(48, 48, 3).astype(np.float16)
    path = tmp_path / "image.exr"
    OpenEXR.File({"compression": OpenEXR.DWAA_COMPRESSION, "type": OpenEXR.scanlineimage}, {"RGB": image}).write(
        str(path))
    negatives = OpenEXR.File(str(path)).channels()["RGB"].pixels
    command = [w for w in readme_command("hdr", "synth", "image.exr") if w != "--prototype" and "toml" not in w]
    _, warned = run(as_run(command, tmp_path, image=str(path)))
    clamped = [line for line in warned if "slightly negative values" in line]
    assert len(clamped) == 1 and clamped[0].startswith(
        f"hwdisplay: warning: {path}: {int((negatives < 0).sum())} slightly negative values (min {negatives.min():g}")
    result = record(tmp_path / "results/hdr")
    assert result["psnr_db"] > result["psnr_greedy_db"] + 0.5  # measured 24.55 against 23.29 dB (full 26.04)
    play = as_run(readme_command("hdr", "play", "--backlight", "virtual"), tmp_path)
    out, _ = run([str(tmp_path / "results/hdr") if w.endswith("results/comet") else w for w in play])
    assert "virtual backlight (no device)" in out and (tmp_path / "results/hdr/leds_played.csv").is_file()


#: The README commands the tests above run (by words only they hold), the ``--prototype`` one without it.
RUN_HERE = (("synth", "path/to/hci_folder"), ("synth", "--ray-budget", "0.2", "results/slice"),
            ("synth", "--sampler", "stratified", "--ray-budget", "0.2"), ("synth", "--method", "full", "results/full"),
            ("synth", "--display", "multilayer"), ("synth", "--display", "pixel-sharing"), ("dryrun",),
            ("play", "results/hci", "--virtual"), ("export", "--quilt"), ("animate", "--target-psnr", "25"),
            ("animate", "path/to/sequence"), ("play", "results/anim"), ("hdr", "synth", "image.exr"),
            ("hdr", "play", "--backlight", "virtual"))


def test_every_readme_command_on_content_is_run_here_or_says_why_not():
    """Every README command that takes a scene, an image or a result is one the tests above run, or holds a
    word of :data:`NOT_RUN`, whose reason names the test that runs it on built-in content."""
    takes = ("--scene", "play", "export", "dryrun", "image.exr")
    for command in readme_commands():
        if not any(w in command for w in takes) or command[:1] in (["calibrate"], ["verify"], ["refine"]):
            continue
        run_here = [words for words in RUN_HERE if all(w in command for w in words)]
        assert run_here or any(w in command for w in NOT_RUN), command
    assert all(readme_command(*words) for words in RUN_HERE)
