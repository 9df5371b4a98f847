"""What the display models, chosen from the content (issue 18): the depth range estimated from the views,
the layer placement chosen against a sweep of fixed placements at the same ray budget, and ``--rank auto``
against ranks 1-6 solved in full.

``python -m benchmarks.placement`` writes the scenes and runs ``hwdisplay synth`` (in process, as a user runs
it) on each. The scenes are content the built-ins do not describe to the program: three HCI folders written
from ``builtin:planes`` (9 × 9 views of 48 × 64 pixels, 8-bit sRGB PNGs) at disparities ±0.3, ±0.8 (the one
whose ``parameters.cfg`` gives ``disp_min``/``disp_max``) and ±1.6 px per view step, and a light field rendered
by Mitsuba 3 (:func:`write_cards`: three checkerboard cards at three depths under a constant sky, 7 × 7 views
of 64 × 48, 16 samples per ray). Per scene it prints the estimated range against the truth, then every
placement of the sweep (:func:`sweep`: 12 pairs, the chooser's nine candidates among them, finer gaps added)
run with ``--layer-depths`` at ``--ray-budget 0.25``, and the run without ``--layer-depths`` at the same
budget, with the time its choice took. Last, ``--rank auto`` on ``builtin:planes`` and on the ±0.8 folder
against ``--method full`` at ranks 1-6 (``--rank-only``: that table alone).
"""

from __future__ import annotations

import contextlib
import io
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from benchmarks.common import OUT, machine, table
from hwdisplay.cli import main as hwdisplay
from hwdisplay.io.images import write_png
from hwdisplay.scenes import open_scene
from hwdisplay.scenes.base import Scene
from hwdisplay.scenes.depth import estimate_range
from hwdisplay.selection import CENTRES

#: The folders' disparities (px per view step) and whether their parameters.cfg gives the range.
FOLDERS = ((0.3, False), (0.8, True), (1.6, False))
FOLDER_SCENE = "builtin:planes?views_y=9&views_x=9&height=48&width=64&depth={depth}"
#: The rendered light field's options (its depth range is the renderer's first hits).
CARDS_OPTIONS = "views_y=7&views_x=7&width=64&spp=16&focus=5&baseline=0.06"
BUDGET = 0.25
#: Half gaps of the sweep, as shares of the content's span (the chooser's three and a finer one).
SWEEP_GAPS = (0.5, 0.375, 0.25, 0.125)


def write_hci(scene: Scene, folder: Path, disparity: tuple[float, float] | None = None) -> Path:
    """``scene`` as an HCI folder: ``input_CamNNN.png`` 8-bit sRGB, row-major, and ``parameters.cfg`` with the
    grid, and ``[meta]`` ``disp_min``/``disp_max`` where ``disparity`` (nearest, farthest) is given."""
    lat = scene.lattice
    folder.mkdir(parents=True, exist_ok=True)
    views = scene.reference(np.arange(lat.size)).reshape(lat.views_y * lat.views_x, lat.height, lat.width, -1)
    for number, view in enumerate(views):
        write_png(folder / f"input_Cam{number:03d}.png", np.clip(view, 0, 1), bits=8, srgb=True)
    config = f"[extrinsics]\nnum_cams_x = {lat.views_x}\nnum_cams_y = {lat.views_y}\n"
    if disparity is not None:
        config += f"\n[meta]\ndisp_min = {min(disparity)}\ndisp_max = {max(disparity)}\n"
    (folder / "parameters.cfg").write_text(config)
    return folder


