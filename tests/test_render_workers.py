"""Rendering in worker processes and on a local Ray cluster (hwdisplay.scenes.workers): the radiance is the
same as in-process, bit for bit, a failed batch is retried, and a missing Ray or an unreachable cluster is
one line."""

from __future__ import annotations

import contextlib
import json
import logging
import socket
import sys

import numpy as np
import pytest

from hwdisplay.cli import main
from hwdisplay.errors import DeviceError
from hwdisplay.scenes import open_scene
from hwdisplay.scenes.workers import FAULT_VARIABLE, ProcessPool, RayPool, SceneSource, open_pool

SCENE = "builtin:planes?views_y=5&views_x=5&height=24&width=32"


def rays(scene, count=6000, seed=3):
    """A shuffled sample of rays with repeats, so batches cut across views and the cache sees hits."""
    rng = np.random.default_rng(seed)
    return rng.integers(0, scene.lattice.size, count)


def mitsuba_spec():
    """The Mitsuba scene's spec where its module and Mitsuba are installed, else ``None``."""
    try:
        import mitsuba  # noqa: F401

        from hwdisplay.scenes import rendered  # noqa: F401
    except ImportError:
        return None
    return "builtin:cornell?views_y=3&views_x=3&height=16&width=16&spp=4"


SPECS = [SCENE] + ([mitsuba_spec()] if mitsuba_spec() else [])


@pytest.fixture(scope="module")
def fault_file(tmp_path_factory):
    """The fault-injection file the workers look for (the variable set before any worker starts)."""
    path = tmp_path_factory.mktemp("fault") / "fail-once"
    with pytest.MonkeyPatch.context() as patch:
        patch.setenv(FAULT_VARIABLE, str(path))
        yield path


@pytest.fixture(scope="module")
def ray_cluster(fault_file):
    """A local Ray cluster for this module (its workers inherit the fault variable): 4 logical CPUs, so that a
    pool of two actors (one CPU each) has room beside :func:`planes_on_ray`'s."""
    ray = pytest.importorskip("ray")
    ray.init(num_cpus=4, include_dashboard=False, logging_level=logging.ERROR, log_to_driver=False)
    yield ray
    ray.shutdown()


@pytest.fixture(scope="module")
def planes_on_ray(ray_cluster):
    """Two Ray actors holding ``SCENE``, shared by the tests that render it on Ray (each actor is a Ray worker
    process started, about 1.5 CPU-seconds); a test reads the pool's counters as differences."""
    with RayPool(SceneSource.of(open_scene(SCENE)), workers=2, batch_rays=500) as pool:
        yield pool


@contextlib.contextmanager
def counted(pool):
    """``pool`` as it is (not closed on leaving), its ``tasks`` and ``failures`` counted from zero: this test's."""
    pool.tasks = pool.failures = 0
    yield pool


@pytest.mark.parametrize("spec", SPECS)
def test_radiance_is_identical_in_process_in_workers_and_on_ray(spec, fault_file, ray_cluster, request):
    reference = open_scene(spec)
    index = rays(reference)
    expected = reference.render(index)
    again = reference.reference(index[::-1])  # rendered a second time, in another order and uncached
    np.testing.assert_array_equal(again, expected[::-1])
    on_ray = ((lambda s: counted(request.getfixturevalue("planes_on_ray"))) if spec == SCENE  # the same scene
              else (lambda s: RayPool(s, workers=2, batch_rays=1000)))
    for make in (lambda s: ProcessPool(s, 2, batch_rays=1000), on_ray):
        scene = open_scene(spec)
        with make(SceneSource.of(scene)) as pool:
            scene.pool = pool
            got = scene.render(index)
            second = scene.reference(index[::-1])
        assert pool.tasks >= 3 and pool.failures == 0
        np.testing.assert_array_equal(got, expected)
        np.testing.assert_array_equal(second, expected[::-1])
        # the cache and the counters stay in the parent: every distinct ray rendered once
        assert scene.rays_rendered == np.unique(index).size == reference.rays_rendered
        assert scene.render_calls == 1 and len(scene.cache) == np.unique(index).size


SCENE_FILE = """<scene version="3.0.0">
  <integrator type="path"><integer name="max_depth" value="2"/></integrator>
  <sensor type="perspective"><float name="fov" value="40"/>
    <transform name="to_world"><lookat origin="0, 0, 0" target="0, 0, 1" up="0, 1, 0"/></transform>
    <film type="hdrfilm"><integer name="width" value="16"/><integer name="height" value="16"/></film></sensor>
  <emitter type="constant"><rgb name="radiance" value="1.0"/></emitter>
  <shape type="rectangle"><transform name="to_world"><scale value="3"/><translate value="0, 0, 5"/></transform>
    <bsdf type="twosided"><bsdf type="diffuse"><texture type="checkerboard" name="reflectance">
      <transform name="to_uv"><scale x="8" y="8"/></transform></texture></bsdf></bsdf></shape>
</scene>
"""


