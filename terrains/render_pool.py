"""Renders in parallel: renderer processes, each with its own GL context, fed from one queue.

Mesa's llvmpipe segfaults when two threads of one process render at once (docs/CONVENTIONS.md,
"Traps"), so the only way to render in parallel on a CPU is one GL context per process.
:class:`RenderPool` starts ``workers`` processes (``spawn``: a forked child hangs on inherited GL
state), each building one :class:`terrains.rendering.TerrainRenderer` once, and lends them to
calling threads: a thread takes an idle renderer (waiting in line, first come first served, when
all are busy), sends it one pose and gets the three images back. Any number of threads may call
:meth:`RenderPool.render` at once, for many small jobs each (a receding-horizon plan renders at
every step); a job costs a pipe round trip (about 40 KB of images) on top of the render. A job
waits in line at most its ``timeout_s``; one that a renderer does not answer in
``RENDER_TIMEOUT_S`` takes the renderer for hung (killed, replaced).

The images are those of a :class:`TerrainRenderer` in the calling process, pixel for pixel
(tested): the same scene, the same code, the same rasteriser. llvmpipe would start its own
rasteriser threads in each process, one per core; the pool already runs one process per core,
so by default (``render_threads=0``, llvmpipe's ``LP_NUM_THREADS``) each renderer draws in
its own thread instead: on a quiet 2-core machine a render takes 10 % less CPU (the same
pixels), and the threads of two processes do not contend for the same two cores. On a
machine shared with heavy jobs a process of one thread gets a smaller share of the CPU than one
of three (renders were 3-4x slower at a load of 18); ``render_threads=None`` keeps
llvmpipe's own choice for such a machine.

Failure and shutdown:

- A renderer process that dies while rendering (a segfault in the driver, the OOM killer) fails
  that job with a :class:`RenderLost` that says so (the caller may send the job again: another
  renderer can answer it); the other renderers keep serving. One that dies while idle fails
  nobody: the pool's keeper (:class:`terrains.processes.Keeper`) sees it within
  :data:`~terrains.processes.WATCH_S`. Either way a spare renderer, started and ready beforehand,
  takes its place at once, and the keeper starts the next spare in the background.
- :meth:`RenderPool.close` stops every process (killing one that does not stop at once) and
  fails the jobs still waiting; processes are daemonic and also exit when their pipe closes, so a
  parent that dies leaves no renderer behind.

:class:`SerialRenderer` (``workers = 0``) renders in the calling process: one renderer per thread,
one render at a time behind a process-wide lock; it is the baseline the serving benchmark
compares the pool against.
"""

from __future__ import annotations

import logging
import multiprocessing
import os
import queue
import signal
import threading
import time
from multiprocessing.connection import Connection, wait
from typing import Protocol

import numpy as np

from .camera import CameraConfig
from .elevation_map import ElevationMap
from .errors import NoeError
from .processes import READY, STOP_TIMEOUT_S, Keeper, Worker, await_start, end, exit_reason, has_ended, spawn
from .rendering import LOD_PIXELS, CameraImages, TerrainRenderer

log = logging.getLogger(__name__)

RENDER_TIMEOUT_S = 60.0
"""A renderer that has not answered one pose in this long is taken for hung: killed and replaced."""


class RenderError(NoeError):
    """A render job that could not be done: its renderer died, or the pool is shut down."""


class RenderLost(RenderError):
    """The renderer died (or hung) under this job; another renderer may answer it."""


class RenderTimeout(RenderError):
    """No renderer became free within the job's ``timeout_s``: the caller's time ran out, nothing failed."""


class Renderer(Protocol):
    """What a policy needs to see: the cameras, the map, and images at a pose from any thread."""

    camera: CameraConfig
    emap: ElevationMap

    def render(self, position: np.ndarray, quaternion_wxyz: np.ndarray, *,
               timeout_s: float | None = None) -> CameraImages: ...

    def close(self) -> None: ...