def write_cards(path: Path) -> Path:
    """A Mitsuba 3 scene file: a camera 5 units from the origin looking down -z, a constant sky, and three
    diffuse checkerboard cards, a background at z = -3, a card at z = 0 and a tilted square at z = 2."""
    def card(transform: str, colours: tuple[str, str], tiles: tuple[int, int]) -> str:
        return (f'<shape type="rectangle"><transform name="to_world">{transform}</transform>'
                f'<bsdf type="diffuse"><texture type="checkerboard" name="reflectance">'
                f'<rgb name="color0" value="{colours[0]}"/><rgb name="color1" value="{colours[1]}"/>'
                f'<transform name="to_uv"><scale x="{tiles[0]}" y="{tiles[1]}"/></transform></texture></bsdf>'
                "</shape>\n")

    path.write_text(
        '<scene version="3.0.0">\n<integrator type="direct"/>\n'
        '<sensor type="perspective"><float name="fov" value="40"/>'
        '<transform name="to_world"><lookat origin="0, 0, 5" target="0, 0, 0" up="0, 1, 0"/></transform>'
        '<film type="hdrfilm"><integer name="width" value="64"/><integer name="height" value="48"/></film>'
        '</sensor>\n<emitter type="constant"><rgb name="radiance" value="1"/></emitter>\n'
        + card('<scale value="4"/><translate z="-3"/>', ("0.1, 0.1, 0.3", "0.8, 0.8, 0.6"), (10, 10))
        + card('<scale x="0.9" y="0.7"/><translate x="-0.4"/>', ("0.2, 0.6, 0.4", "0.7, 0.9, 0.8"), (7, 5))
        + card('<scale value="0.45"/><rotate z="1" angle="30"/><translate x="0.7" y="0.2" z="2"/>',
               ("0.8, 0.3, 0.1", "0.95, 0.8, 0.5"), (6, 6))
        + "</scene>\n")
    return path


def sweep(near: float, far: float) -> list[tuple[float, float]]:
    """The fixed placements compared: centres ``mid + span·CENTRES`` times half gaps ``span·SWEEP_GAPS``."""
    span, mid = near - far, 0.5 * (near + far)
    return [(round(mid + c * span + h * span, 4), round(mid + c * span - h * span, 4))
            for h in SWEEP_GAPS for c in CENTRES]


def synth(scene: str, out: Path, *args: str) -> dict:
    """``hwdisplay synth`` in this process (its output swallowed); the result's ``result.json``."""
    with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):
        code = hwdisplay(["synth", "--scene", scene, "--out", str(out), "--quiet", "--evaluate", "final", *args])
    if code:
        raise RuntimeError(f"hwdisplay synth --scene {scene} {' '.join(args)} exited {code}")
    return json.loads((out / "result.json").read_text())


def scenes(work: Path) -> list[tuple[str, str, tuple[float, float]]]:
    """``(name, spec, true range)`` of the benchmark's scenes, written into ``work``."""
    out = []
    for depth, with_range in FOLDERS:
        source = open_scene(FOLDER_SCENE.format(depth=depth))
        folder = write_hci(source, work / f"planes-{depth:g}", source.depth_range() if with_range else None)
        out.append((f"HCI ±{depth:g}" + (" (cfg)" if with_range else ""), str(folder), source.depth_range()))
    spec = f"{write_cards(work / 'cards.xml')}?{CARDS_OPTIONS}"
    out.append(("Mitsuba cards", spec, open_scene(spec).depth_range()))
    return out


def rank_auto(folder: Path, record: dict[str, object]) -> None:
    """``--rank auto`` at ``--ray-budget`` :data:`BUDGET` against ``--method full`` at ranks 1-6, on
    ``builtin:planes`` and on the ±0.8 HCI ``folder``: printed, and into ``record["rank"]``."""
    for name, spec in (("builtin:planes", "builtin:planes"), ("HCI ±0.8 (cfg)", str(folder))):
        full = {m: synth(spec, folder.parent / "run", "--method", "full", "--rank", str(m))["psnr_db"]
                for m in range(1, 7)}
        auto = synth(spec, folder.parent / "run", "--rank", "auto", "--ray-budget", str(BUDGET))
        chosen = auto["display_config"]["rank"]
        record["rank"][name] = {"full": full, "chosen": chosen, "auto_psnr_db": auto["psnr_db"],
                                "candidates": auto["rank_choice"]["candidates"],
                                "choice_s": auto["rank_choice"]["seconds"]}
        print(f"\n--rank auto on {name} (--ray-budget {BUDGET}): rank {chosen} chosen in "
              f"{auto['rank_choice']['seconds']:.1f} s, {auto['psnr_db']:.2f} dB")
        print(table(("rank", "full PSNR dB", "early estimate dB", ""), [
            (m, full[m], next(c["estimates_db"][-1] for c in auto["rank_choice"]["candidates"] if c["rank"] == m),
             "chosen" if m == chosen else "") for m in range(1, 7)]))