@pytest.mark.skipif(mitsuba_spec() is None, reason="needs Mitsuba 3 and hwdisplay.scenes.rendered")
def test_a_scene_file_is_shipped_to_the_actors(tmp_path, ray_cluster):
    """The actors render a scene file from the bytes in the object store: the file is gone from its path by the
    time they load it, as on a node that does not share the parent's disk."""
    path = tmp_path / "plane.xml"
    path.write_text(SCENE_FILE)
    scene = open_scene(f"{path}?views_y=3&views_x=3&width=16&spp=2&baseline=0.05")
    expected = scene.reference(np.arange(scene.lattice.size))
    source = SceneSource.of(scene)
    assert source.data == SCENE_FILE.encode()
    path.unlink()
    with RayPool(source, workers=2, batch_rays=500) as pool:
        got = pool.radiance(np.arange(scene.lattice.size))
    np.testing.assert_array_equal(got, expected)


@pytest.mark.parametrize("backend", ["processes", "ray"])
@pytest.mark.parametrize("mode", ["raise", "exit"])
def test_a_failed_batch_is_retried_with_the_same_result(backend, mode, fault_file, request):
    """One batch fails (its task raises, or its worker process dies): it is rendered again, by a new worker
    where the old one died, and the radiance is the same as in-process."""
    expected = open_scene(SCENE).reference(np.arange(5000))
    scene = open_scene(SCENE)
    source = SceneSource.of(scene)
    pool = ProcessPool(source, 2, batch_rays=500) if backend == "processes" else counted(
        request.getfixturevalue("planes_on_ray"))
    with pool as pool:
        scene.pool = pool
        scene.render(np.arange(100))  # the workers are up before the fault is armed
        fault_file.write_text(mode)
        got = scene.render(np.arange(5000))
    assert not fault_file.exists()  # a worker claimed the fault
    assert pool.failures >= 1  # a death in a process pool fails the batches it was running with it
    np.testing.assert_array_equal(got, expected)
    assert scene.rays_rendered == 5000


def test_retries_are_bounded(fault_file):
    scene = open_scene(SCENE)
    with ProcessPool(SceneSource.of(scene), 1, retries=0) as pool:
        scene.pool = pool
        fault_file.write_text("raise")
        with pytest.raises(DeviceError) as error:
            scene.render(np.arange(300))
    assert str(error.value) == ("rendering rays 0…299 failed 1 time on 1 local worker process: RuntimeError: "
                                f"fault injected through {FAULT_VARIABLE}")
    assert scene.rays_rendered == 0 and len(scene.cache) == 0


def test_cli_synth_with_render_workers_matches_in_process(tmp_path):
    results = []
    for extra in ([], ["--render-workers", "2"]):
        out = tmp_path / f"out{len(extra)}"
        assert main(["synth", "--scene", SCENE, "--out", str(out), "--quiet", "--samples-per-iteration", "300",
                     "--max-iterations", "2", "--evaluate", "final", *extra]) == 0
        results.append(json.loads((out / "result.json").read_text()))
    assert results[1]["psnr_db"] == results[0]["psnr_db"]
    assert results[1]["rays_rendered"] == results[0]["rays_rendered"]
    assert [r["rendered_on"] for r in results] == ["in-process", "2 local worker processes"]


def _refused_port() -> int:
    """A port on 127.0.0.1 that nothing listens on (bound, then closed)."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _one_line(capsys) -> str:
    captured = capsys.readouterr()
    assert captured.out == ""
    lines = captured.err.splitlines()
    assert len(lines) == 1, captured.err
    return lines[0]


def test_cli_unreachable_cluster_is_one_line(tmp_path, capsys, monkeypatch):
    port = _refused_port()
    monkeypatch.setenv("RAY_ADDRESS", f"127.0.0.1:{port}")  # the variable alone selects Ray
    out = tmp_path / "out"
    assert main(["synth", "--scene", SCENE, "--out", str(out), "--quiet"]) == 1
    assert _one_line(capsys) == (f"hwdisplay synth: device error: cannot reach the Ray cluster at 127.0.0.1:{port}: "
                                 "Connection refused (start one with ray start --head and pass the address it prints)")
    assert not out.exists()


def test_cli_missing_ray_and_bad_worker_count_are_one_line(tmp_path, capsys, monkeypatch):
    out = tmp_path / "out"
    monkeypatch.setitem(sys.modules, "ray", None)  # import ray fails as where it is not installed
    assert main(["synth", "--scene", SCENE, "--out", str(out), "--quiet", "--ray-address", "auto"]) == 1
    assert _one_line(capsys) == ("hwdisplay synth: device error: rendering on a Ray cluster needs Ray: pip install "
                                 "'hwdisplay[cluster]' (or pip install 'ray>=2.9')")
    assert main(["synth", "--scene", SCENE, "--out", str(out), "--quiet", "--render-workers", "0"]) == 2
    assert _one_line(capsys) == "hwdisplay synth: error: --render-workers must be at least 1, got 0"
    assert not out.exists()


def test_no_option_renders_in_process(monkeypatch):
    monkeypatch.delenv("RAY_ADDRESS", raising=False)
    scene = open_scene(SCENE)
    assert open_pool(scene) is None and scene.pool is None
