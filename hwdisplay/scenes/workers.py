"""Rendering a scene's rays in local worker processes or as tasks on a Ray cluster.

A layer under the renderer protocol (:class:`~hwdisplay.scenes.base.Scene`): the scene in the parent keeps
its cache and counters, and hands the rays its cache misses (and the uncounted reads of
:meth:`~hwdisplay.scenes.base.Scene.reference`) to a :class:`RenderPool`. Every worker rebuilds the scene
from its specification (:class:`SceneSource`: the spec string and, where the spec names a file, the
file's bytes) once, and then renders batches of flat ray indices with the scene's own ``_radiance``. Scenes
render a ray from its index alone (the built-ins analytically, the Mitsuba scene with samples seeded by
the ray index), so the radiance does not depend on which worker renders it nor on how rays are batched:
the result is identical to rendering in-process.

Two pools share one scheduler (:meth:`RenderPool.radiance`): :class:`ProcessPool` (``--render-workers N``,
processes started with ``spawn`` on this machine) and :class:`RayPool` (``--ray-address``/``RAY_ADDRESS``:
actors that hold the loaded scene, the source put into the object store once, batches collected with
``ray.wait``). A batch whose task fails (an exception in the worker, or the worker's death) is submitted
again, to a replacement worker where the old one died, at most :attr:`RenderPool.retries` times.

Fault injection for tests: where the environment variable ``HWDISPLAY_RENDER_FAULT`` names a file, the
first worker to remove that file fails its batch (the file's text ``exit``: the worker process dies;
anything else: the batch raises), so exactly one batch fails however many workers there are.
"""

from __future__ import annotations

import hashlib
import logging
import os
import socket
import tempfile
from abc import ABC, abstractmethod
from concurrent import futures
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass, field
from multiprocessing import get_context
from pathlib import Path

import numpy as np

from hwdisplay.errors import DeviceError, InputError
from hwdisplay.rays import RayLattice
from hwdisplay.scenes.base import Scene

#: Rays per task: large enough that a task's overhead (pickling, scheduling; ~1 ms) is small against
#: rendering it, small enough that the workers share a sampler iteration's few thousand rays.
BATCH_RAYS = 16384
#: Rays per task at least, when a call is split so that every worker gets a share.
MIN_BATCH_RAYS = 256
#: How often a failed batch is submitted again before the run fails.
RETRIES = 3
#: Seconds to wait for a TCP connection to a Ray head before calling it unreachable.
CONNECT_TIMEOUT_S = 5.0
FAULT_VARIABLE = "HWDISPLAY_RENDER_FAULT"


@dataclass(frozen=True)
class SceneSource:
    """What a worker needs to rebuild a scene: its specification and, for a scene file, the file's bytes.

    Attributes
    ----------
    spec
        The scene specification (``builtin:NAME?…``, or a path with options).
    display
        The display family the target was opened for (:func:`~hwdisplay.scenes.open_target`).
    lattice
        The parent's lattice, which the rebuilt scene must have.
    data
        The bytes of the file the spec's path names (``None`` for a built-in or a folder): a worker on
        another machine renders from them. Files that a scene file refers to (meshes, textures) are not
        shipped; they must be at the same path on every node.
    variant
        The Mitsuba variant the parent renders with (``None`` for a scene Mitsuba does not render): a worker
        renders with it too, so that a node with a GPU gives the same radiance as the parent's CPU (or fails
        in one line where the variant does not load there).
    """

    spec: str
    display: str
    lattice: RayLattice
    data: bytes | None = field(default=None, repr=False)
    variant: str | None = None

    @classmethod
    def of(cls, scene: Scene, display: str = "dual-layer", ship: bool = True) -> SceneSource:
        """The source of ``scene``, opened from its specification ``scene.name`` for ``display``; with the bytes
        of the file it names where ``ship`` (for workers on other machines; local ones read the file)."""
        path = Path(scene.name.partition("?")[0])
        data = path.read_bytes() if ship and not scene.name.startswith("builtin:") and path.is_file() else None
        variant = scene.metadata.get("variant")
        return cls(scene.name, display, scene.lattice, data, variant if isinstance(variant, str) else None)

    def open(self) -> Scene:
        """Rebuild the scene: from the spec's own path where it holds the shipped bytes, else from a copy of
        the bytes in a temporary folder (the scene is loaded before this returns, so the copy may go)."""
        from hwdisplay.scenes import open_target

        if self.variant is not None:  # before the scene loads the backend its own way
            from hwdisplay.scenes.mitsuba_backend import load_backend

            try:
                load_backend(self.variant)
            except DeviceError as error:
                raise DeviceError(f"a render worker cannot render {self.spec} as the parent does: {error}") from None
        spec = self.spec
        with tempfile.TemporaryDirectory(prefix="hwdisplay-scene-") as folder:
            if self.data is not None:
                path, _, query = spec.partition("?")
                if not _holds(Path(path), self.data):
                    copy = Path(folder) / Path(path).name
                    copy.write_bytes(self.data)
                    spec = str(copy) + ("?" + query if query else "")
            scene = open_target(spec, self.display)
        if scene.lattice != self.lattice:
            raise DeviceError(f"a render worker rebuilt {self.spec} with lattice {scene.lattice}, not "
                              f"{self.lattice} as in the parent")
        return scene


