"""Result directories (``hwdisplay.io.outdir``): nothing hwdisplay did not write is replaced or removed, an
interrupt at any step of the replacement leaves the earlier or the new result and says which, one run at a
time writes an ``--out`` (issue 17, items 1, 3 and 10)."""

import json
import os
import re
import shutil
import signal
import stat
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path

import pytest

from hwdisplay.cli import main
from hwdisplay.io import outdir
from hwdisplay.io.outdir import Interrupted, atomic_directory, claim_output

SCENE = "builtin:planes?views_y=2&views_x=2&height=8&width=10"
QUICK = ["--quiet", "--samples-per-iteration", "300", "--max-iterations", "1"]


def synth(out: Path, method: str = "adaptive") -> int:
    return main(["synth", "--scene", SCENE, "--out", str(out), "--method", method, *QUICK])


@pytest.fixture(scope="module")
def made(tmp_path_factory) -> Path:
    """One result ``synth`` wrote (adaptive), for the tests that need an earlier result in their ``--out``."""
    out = tmp_path_factory.mktemp("made") / "res"
    assert synth(out) == 0
    return out


@pytest.fixture
def earlier(made) -> Callable[[Path], Path]:
    """Put a copy of :func:`made`'s result at a path: the same files, manifest and all (it lists paths relative
    to the result), as if ``synth`` had written it there; one synth run instead of one per test."""
    def put(out: Path) -> Path:
        shutil.copytree(made, out, symlinks=True)
        return out

    return put


def tree(path: Path) -> dict[str, bytes]:
    """Every file below ``path`` (hidden ones too) and its bytes."""
    return {str(p.relative_to(path)): p.read_bytes() for p in sorted(path.rglob("*")) if p.is_file()}


def one_line(capsys) -> str:
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err, err
    return err.strip()


# item 1: only a directory hwdisplay wrote is replaced, and only what it wrote is removed

def test_a_foreign_directory_holding_a_result_json_is_refused_and_kept(tmp_path, capsys):
    data = tmp_path / "data"  # the audit's case
    data.mkdir()
    (data / "precious.txt").write_text("keep\n")
    (data / "result.json").write_text('{"tool":"other"}\n')
    assert synth(data) == 2
    assert one_line(capsys) == (
        f"hwdisplay synth: error: --out {data}: holds precious.txt, result.json, which hwdisplay did not write "
        "(no .hwdisplay-manifest.json: another program's result, or one an hwdisplay without manifests wrote), "
        "so it is not replaced; name a new or empty directory")
    assert tree(data) == {"precious.txt": b"keep\n", "result.json": b'{"tool":"other"}\n'}
    assert sorted(p.name for p in tmp_path.iterdir()) == ["data"]  # no lock file, no partial left


def test_a_manifest_that_lists_what_lies_outside_is_no_manifest(tmp_path, capsys):
    data = tmp_path / "data"
    data.mkdir()
    (data / "precious.txt").write_text("keep")
    (data / ".hwdisplay-manifest.json").write_text(json.dumps(
        {"format": outdir.FORMAT, "complete": True, "files": ["precious.txt", "../x"], "folders": []}))
    assert synth(data) == 2
    assert "which hwdisplay did not write (no .hwdisplay-manifest.json)" in one_line(capsys)
    assert (data / "precious.txt").read_text() == "keep"


def test_a_result_with_a_file_added_is_refused_naming_it(earlier, tmp_path, capsys):
    out = tmp_path / "res"
    earlier(out)
    (out / "layers" / "notes.txt").write_text("mine")
    before = tree(out)
    capsys.readouterr()
    assert synth(out, "uniform") == 2
    assert one_line(capsys) == (f"hwdisplay synth: error: --out {out}: holds layers/notes.txt, which hwdisplay did "
                                "not write there, so it is not replaced; move them or name a new directory")
    assert tree(out) == before