def rank_only() -> None:
    """``python -m benchmarks.placement --rank-only``: :func:`rank_auto` alone (the ±0.8 folder written), its
    record replacing ``rank`` in ``benchmarks/out/placement.json``."""
    path = OUT / "placement.json"
    record = json.loads(path.read_text()) if path.exists() else {"budget": BUDGET, "scenes": {}}
    record["rank"] = {}
    with tempfile.TemporaryDirectory() as tmp:
        source = open_scene(FOLDER_SCENE.format(depth=0.8))
        rank_auto(write_hci(source, Path(tmp) / "planes-0.8", source.depth_range()), record)
    OUT.mkdir(exist_ok=True)
    path.write_text(json.dumps(record, indent=1, default=float) + "\n")


def main() -> None:
    """Print the tables and write ``benchmarks/out/placement.json`` (``--rank-only``: :func:`rank_only`)."""
    if "--rank-only" in sys.argv[1:]:
        rank_only()
        return
    print(f"\n== placement: depth range, layer placement and rank chosen on the early samples ({machine()})")
    record: dict[str, object] = {"budget": BUDGET, "scenes": {}, "rank": {}}
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        rows = []
        for name, spec, truth in scenes(work):
            scene = open_scene(spec)
            tick = time.perf_counter()
            found = estimate_range(scene)
            error = max(abs(found.near - truth[0]) / abs(truth[0]), abs(found.far - truth[1]) / abs(truth[1]))
            rows.append((name, f"{truth[0]:.3f},{truth[1]:.3f}", f"{found.near:.3f},{found.far:.3f}",
                         f"{100 * error:.1f}", f"{found.confidence:.2f}",
                         f"{100 * found.rays / scene.lattice.size:.1f}", f"{time.perf_counter() - tick:.2f}"))
            placements = []
            for depths in sweep(*truth):
                r = synth(spec, work / "run", f"--layer-depths={depths[0]},{depths[1]}", "--ray-budget", str(BUDGET))
                placements.append({"layer_depths": list(depths), "psnr_db": r["psnr_db"]})
            auto = synth(spec, work / "run", "--ray-budget", str(BUDGET))
            best = max(placements, key=lambda p: p["psnr_db"])
            record["scenes"][name] = {"truth": truth, "estimate": [found.near, found.far], "error": error,
                                      "sweep": placements, "chosen": auto["display_config"]["layer_depths"],
                                      "chosen_psnr_db": auto["psnr_db"], "source": auto["depth_range_source"],
                                      "choice_s": auto["layer_placement"]["seconds"],
                                      "candidates": auto["layer_placement"]["candidates"]}
            print(f"\n{name}: {spec if 'xml' not in spec else 'cards.xml?' + CARDS_OPTIONS}, depth range "
                  f"{auto['depth_range'][0]:.3f},{auto['depth_range'][1]:.3f} ({auto['depth_range_source']}); "
                  f"--ray-budget {BUDGET}")
            print(table(("layer depths", "PSNR dB", ""), [
                (f"{p['layer_depths'][0]:g},{p['layer_depths'][1]:g}", p["psnr_db"], "best" if p is best else "")
                for p in placements] + [
                (f"chosen {auto['display_config']['layer_depths'][0]:g},{auto['display_config']['layer_depths'][1]:g}",
                 auto["psnr_db"], f"{auto['psnr_db'] - best['psnr_db']:+.2f} dB vs best; the choice "
                                  f"{auto['layer_placement']['seconds']:.1f} s, then the run {auto['wall_s']:.1f} s")]))
        print("\nestimated depth range (px per view step) against the truth")
        print(table(("scene", "truth", "estimate", "error %", "confidence", "% rays", "s"), rows))
        record["estimates"] = rows
        rank_auto(work / "planes-0.8", record)
    OUT.mkdir(exist_ok=True)
    (OUT / "placement.json").write_text(json.dumps(record, indent=1, default=float) + "\n")


if __name__ == "__main__":
    main()