def _holds(path: Path, data: bytes) -> bool:
    """Whether ``path`` is a file with exactly ``data`` (so references relative to it resolve as in the parent)."""
    try:
        return path.is_file() and hashlib.sha256(path.read_bytes()).digest() == hashlib.sha256(data).digest()
    except OSError:
        return False


def _fault() -> None:
    """The fault injection of the module docstring: fail this batch if this worker claims the fault file."""
    path = os.environ.get(FAULT_VARIABLE)
    if not path:
        return
    try:
        mode = Path(path).read_text().strip()
        os.remove(path)  # atomic: one worker wins
    except OSError:
        return
    if mode == "exit":
        os._exit(70)
    raise RuntimeError(f"fault injected through {FAULT_VARIABLE}")


def render_batch(scene: Scene, index: np.ndarray) -> np.ndarray:
    """One task's work in a worker: the radiance of ``index`` (float32, ``(n, channels)``)."""
    _fault()
    return scene.reference(index)


class RenderPool(ABC):
    """Workers that render batches of one scene's rays; :meth:`radiance` splits, schedules and retries.

    Parameters
    ----------
    workers
        Number of workers (processes or actors).
    batch_rays
        Rays per task at most.
    retries
        Submissions of a failed batch after the first, at most.
    """

    def __init__(self, workers: int, batch_rays: int = BATCH_RAYS, retries: int = RETRIES) -> None:
        if workers < 1:
            raise InputError(f"render workers must be at least 1, got {workers}")
        self.workers = workers
        self.batch_rays = batch_rays
        self.retries = retries
        self.tasks = 0
        self.failures = 0

    @abstractmethod
    def describe(self) -> str:
        """Where rays are rendered, for the run's record (``result.json``'s ``rendered_on``)."""

    @abstractmethod
    def _submit(self, index: np.ndarray):
        """Start rendering ``index`` on a worker; a handle for :meth:`_wait` and :meth:`_result`."""

    @abstractmethod
    def _wait(self, handles: list) -> list:
        """Block until at least one of ``handles`` is done; the done ones."""

    @abstractmethod
    def _result(self, handle) -> np.ndarray:
        """The radiance a done task returned; raises what the task raised."""

    @abstractmethod
    def _recover(self, handle, error: Exception) -> None:
        """Replace the worker of a failed task if it died (called before the batch is submitted again)."""

    @abstractmethod
    def close(self) -> None:
        """Stop the workers."""

    def __enter__(self) -> RenderPool:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def radiance(self, index: np.ndarray) -> np.ndarray:
        """Radiance of ``index`` rendered by the workers, in the order of ``index``.

        The rays are cut into contiguous batches (at most :attr:`batch_rays`, and at least one per worker
        where there are :data:`MIN_BATCH_RAYS` rays for each); at most two batches per worker are in flight.
        """
        n = index.size
        count = max(-(-n // self.batch_rays), min(self.workers, n // MIN_BATCH_RAYS), 1)
        bounds = np.linspace(0, n, count + 1).astype(np.int64)
        out: np.ndarray | None = None
        todo = list(range(count))[::-1]
        attempts = [0] * count
        pending: dict = {}
        while todo or pending:
            while todo and len(pending) < 2 * self.workers:
                b = todo.pop()
                pending[self._submit(index[bounds[b]:bounds[b + 1]])] = b
                self.tasks += 1
            for handle in self._wait(list(pending)):
                b = pending.pop(handle)
                try:
                    values = self._result(handle)
                except Exception as error:  # a failed task: the worker's exception or its death
                    self.failures += 1
                    attempts[b] += 1
                    if attempts[b] > self.retries:
                        times = f"{attempts[b]} time{'s' * (attempts[b] > 1)}"
                        raise DeviceError(f"rendering rays {index[bounds[b]]}…{index[bounds[b + 1] - 1]} failed "
                                          f"{times} on {self.describe()}: {_last_line(error)}") from None
                    self._recover(handle, error)
                    todo.append(b)
                    continue
                if out is None:
                    out = np.empty((n, values.shape[1]), dtype=np.float32)
                out[bounds[b]:bounds[b + 1]] = values
        return out if out is not None else np.empty((0, 0), dtype=np.float32)


def _last_line(error: BaseException) -> str:
    """The type and the last line of an error (a Ray task error ends with the worker's own exception)."""
    text = str(error).strip().splitlines()
    return f"{type(error).__name__}: {text[-1] if text else ''}".strip()


_WORKER_SCENE: Scene | None = None


def _process_init(source: SceneSource) -> None:
    global _WORKER_SCENE
    _WORKER_SCENE = source.open()


def _process_task(index: np.ndarray) -> np.ndarray:
    return render_batch(_WORKER_SCENE, index)


class ProcessPool(RenderPool):
    """``workers`` local processes (``spawn``), each holding the scene rebuilt from ``source``."""

    def __init__(self, source: SceneSource, workers: int, **kwargs) -> None:
        super().__init__(workers, **kwargs)
        self.source = source
        self._executor = self._start()

    def _start(self) -> futures.ProcessPoolExecutor:
        return futures.ProcessPoolExecutor(self.workers, mp_context=get_context("spawn"),
                                           initializer=_process_init, initargs=(self.source,))

    def describe(self) -> str:
        return f"{self.workers} local worker process{'es' * (self.workers > 1)}"

    def _submit(self, index: np.ndarray) -> futures.Future:
        try:
            future = self._executor.submit(_process_task, index)
        except BrokenProcessPool:  # a worker died since the last batch: its batches fail and come back
            self._restart()
            future = self._executor.submit(_process_task, index)
        future.executor = self._executor  # which pool ran it: a dead worker breaks that pool only
        return future

    def _wait(self, handles: list) -> list:
        return list(futures.wait(handles, return_when=futures.FIRST_COMPLETED).done)

    def _result(self, handle: futures.Future) -> np.ndarray:
        return handle.result()

    def _recover(self, handle: futures.Future, error: Exception) -> None:
        if isinstance(error, BrokenProcessPool) and handle.executor is self._executor:
            self._restart()

    def _restart(self) -> None:
        self._executor.shutdown(wait=False, cancel_futures=True)
        self._executor = self._start()

    def close(self) -> None:
        self._executor.shutdown(wait=True, cancel_futures=True)


class _SceneActor:
    """A Ray actor holding one loaded scene (the class is made remote in :class:`RayPool`)."""

    def __init__(self, source: SceneSource) -> None:
        self.scene = source.open()

    def render(self, index: np.ndarray) -> np.ndarray:
        return render_batch(self.scene, index)


def _import_ray():
    try:
        import ray
    except ImportError:
        raise DeviceError("rendering on a Ray cluster needs Ray: pip install 'hwdisplay[cluster]' "
                          "(or pip install 'ray>=2.9')") from None
    return ray


def _check_reachable(address: str) -> None:
    """One TCP connection to a ``HOST:PORT`` (or ``ray://HOST:PORT``) address, so that an unreachable head is
    one line now rather than Ray's minute of retries."""
    host, sep, port = address.removeprefix("ray://").rpartition(":")
    if not sep or not port.isdigit():
        return  # "auto", "local": Ray resolves them
    try:
        socket.create_connection((host.strip("[]"), int(port)), timeout=CONNECT_TIMEOUT_S).close()
    except OSError as error:
        raise DeviceError(f"cannot reach the Ray cluster at {address}: {error.strerror or error} (start one with "
                          "ray start --head and pass the address it prints)") from None


class RayPool(RenderPool):
    """Ray actors that hold the scene rebuilt from ``source``, on the cluster at ``address``.

    ``address`` is a Ray address (``HOST:PORT`` of a head started with ``ray start --head``, ``auto``,
    ``ray://HOST:PORT`` for Ray Client, or ``local`` for a cluster of this machine started here); where
    Ray is already initialised in this process its cluster is used as it is. ``workers`` defaults to the
    cluster's CPUs; each actor reserves one. A connection this pool made is closed by :meth:`close`.
    """

    def __init__(self, source: SceneSource, address: str | None = None, workers: int | None = None,
                 **kwargs) -> None:
        ray = self.ray = _import_ray()
        self.address = address
        if address not in (None, "", "local", "auto"):
            _check_reachable(address)
        self._owner = not ray.is_initialized()
        if self._owner:
            local = address in (None, "", "local")
            try:
                ray.init(address=address or None, logging_level=logging.ERROR, log_to_driver=False,
                         **({"include_dashboard": False} if local else {}))
            except (ConnectionError, RuntimeError, ValueError) as error:
                raise DeviceError(f"cannot connect to the Ray cluster at {address}: {_last_line(error)}") from None
        try:
            cpus = int(ray.cluster_resources().get("CPU", 1))
            super().__init__(workers or max(cpus, 1), **kwargs)
            self._source = ray.put(source)  # one copy in the object store, read by every actor
            self._actor_class = ray.remote(num_cpus=1)(_SceneActor)
            self._actors = [self._actor_class.remote(self._source) for _ in range(self.workers)]
            self._sent: dict = {}
        except BaseException:
            self._disconnect()
            raise

    def describe(self) -> str:
        if not self._owner:
            where = "the Ray cluster this process was connected to"
        else:
            where = "a local cluster" if self.address in (None, "", "local") else self.address
        return f"{self.workers} Ray actor{'s' * (self.workers > 1)} on {where}"

    def _submit(self, index: np.ndarray):
        load = {id(actor): 0 for actor in self._actors}
        for actor in self._sent.values():
            load[id(actor)] = load.get(id(actor), 0) + 1
        actor = min(self._actors, key=lambda a: load[id(a)])
        ref = actor.render.remote(index)
        self._sent[ref] = actor
        return ref

    def _wait(self, handles: list) -> list:
        ready, _ = self.ray.wait(handles, num_returns=1)
        return ready

    def _result(self, handle) -> np.ndarray:
        actor = self._sent.pop(handle)
        try:
            return np.array(self.ray.get(handle), dtype=np.float32)
        except self.ray.exceptions.RayActorError:
            self._sent[handle] = actor  # for _recover: which actor died
            raise

    def _recover(self, handle, error: Exception) -> None:
        actor = self._sent.pop(handle, None)
        if actor is not None and actor in self._actors:
            self._actors[self._actors.index(actor)] = self._actor_class.remote(self._source)

    def _disconnect(self) -> None:
        if self._owner:
            self.ray.shutdown()

    def close(self) -> None:
        for actor in self._actors:
            self.ray.kill(actor)
        self._actors = []
        self._disconnect()


def open_pool(scene: Scene, display: str = "dual-layer", workers: int | None = None,
              ray_address: str | None = None) -> RenderPool | None:
    """The pool that renders ``scene``'s rays (``--render-workers``, ``--ray-address``), attached to it.

    ``ray_address`` (or the ``RAY_ADDRESS`` environment variable, where ``ray_address`` is ``None``) selects
    Ray, with ``workers`` actors (default: the cluster's CPUs); else ``workers`` local processes; neither:
    ``None``, and the scene renders in-process. Close the pool (a context manager) when the run is done.
    """
    address = ray_address if ray_address is not None else os.environ.get("RAY_ADDRESS") or None
    if address is None and workers is None:
        return None
    if address is not None:
        pool: RenderPool = RayPool(SceneSource.of(scene, display), address, workers)
    else:
        pool = ProcessPool(SceneSource.of(scene, display, ship=False), workers)
    scene.pool = pool
    return pool