def test_what_play_adds_to_a_result_is_listed_and_replaced_with_it(earlier, tmp_path, capsys):
    out = tmp_path / "res"
    earlier(out)
    assert main(["play", str(out), "--virtual", "--frames", "2", "--observe"]) == 0
    listed = json.loads((out / ".hwdisplay-manifest.json").read_text())["files"]
    assert {"timing.json", "observer.json", "view_psnr.png"} <= set(listed)
    assert synth(out, "uniform") == 0
    assert json.loads((out / "result.json").read_text())["method"] == "uniform"
    assert not (out / "timing.json").exists() and sorted(p.name for p in tmp_path.iterdir()) == ["res"]


def test_play_observe_writes_over_no_file_someone_else_put_in_the_result(earlier, tmp_path, capsys):
    out = tmp_path / "res"
    earlier(out)
    (out / "view_psnr.png").write_text("theirs")
    capsys.readouterr()
    assert main(["play", str(out), "--virtual", "--frames", "1", "--observe"]) == 2
    assert one_line(capsys) == (f"hwdisplay play: error: --observe: {out / 'view_psnr.png'} exists and hwdisplay did "
                                "not write it there (not in the result's .hwdisplay-manifest.json); not overwritten")
    assert (out / "view_psnr.png").read_text() == "theirs" and not (out / "observer.json").exists()
    (out / "view_psnr.png").unlink()
    for _ in range(2):  # its own report, listed in the manifest, is replaced
        assert main(["play", str(out), "--virtual", "--frames", "1", "--observe"]) == 0
    assert (out / "view_psnr.png").read_bytes().startswith(b"\x89PNG")


def test_what_hdr_play_adds_to_a_result_is_listed_and_replaced_with_it(tmp_path):
    out, target = tmp_path / "hdr", "builtin:comet?frames=1&height=36&width=64"
    assert main(["hdr", "synth", target, "--out", str(out), "--quiet"]) == 0
    assert main(["hdr", "play", str(out), "--virtual", "--backlight", "virtual", "--frames", "1"]) == 0
    assert (out / "timing.json").is_file() and (out / "leds_played.csv").is_file()
    assert main(["hdr", "synth", target, "--out", str(out), "--quiet", "--method", "greedy"]) == 0
    assert json.loads((out / "result.json").read_text())["method"] == "greedy"
    assert not (out / "timing.json").exists() and sorted(p.name for p in tmp_path.iterdir()) == ["hdr"]


def test_something_put_into_out_during_the_run_is_seen_at_the_commit(tmp_path, monkeypatch):
    out = tmp_path / "res"
    write(out, "old")
    old = tree(out)

    def meddle(step):
        if step == "written":
            (out / "theirs.txt").write_text("theirs")

    monkeypatch.setattr(outdir, "step_hook", meddle)
    with pytest.raises(outdir.InputError, match="holds theirs.txt, which hwdisplay did not write there"):
        write(out, "new")
    assert tree(out) == {**old, "theirs.txt": b"theirs"} and sorted(p.name for p in tmp_path.iterdir()) == ["res"]


def test_leftovers_of_a_killed_run_are_removed_only_where_hwdisplay_made_them(earlier, tmp_path, capsys):
    earlier(tmp_path / "res")

    def leftover(name: str, manifest: dict | None, files: dict[str, str]) -> Path:
        path = tmp_path / name
        path.mkdir()
        for file, text in files.items():
            (path / file).write_text(text)
        if manifest is not None:
            (path / ".hwdisplay-manifest.json").write_text(json.dumps({"format": outdir.FORMAT, **manifest}))
        return path

    half = leftover(".res.partial-k1", {"complete": False, "files": [], "folders": []}, {"layer.png": "x"})
    old = leftover(".res.partial-k2", {"complete": True, "files": ["a.txt"], "folders": []},
                   {"a.txt": "old result", "mine.txt": "not listed"})
    foreign = leftover(".res.partial-k3", None, {"b.txt": "no manifest"})
    with pytest.warns(UserWarning, match="partial-k2: kept, it holds files hwdisplay did not write"):
        assert synth(tmp_path / "res", "uniform") == 0
    assert not half.exists() and tree(old) == {"mine.txt": b"not listed"} and tree(foreign) == {"b.txt": b"no manifest"}