def default_workers() -> int:
    """As many renderer processes as the cores this process may run on."""
    if hasattr(os, "sched_getaffinity"):
        return max(1, len(os.sched_getaffinity(0)))
    return os.cpu_count() or 1


def make_renderer(emap: ElevationMap, camera: CameraConfig, *, lod_pixels: float = LOD_PIXELS,
                  workers: int | None = None, render_threads: int | None = 0) -> Renderer:
    """A :class:`RenderPool` of ``workers`` processes (``None``: one per core), or with 0 a
    :class:`SerialRenderer` in this process (which keeps the process's llvmpipe threads)."""
    if workers is not None and workers < 0:
        raise NoeError(f"render workers must be 0 (render in this process) or more, got {workers}")
    if workers == 0:
        return SerialRenderer(emap, camera, lod_pixels=lod_pixels)
    return RenderPool(emap, camera, lod_pixels=lod_pixels, workers=workers, render_threads=render_threads)


class RenderPool:
    """``workers`` renderer processes over one terrain and camera, and ``spares`` ready to replace
    one; :meth:`render` from any thread."""

    def __init__(self, emap: ElevationMap, camera: CameraConfig, *, lod_pixels: float = LOD_PIXELS,
                 workers: int | None = None, render_threads: int | None = 0, spares: int = 1) -> None:
        """``render_threads``: llvmpipe's threads per renderer process (0: it draws in the
        renderer's own thread; ``None``: llvmpipe's default, one per core, or ``LP_NUM_THREADS``).
        ``spares``: processes kept started and ready beside them (memory, no CPU), so that one that
        dies is replaced at once."""
        count = default_workers() if workers is None else int(workers)
        if count < 1:
            raise NoeError(f"a render pool needs at least one worker, got {count}")
        if not (isinstance(spares, int) and spares >= 0):
            raise NoeError(f"a render pool's spares must be 0 or more, got {spares!r}")
        if render_threads is not None and not (isinstance(render_threads, int) and render_threads >= 0):
            raise NoeError(f"render_threads must be None or a non-negative integer, got {render_threads!r}")
        self.render_threads = render_threads
        """llvmpipe threads in each renderer process (``None``: llvmpipe's choice)."""
        if not lod_pixels >= 0:
            raise NoeError(f"lod_pixels must be non-negative, got {lod_pixels!r}")
        self.emap = emap
        self.camera = camera
        self.lod_pixels = float(lod_pixels)
        self.workers = count
        """Renderer processes the pool keeps running."""
        self.spares = spares
        """Processes kept started and ready beside them, to replace one at once."""
        self.restarts = 0
        """Renderer processes replaced after dying."""
        self._ctx = multiprocessing.get_context("spawn")
        self._elevations = np.ascontiguousarray(emap.elevations, dtype=np.float32)
        self._idle: queue.Queue[Worker] = queue.Queue()
        self._all: list[Worker] = []
        """The workers in service, idle or lent to a job."""
        self._busy: set[Worker] = set()
        """The workers lent to a job."""
        self._lock = threading.Lock()
        self._closed = threading.Event()
        self._start_workers(count)
        self._keeper = Keeper("renderer process", self._spawn, spares=spares, deliver=self._deliver,
                              idle=self._idle_now, ended=self._replace)

    @property
    def pids(self) -> list[int]:
        """Process ids of the renderer processes that can render now (idle or busy, not the spares)."""
        with self._lock:
            return [w.process.pid for w in self._all if not has_ended(w.process)]

    @property
    def spare_pids(self) -> list[int]:
        """Process ids of the ready spares."""
        return self._keeper.spare_pids

    @property
    def busy(self) -> int:
        """Renderer processes lent to a job now."""
        with self._lock:
            return len(self._busy)

    def render(self, position: np.ndarray, quaternion_wxyz: np.ndarray, *,
               timeout_s: float | None = None) -> CameraImages:
        """The three images at a body pose, from the first renderer free; waits in line for at most
        ``timeout_s`` (``None``: as long as it takes; past it :class:`RenderTimeout`). Raises
        :class:`RenderError` when it fails."""
        pose = (np.asarray(position, dtype=np.float64).reshape(3), np.asarray(quaternion_wxyz, dtype=np.float64)
                .reshape(4))
        worker = self._checkout(timeout_s)
        try:
            worker.conn.send(pose)
            reply = self._receive(worker)
        except (OSError, EOFError):
            reply = _LOST
        with self._lock:
            self._busy.discard(worker)
        if reply is _LOST or reply is _HUNG:
            self._replace(worker)
            if self._closed.is_set():
                raise RenderError("the render pool is shut down")
            what = f"did not answer within {RENDER_TIMEOUT_S:g} s" if reply is _HUNG else \
                f"died while rendering ({exit_reason(worker.process)})"
            raise RenderLost(f"renderer process {worker.process.pid} {what}; it is being restarted")
        self._idle.put(worker)
        kind, *payload = reply
        if kind == "images":
            return CameraImages(*payload)
        if kind == "bad pose":
            raise NoeError(payload[0])
        raise RuntimeError(f"renderer process {worker.process.pid}: {payload[0]}")  # a bug: not the caller's

    def _checkout(self, timeout_s: float | None) -> Worker:
        deadline = None if timeout_s is None else time.monotonic() + timeout_s
        while True:
            if self._closed.is_set():
                raise RenderError("the render pool is shut down")
            wait_s = 0.25 if deadline is None else min(0.25, deadline - time.monotonic())
            if wait_s <= 0:
                raise RenderTimeout(f"no renderer was free within the time left ({timeout_s:.3g} s)")
            try:
                worker = self._idle.get(timeout=wait_s)
            except queue.Empty:
                continue
            with self._lock:
                known = worker in self._all
                if known and not has_ended(worker.process):
                    self._busy.add(worker)
                    return worker
            if known:
                self._replace(worker)  # died while idle: nobody's job was lost

    def _receive(self, worker: Worker) -> tuple:
        """The worker's reply, :data:`_LOST` if its process ended first, :data:`_HUNG` if it took too long."""
        ready = wait([worker.conn, worker.process.sentinel], timeout=RENDER_TIMEOUT_S)
        if not ready:
            return _HUNG
        if worker.conn in ready:
            try:
                return worker.conn.recv()
            except (OSError, EOFError):
                pass
        return _LOST

    # -- processes --------------------------------------------------------------------------

    def _spawn(self) -> Worker:
        return spawn(self._ctx, "noe-render", _serve, (self._elevations, self.emap.resolution_m, self.camera,
                                                       self.lod_pixels, self.render_threads))

    def _start_workers(self, count: int) -> None:
        """Start ``count`` renderers at once and wait for them all; the first failure ends them all."""
        workers = [self._spawn() for _ in range(count)]
        for worker in workers:
            failure = await_start(worker)
            if failure is not None:
                for each in workers:
                    end(each)
                raise RenderError(f"a renderer process {failure}")
        for worker in workers:
            self._deliver(worker)

    def _deliver(self, worker: Worker) -> bool:
        with self._lock:
            if self._closed.is_set():
                return False
            self._all.append(worker)
        self._idle.put(worker)
        return True

    def _idle_now(self) -> list[Worker]:
        with self._lock:
            return [w for w in self._all if w not in self._busy]

    def _replace(self, dead: Worker) -> None:
        """Take ``dead`` out of service, order its successor (a spare at once) and end it; nothing
        if another thread has done so already."""
        with self._lock:
            if dead not in self._all:
                return
            self._all.remove(dead)
            self._busy.discard(dead)
            closed = self._closed.is_set()
            if not closed:
                self.restarts += 1
        if not closed:
            self._keeper.order()
        end(dead)
        if not closed:
            log.warning("renderer process %s ended (%s); its successor takes over", dead.process.pid,
                        exit_reason(dead.process))

    def close(self) -> None:
        """Stop every renderer process; waiting and later jobs fail with :class:`RenderError`, and
        so do jobs in flight (their renderers are killed rather than waited for)."""
        self._closed.set()
        self._keeper.close()
        with self._lock:
            workers, self._all = self._all, []
            idle = [w for w in workers if w not in self._busy]
        for worker in idle:
            try:
                worker.conn.send(None)  # asks it to free its GL context and return
            except (OSError, ValueError):
                continue
        for worker in idle:
            worker.process.join(STOP_TIMEOUT_S)
        for worker in workers:
            end(worker)

    def __enter__(self) -> RenderPool:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()



