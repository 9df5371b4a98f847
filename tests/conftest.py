"""The suite's process settings, made before any test module imports NumPy.

The suite runs in parallel (``make test``: an xdist worker per core and one more), so each worker, and each process
a test starts, computes on one BLAS thread: the problems are small, and on these few shared cores the BLAS threads
of every worker spin against one another (``hdr synth`` of three 36 × 64 frames: 11 s with two OpenBLAS threads, 5
s with one, on an idle machine). numba's own thread pool (:mod:`hwdisplay.displays.kernels`) is left as it is, so
the kernels' parallel loops still run on several threads. A value set in the environment wins.
"""

import os

for _name in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_name, "1")


# -- the numba kernels compiled once, before any test, where xdist runs the suite ------------------------------
import shutil  # noqa: E402
import subprocess  # noqa: E402 - after the thread settings, which the warm-up processes inherit
import sys  # noqa: E402
from pathlib import Path  # noqa: E402

import pytest  # noqa: E402

_warming: list[subprocess.Popen] = []


def pytest_configure(config: pytest.Config) -> None:
    """In the xdist controller, start compiling the kernels into their cache (``tests/warm_kernels.py``, in
    parallel with the workers' start and collection): otherwise, in a fresh clone, every worker compiles them."""
    if hasattr(config, "workerinput") or config.getoption("dist", "no") == "no":
        return
    from warm_kernels import PARTS

    script = str(Path(__file__).with_name("warm_kernels.py"))
    _warming.extend(subprocess.Popen([sys.executable, script, str(part)], stdout=subprocess.DEVNULL,
                                     stderr=subprocess.PIPE) for part in range(PARTS))


def _warmed(config: pytest.Config) -> None:
    """Wait for the warm-up processes (once); a part that failed is one line in the report, and its kernels
    compile in the workers as before."""
    while _warming:
        process = _warming.pop()
        _, err = process.communicate()
        if process.returncode:
            last = (err.decode(errors="replace").strip().splitlines() or ["?"])[-1]
            config.get_terminal_writer().line(f"tests/warm_kernels.py {process.args[-1]} exited "
                                              f"{process.returncode}: {last}", yellow=True)


@pytest.hookimpl(optionalhook=True)
def pytest_xdist_node_collection_finished(node, ids) -> None:
    """No test is scheduled before the kernels are in their cache."""
    _warmed(node.config)


def pytest_unconfigure(config: pytest.Config) -> None:
    _warmed(config)


@pytest.hookimpl(optionalhook=True)
def pytest_configure_node(node) -> None:
    """The controller's ``--dist`` handed to each worker (a worker's own option reads ``no``)."""
    node.workerinput["dist"] = node.config.getoption("dist", "no")


@pytest.hookimpl(trylast=True)  # after ``-k``/``-m``/``--deselect``: the shares are those of the tests that run
def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    """Under ``--dist worksteal``, the longest tests first, one share on each worker (``tests/slow_first.py``)."""
    workerinput = getattr(config, "workerinput", {})
    if workerinput.get("workercount", 0) > 1 and workerinput.get("dist") == "worksteal":
        workers = workerinput["workercount"]
        from slow_first import order

        items[:] = order(items, workers)


@pytest.fixture(scope="session", autouse=True)
def undrawn_figures():
    """Figures written undrawn for the whole session (``tests/undrawn.py``); yields the drawing ``_save``."""
    from undrawn import not_drawn

    from hwdisplay import plots

    with pytest.MonkeyPatch.context() as patch:
        drawn = plots._save
        patch.setattr(plots, "_save", not_drawn)
        yield drawn


@pytest.fixture(autouse=True)
def _drawn_where_marked(request, undrawn_figures) -> None:
    """A test marked ``drawn`` draws its figures."""
    if request.node.get_closest_marker("drawn") is not None:
        from hwdisplay import plots

        request.getfixturevalue("monkeypatch").setattr(plots, "_save", undrawn_figures)


@pytest.fixture(scope="session")
def bench(tmp_path_factory) -> Path:
    """The camera-loop folder (prototype, assumed profile, a dual-layer result for the prototype) that
    tests/test_verify.py and tests/test_refine.py share: one synth per run. Under xdist the first worker to
    ask makes it in the run's shared temporary folder, under a lock, and the others wait for it and read it
    (each test writes files of its own names beside it)."""
    import fcntl

    from test_verify import make_bench

    if "PYTEST_XDIST_WORKER" not in os.environ:
        return make_bench(tmp_path_factory.mktemp("camera-loop"))
    root = tmp_path_factory.getbasetemp().parent  # pytest-N/, shared by this run's workers (popen-gwK/ below it)
    folder, done = root / "camera-loop", root / "camera-loop.done"
    with open(root / "camera-loop.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)  # released when the file is closed
        if not done.is_file():
            shutil.rmtree(folder, ignore_errors=True)  # a worker that failed making it left a part
            folder.mkdir()
            make_bench(folder)
            done.touch()
    return folder