def test_a_result_a_killed_fallback_left_aside_is_put_back(tmp_path):
    """Killed between the rename-aside fallback's two renames: ``res`` missing, the earlier and the new result
    both complete beside it; the next claim puts the newer back and removes the other."""
    for name, text, mtime in ((".res.partial-old", "old", 1_000_000_000), (".res.partial-new", "new", 1_000_000_100)):
        path = tmp_path / name
        path.mkdir()
        (path / "result.json").write_text(text)
        (path / ".hwdisplay-manifest.json").write_text(json.dumps(
            {"format": outdir.FORMAT, "complete": True, "files": ["result.json"], "folders": []}))
        os.utime(path / ".hwdisplay-manifest.json", (mtime, mtime))
    with claim_output(tmp_path / "res") as claim:
        assert claim.earlier and (tmp_path / "res" / "result.json").read_text() == "new"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["res"]


def test_an_earlier_result_that_cannot_be_removed_is_refused_before_any_work(earlier, tmp_path):
    """A result folder made read-only: the new result would be swapped in with the old one stuck beside it (and
    an OSError naming no option), so the run is refused at its start (as root, without the capability that
    overrides file modes)."""
    out = tmp_path / "res"
    earlier(out)
    before = tree(out)
    (out / "layers").chmod(0o555)
    command = [sys.executable, "-c", "import sys; from hwdisplay.cli import main; sys.exit(main(sys.argv[1:]))",
               "synth", "--scene", SCENE, "--out", str(out), "--method", "uniform", *QUICK]
    if os.geteuid() == 0:
        if shutil.which("setpriv") is None:
            pytest.skip("root without setpriv: file modes do not hold")
        command = ["setpriv", "--bounding-set=-dac_override,-dac_read_search,-fowner", *command]
    try:
        done = subprocess.run(command, capture_output=True, text=True, timeout=120)
    finally:
        (out / "layers").chmod(0o755)
    assert done.returncode == 2 and done.stderr == (
        f"hwdisplay synth: error: --out {out}: the earlier result in it cannot be removed (layers: not writable), "
        "so it is not replaced\n")
    assert tree(out) == before and sorted(p.name for p in tmp_path.iterdir()) == ["res"]


# item 3: the replacement stopped at each of its steps

def write(out: Path, text: str) -> Path:
    """A small result through :func:`atomic_directory`: ``result.json``, ``layers/layer.txt`` and a file only
    this ``text``'s result has."""
    with atomic_directory(out) as work:
        (work / "layers").mkdir()
        (work / "result.json").write_text(json.dumps({"text": text}))
        (work / "layers" / "layer.txt").write_text(text)
        (work / f"{text}_only.txt").write_text(text)
    return out


def steps_of(tmp_path: Path, monkeypatch, earlier: bool) -> list[str]:
    """The steps an uninterrupted replacement goes through (with or without an earlier result)."""
    seen = []
    out = tmp_path / "probe"
    if earlier:
        write(out, "old")
    monkeypatch.setattr(outdir, "step_hook", seen.append)
    write(out, "new")
    monkeypatch.setattr(outdir, "step_hook", None)
    return seen


@pytest.mark.parametrize("exchange", [True, False], ids=["renameat2", "rename-aside"])
@pytest.mark.parametrize("earlier", [True, False], ids=["earlier-result", "new-directory"])
def test_an_interrupt_at_every_step_leaves_the_old_or_the_new_result_and_says_which(tmp_path, monkeypatch,
                                                                                      exchange, earlier):
    if not exchange:
        monkeypatch.setattr(outdir, "_renameat2", None)
    steps = steps_of(tmp_path, monkeypatch, earlier)
    want = ["written", "manifest", "commit", *([] if exchange or not earlier else ["aside"]), "swapped",
            *(["removing"] if earlier else []), "removed"]
    assert steps == want and [name for name in outdir.STEPS if name in steps] == steps
    new = tree(write(tmp_path / "reference", "new"))
    for step in steps:
        place = tmp_path / step
        place.mkdir()
        out = place / "res"
        old = tree(write(out, "old")) if earlier else None

        fired = []

        def interrupt(name, step=step, fired=fired):  # once: a real signal is not taken again while cleaning up
            if name == step and not fired:
                fired.append(name)
                raise KeyboardInterrupt

        monkeypatch.setattr(outdir, "step_hook", interrupt)
        with pytest.raises(Interrupted) as interrupted:
            write(out, "new")
        monkeypatch.setattr(outdir, "step_hook", None)
        committed = steps.index(step) >= steps.index("swapped")
        assert sorted(p.name for p in place.iterdir()) == (["res"] if committed or earlier else []), step
        if committed:
            assert tree(out) == new and interrupted.value.outcome == f"the new result is complete at {out}"
        elif earlier:
            assert tree(out) == old and interrupted.value.outcome == f"the earlier result at {out} is unchanged"
        else:
            assert interrupted.value.outcome == f"nothing was written to {out}"