_LOST = ("lost",)
"""The reply of a renderer process that ended before answering."""
_HUNG = ("hung",)
"""The reply of a renderer process that did not answer within ``RENDER_TIMEOUT_S``."""



def _serve(conn: Connection, elevations: np.ndarray, resolution_m: float, camera: CameraConfig,
           lod_pixels: float, render_threads: int | None) -> None:
    """A renderer process: build one renderer, then answer poses until told to stop or orphaned."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C reaches the whole group; the parent decides
    if render_threads is not None:  # llvmpipe reads it when the first GL context is made, below
        os.environ["LP_NUM_THREADS"] = str(render_threads)
    try:
        renderer = TerrainRenderer(ElevationMap(elevations, resolution_m), camera, lod_pixels=lod_pixels)
    except Exception as exc:  # noqa: BLE001 (reported to the parent, which raises it)
        conn.send(("failed", f"{type(exc).__name__}: {exc}"))
        return
    try:
        conn.send(READY)
    except OSError:
        return  # its parent died while it started
    with renderer:
        while True:
            try:
                pose = conn.recv()
            except (EOFError, OSError):
                return  # the parent is gone
            if pose is None:
                return
            conn.send(_render_one(renderer, *pose))


def _render_one(renderer: TerrainRenderer, position: np.ndarray, quaternion_wxyz: np.ndarray) -> tuple:
    try:
        images = renderer.render(position, quaternion_wxyz)
    except NoeError as exc:
        return ("bad pose", str(exc))
    except Exception as exc:  # noqa: BLE001 (the parent raises it for the job; the renderer lives on)
        return ("failed", f"render failed: {type(exc).__name__}: {exc}")
    return ("images", images.rgb_forward, images.rgb_tilted, images.depth_m)


class SerialRenderer:
    """Renderers in this process, one per calling thread, one render at a time (the baseline)."""

    def __init__(self, emap: ElevationMap, camera: CameraConfig, *, lod_pixels: float = LOD_PIXELS) -> None:
        self.emap = emap
        self.camera = camera
        self.lod_pixels = float(lod_pixels)
        self._local = threading.local()

    def render(self, position: np.ndarray, quaternion_wxyz: np.ndarray, *,
               timeout_s: float | None = None) -> CameraImages:
        """The three images at a pose, once the lock is free (within ``timeout_s``, else :class:`RenderTimeout`)."""
        if not _GL_LOCK.acquire(timeout=-1 if timeout_s is None else max(timeout_s, 0.0)):
            raise RenderTimeout(f"no renderer was free within the time left ({timeout_s:.3g} s)")
        try:
            renderer = getattr(self._local, "renderer", None)
            if renderer is None:  # a GL context belongs to the thread that made it
                renderer = self._local.renderer = TerrainRenderer(self.emap, self.camera, lod_pixels=self.lod_pixels)
            return renderer.render(position, quaternion_wxyz)
        finally:
            _GL_LOCK.release()

    def close(self) -> None:
        """Nothing to stop: each thread's context lives as long as its thread."""


_GL_LOCK = threading.Lock()
"""One render at a time per process: Mesa's llvmpipe segfaulted (in libLLVM) in one of five
benchmark runs with two threads rendering at once."""
