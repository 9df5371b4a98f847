"""The output loop on the headless virtual panel: sustained subframes per second and time to first frame.

Two 1920 x 1080 panels (``front``, ``back``), M = 3 subframes, 16-bit random content from a seeded
generator, each GL backend of the virtual panel (OSMesa, EGL) in its own process. Cases:

* ``(a) static``: one frame, its M subframes stay resident (no uploads after the first cycle), read back;
* ``(b) streaming``: 8 frames of distinct subframes, so every flip uploads one new subframe per panel;
* ``(c) draw only``: as (a) without read-back (``readback=False``);
* ``(a) realtime N Hz``: as (a) on the wall clock (``VblankClock(N, realtime=True)``) for about 2 s.

(a)-(c) run on the simulated clock, i.e. flat out. A flip shows one subframe position on both panels,
so subframes/s = flips/s. The rate is measured from wall-clock stamps at every flip after a warm-up of
2 M flips (which fill both texture banks), in a run with nothing wrapped (``cpu ms/flip``: the process's
CPU time, llvmpipe's threads included, which other load on the machine does not inflate); the split into upload, draw
and read-back comes from a second run with ``output.upload/show/flip`` wrapped by timers and a
``ctx.finish()`` after ``show`` (so the rasterisation counts as draw, not as read-back). Time to first
frame: from creating the ``VirtualOutput`` (context, shader compile, textures) through the initial
uploads to the end of the first flip, median of a few runs in the same process.
``python -m benchmarks.panel_loop [--flips N] [--backend osmesa|egl --json]``.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import statistics
import subprocess
import sys
import time

import numpy as np

from benchmarks.common import description, machine, table

BACKENDS = ("osmesa", "egl")
PANELS = ("front", "back")
RESOLUTION = (1920, 1080)
RANK = 3
STREAM_FRAMES = 8
REALTIME_HZ = (60, 120)
REALTIME_SECONDS = 2.0
FIRST_FRAME_RUNS = 3
#: Wall-clock limit of one backend's process.
BACKEND_TIMEOUT_S = 150


def _prototype(refresh_hz: float = 60.0):
    from hwdisplay.drivers.prototype import PanelSpec, Prototype

    return Prototype([PanelSpec(name, RESOLUTION, refresh_hz, 8) for name in PANELS], name="benchmark")


def _sequences(seed: int):
    """(static, streaming): 1 and ``STREAM_FRAMES`` frames of M distinct random 16-bit subframes."""
    from hwdisplay.drivers.sequence import SubframeSequence

    rng = np.random.default_rng(seed)
    w, h = RESOLUTION
    stream = {name: rng.integers(0, 1 << 16, (STREAM_FRAMES, RANK, h, w, 3), dtype=np.uint16) for name in PANELS}
    static = {name: a[:1] for name, a in stream.items()}
    return SubframeSequence(static), SubframeSequence(stream)


def _output(clock, readback: bool = True, refresh_hz: float = 60.0):
    from hwdisplay.drivers.panels import VirtualOutput

    return VirtualOutput(_prototype(refresh_hz), 2 * RANK, clock, readback=readback)


def _simulated():
    from hwdisplay.drivers.timing import VblankClock

    return VblankClock(60.0, realtime=False)


class _Split:
    """Timers around ``output.upload/show/flip`` (instance attributes shadow the methods ``play`` calls)."""

    def __init__(self, output) -> None:
        self.output, self.active = output, False
        self.seconds = {"upload": 0.0, "draw": 0.0, "readback": 0.0}
        self.uploads = 0
        renderers = list(output.renderers().values())
        upload, show, flip = output.upload, output.show, output.flip

        def timed_upload(slot, key, images):
            new = sum(r.resident[slot] != key for r in renderers)
            t = time.perf_counter()
            upload(slot, key, images)
            self._add("upload", t, new)

        def timed_show(slot):
            t = time.perf_counter()
            show(slot)
            output.gl.ctx.finish()
            self._add("draw", t)

        def timed_flip():
            t = time.perf_counter()
            presented = flip()
            self._add("readback", t)
            return presented

        output.upload, output.show, output.flip = timed_upload, timed_show, timed_flip

    def _add(self, stage: str, start: float, uploads: int = 0) -> None:
        if self.active:
            self.seconds[stage] += time.perf_counter() - start
            self.uploads += uploads


def _steady(sequence, readback: bool, flips: int, split: bool) -> dict:
    """Flat-out flips after a warm-up of 2 M; with ``split``, the per-stage times per flip."""
    from hwdisplay.drivers.loop import play

    warm = 2 * RANK
    stamps: list[float] = []
    cpu: list[float] = []
    with _output(_simulated(), readback) as out:
        timers = _Split(out) if split else None

        frames = math.ceil((warm + flips) / RANK)

        def on_flip(flip) -> None:
            stamps.append(time.perf_counter())
            cpu.append(time.process_time())
            if timers is not None:  # time what lies between the warm-up's last stamp and the last stamp
                timers.active = warm - 1 <= flip.index < frames * RANK - 1

        record = play(out, sequence, frames=frames, on_flip=on_flip)
    n = len(stamps) - warm
    seconds = stamps[-1] - stamps[warm - 1]
    result = {"flips": n, "subframes_per_s": n / seconds, "ms_per_flip": 1e3 * seconds / n,
              "cpu_ms_per_flip": 1e3 * (cpu[-1] - cpu[warm - 1]) / n,
              "simulated_dropped": record.summary()["dropped"]}
    if timers is not None:
        result.update({f"{k}_ms": 1e3 * v / n for k, v in timers.seconds.items()})
        result["uploads_per_flip"] = timers.uploads / n
    return result


def _first_frame(sequence) -> tuple[float, dict]:
    """Seconds from creating the output through the initial uploads to the end of the first flip, and
    which GL it ran on."""
    from hwdisplay.drivers.loop import play

    start = time.perf_counter()
    done: list[float] = []
    with _output(_simulated()) as out:
        info = {"backend": out.backend, "renderer": out.gl.ctx.info["GL_RENDERER"],
                "version": out.gl.ctx.info["GL_VERSION"]}

        def on_flip(flip) -> None:
            if not done:
                done.append(time.perf_counter())
                out.press("q")  # the loop checks keys before its next flip

        play(out, sequence, frames=1, on_flip=on_flip)
    return done[0] - start, info


def _realtime(sequence, hz: float) -> dict:
    """Case (a) on the wall clock at ``hz`` for about ``REALTIME_SECONDS``, after a warm-up of 2 M flips."""
    from hwdisplay.drivers.loop import play
    from hwdisplay.drivers.timing import VblankClock

    with _output(VblankClock(hz, realtime=True), refresh_hz=hz) as out:
        play(out, sequence, frames=2)  # fill both banks, same clock
        start = time.perf_counter()

        def on_flip(flip) -> None:
            if time.perf_counter() - start >= REALTIME_SECONDS:
                out.press("q")

        record = play(out, sequence, on_flip=on_flip)
    s = record.summary()
    n = s["frames"] - 1
    missed = int(np.maximum(np.rint(record.intervals * hz) - 1, 0).sum())
    return {"flips": s["frames"], "dropped": s["dropped"], "missed_vblanks": missed,
            "subframes_per_s": n / s["duration_s"], "ms_per_flip": 1e3 * s["duration_s"] / n}


def measure(backend: str, flips: int, seed: int) -> dict:
    """Every case on ``backend`` in this process (``HWDISPLAY_GL`` is set here, before any context)."""
    os.environ["HWDISPLAY_GL"] = backend
    t0 = time.perf_counter()
    static, stream = _sequences(seed)
    runs = [_first_frame(static) for _ in range(FIRST_FRAME_RUNS)]  # the first one is cold (libraries load)
    first, info = [s for s, _ in runs], runs[0][1]
    cases = {}
    for case, sequence, readback in (("(a) static", static, True), ("(b) streaming", stream, True),
                                     ("(c) draw only", static, False)):
        cases[case] = _steady(sequence, readback, flips, split=False)
        cases[case]["split"] = _steady(sequence, readback, flips, split=True)
    for hz in REALTIME_HZ:
        cases[f"(a) realtime {hz} Hz"] = _realtime(static, hz)
    return {**info, "first_frame_s": first, "cases": cases, "seconds": time.perf_counter() - t0}


def _run_backend(backend: str, flips: int, seed: int) -> dict:
    """``measure`` in a fresh interpreter (GLFW and GL state per process); ``{"error": ...}`` on failure."""
    command = [sys.executable, "-m", "benchmarks.panel_loop", "--backend", backend, "--json",
               "--flips", str(flips), "--seed", str(seed)]
    env = {**os.environ, "HWDISPLAY_GL": backend}
    try:
        done = subprocess.run(command, capture_output=True, text=True, env=env, timeout=BACKEND_TIMEOUT_S)
    except subprocess.TimeoutExpired:
        return {"error": f"timed out after {BACKEND_TIMEOUT_S} s"}
    lines = done.stdout.strip().splitlines()
    if done.returncode != 0 or not lines:
        why = (done.stderr.strip().splitlines() or [f"exit status {done.returncode}"])[-1]
        return {"error": why}
    result = json.loads(lines[-1])
    if result["backend"] != backend:
        return {"error": f"asked for {backend}, got {result['backend']}"}
    return result


def _rows(backend: str, r: dict) -> list[list[object]]:
    rows: list[list[object]] = [[backend, "first frame", FIRST_FRAME_RUNS, "-", "-", "-", "-", "-", "-", "-", "-",
                                 statistics.median(r["first_frame_s"])]]
    for case, c in r["cases"].items():
        if "split" in c:
            s = c["split"]
            rows.append([backend, case, c["flips"], c["subframes_per_s"], c["ms_per_flip"], c["cpu_ms_per_flip"],
                         s["uploads_per_flip"],
                         s["upload_ms"], s["draw_ms"], s["readback_ms"], "-", "-"])
        else:
            rows.append([backend, case, c["flips"], c["subframes_per_s"], c["ms_per_flip"], "-", "-", "-", "-", "-",
                         f"{c['dropped']}/{c['flips'] - 1} ({c['missed_vblanks']} vblanks)", "-"])
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=description(__doc__))
    parser.add_argument("--flips", type=int, default=30, help="measured flips per case after the warm-up")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--backend", choices=BACKENDS, help="measure one backend in this process")
    parser.add_argument("--json", action="store_true", help="with --backend: print the raw record as JSON")
    args = parser.parse_args()
    if args.flips < 2:
        parser.error("--flips must be at least 2")
    if args.backend and args.json:
        print(json.dumps(measure(args.backend, args.flips, args.seed)))
        return
    start, load = time.perf_counter(), os.getloadavg()[0]
    results = ({args.backend: measure(args.backend, args.flips, args.seed)} if args.backend else
               {b: _run_backend(b, args.flips, args.seed) for b in BACKENDS})
    rows, notes = [], []
    for backend, r in results.items():
        if "error" in r:
            notes.append(f"{backend}: skipped ({r['error']})")
            continue
        notes.append(f"{backend}: {r['renderer']}, {r['version']}; first frame runs "
                     + ", ".join(f"{s:.2f}" for s in r["first_frame_s"]) + " s")
        rows.extend(_rows(backend, r))
    print(f"machine: {machine()}")
    print(f"virtual panel, {len(PANELS)} panels of {RESOLUTION[0]}x{RESOLUTION[1]}, M = {RANK}; "
          f"(a)-(c): simulated clock, {args.flips} flips after {2 * RANK} warm-up, split from a second "
          f"wrapped run (ms per flip); realtime: ~{REALTIME_SECONDS:g} s of case (a); seed {args.seed}")
    print(table(["backend", "case", "flips", "subframes/s", "ms/flip", "cpu ms/flip", "uploads/flip", "upload ms",
                 "draw ms", "readback ms", "dropped", "first frame s"], rows))
    for note in notes:
        print(note)
    print(f"total {time.perf_counter() - start:.1f} s; 1-minute load average {load:.2f} before, "
          f"{os.getloadavg()[0]:.2f} after (other work on the cores slows the wall-clock columns)")


if __name__ == "__main__":
    main()