@pytest.mark.parametrize("step, outcome, method", [("manifest", "the earlier result at {} is unchanged", "adaptive"),
                                                   ("removing", "the new result is complete at {}", "uniform")])
def test_the_command_line_says_which_result_an_interrupt_left(earlier, tmp_path, capsys, monkeypatch, step, outcome,
                                                              method):
    out = tmp_path / "res"
    earlier(out)
    capsys.readouterr()

    def interrupt(name, fired=[]):  # noqa: B006 (once, as a signal)
        if name == step and not fired:
            fired.append(name)
            raise KeyboardInterrupt

    monkeypatch.setattr(outdir, "step_hook", interrupt)
    assert synth(out, "uniform") == 130
    assert re.fullmatch(rf"hwdisplay synth: interrupted after \d+\.\d s; {re.escape(outcome.format(out))}",
                        one_line(capsys))
    assert json.loads((out / "result.json").read_text())["method"] == method
    assert sorted(p.name for p in tmp_path.iterdir()) == ["res"]


# SIGINT as a terminal's Ctrl-C reaches a foreground command: a process started with SIGINT ignored (a job that a
# non-interactive shell put in the background, as a CI script may run this suite) passes that on to its children,
# and Python, like hwdisplay, keeps an inherited SIG_IGN
STOPPED = """import signal
import sys
from hwdisplay.cli import main
from hwdisplay.io import outdir

signal.signal(signal.SIGINT, signal.default_int_handler)

def wait(step):
    if step == sys.argv[1]:
        print(step, flush=True)
        sys.stdin.readline()

outdir.step_hook = wait
sys.exit(main(sys.argv[2:]))
"""


@pytest.mark.parametrize("step, signum, outcome, method", [
    ("written", signal.SIGINT, "the earlier result at {} is unchanged", "adaptive"),
    ("commit", signal.SIGTERM, "the new result is complete at {}", "uniform"),  # held back, taken after the commit
])
def test_a_real_signal_while_the_result_is_written(earlier, tmp_path, step, signum, outcome, method):
    out = tmp_path / "res"
    earlier(out)
    run = subprocess.Popen([sys.executable, "-c", STOPPED, step, "synth", "--scene", SCENE, "--out", str(out),
                            "--method", "uniform", *QUICK], stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                           stderr=subprocess.PIPE, text=True)
    assert f"{step}\n" in iter(run.stdout.readline, "")  # past what synth prints before it
    os.kill(run.pid, signum)
    _, err = run.communicate("go on\n", timeout=60)
    assert run.returncode == 130, err
    assert re.fullmatch(rf"hwdisplay synth: interrupted after \d+\.\d s; {re.escape(outcome.format(out))}\n", err)
    assert json.loads((out / "result.json").read_text())["method"] == method
    assert sorted(p.name for p in tmp_path.iterdir()) == ["res"]


@pytest.mark.parametrize("exchange", [True, False], ids=["renameat2", "rename-aside"])
def test_a_result_directory_follows_the_umask_as_mkdir_does(tmp_path, monkeypatch, exchange):
    if not exchange:
        monkeypatch.setattr(outdir, "_renameat2", None)
    for mask in (0o022, 0o002, 0o077):
        saved = os.umask(mask)
        try:
            (tmp_path / f"mkdir{mask:o}").mkdir()
            new = write(tmp_path / f"new{mask:o}", "new")
            replaced = write(write(tmp_path / f"replaced{mask:o}", "old"), "new")
        finally:
            os.umask(saved)
        modes = {stat.S_IMODE(path.stat().st_mode) for path in (tmp_path / f"mkdir{mask:o}", new, replaced)}
        assert modes == {0o777 & ~mask}, (oct(mask), sorted(map(oct, modes)))


# item 10: one run at a time

HOLD = """import sys
from hwdisplay.io.outdir import claim_output

with claim_output(sys.argv[1]):
    print("held", flush=True)
    sys.stdin.readline()
"""


def test_a_second_run_into_a_held_out_refuses_naming_the_holder(earlier, tmp_path, capsys):
    out = tmp_path / "res"
    earlier(out)
    before = tree(out)
    holder = subprocess.Popen([sys.executable, "-c", HOLD, str(out)], stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                              text=True)
    assert holder.stdout.readline() == "held\n"
    capsys.readouterr()
    assert synth(out, "uniform") == 2
    assert one_line(capsys) == (f"hwdisplay synth: error: --out {out}: is being written by another hwdisplay run "
                                f"(pid {holder.pid})")
    assert tree(out) == before
    holder.communicate("done\n", timeout=30)
    assert holder.returncode == 0 and sorted(p.name for p in tmp_path.iterdir()) == ["res"]  # the lock file gone
    assert synth(out, "uniform") == 0 and json.loads((out / "result.json").read_text())["method"] == "uniform"


def test_a_lock_file_a_killed_run_left_is_taken_over_and_removed(tmp_path):
    (tmp_path / ".res.lock").write_text("999999\n")  # nobody holds it
    assert synth(tmp_path / "res") == 0
    assert sorted(p.name for p in tmp_path.iterdir()) == ["res"]


def test_a_claim_is_one_per_directory_and_reentrant_within_a_run(tmp_path):
    with claim_output(tmp_path / "res") as claim:
        with claim_output(tmp_path / "res") as again:
            assert again is claim
        write(tmp_path / "res", "new")
        assert claim.committed and (tmp_path / ".res.lock").read_text() == f"{os.getpid()}\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["res"]


# the edges of a run: an interrupt while it starts, and once its command is done

def test_an_interrupt_while_starting_is_one_line(monkeypatch, capsys):
    import hwdisplay.cli

    def loading():
        raise KeyboardInterrupt  # as a Ctrl-C while the parser loads the displays' modules

    monkeypatch.setattr(hwdisplay.cli, "build_parser", loading)
    assert main(["synth", "--scene", SCENE, "--out", "x"]) == 130
    assert one_line(capsys) == "hwdisplay: interrupted while starting; nothing was written"


STOP_AT_NUMPY = """import sys

class Interrupt:  # a Ctrl-C while the console script's `from hwdisplay.cli import main` loads numpy
    def find_spec(self, name, path=None, target=None):
        if name == "numpy":
            raise KeyboardInterrupt

sys.meta_path.insert(0, Interrupt())
from hwdisplay.cli import main
"""


def test_an_interrupt_while_the_command_line_module_loads_is_one_line(tmp_path):
    done = subprocess.run([sys.executable, "-c", STOP_AT_NUMPY], capture_output=True, text=True, timeout=60,
                          cwd=tmp_path)
    assert (done.returncode, done.stderr) == (130, "hwdisplay: interrupted while starting; nothing was written\n")


def test_a_finished_command_of_the_process_ignores_a_late_signal(tmp_path, monkeypatch):
    handlers = {signum: signal.getsignal(signum) for signum in (signal.SIGINT, signal.SIGTERM)}
    monkeypatch.setattr(sys, "argv", ["hwdisplay", "synth", "--scene", SCENE, "--out", str(tmp_path / "res"), *QUICK])
    try:
        assert main() == 0  # the console script's call: the process exits next
        assert signal.getsignal(signal.SIGINT) == signal.getsignal(signal.SIGTERM) == signal.SIG_IGN
    finally:
        for signum, handler in handlers.items():
            signal.signal(signum, handler)
    assert main(["synth", "--scene", SCENE, "--out", str(tmp_path / "again"), *QUICK]) == 0  # in-process: not
    assert signal.getsignal(signal.SIGINT) is handlers[signal.SIGINT]
