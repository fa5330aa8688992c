"""Work spread over processes or machines on Dask distributed (``docs/scaling.md`` says why Dask).

    with open_cluster(workers=2) as client:                      # a local cluster of 2 worker processes
    with open_cluster(address="tcp://HEAD:8786") as client:      # a running one (`dask scheduler`)
    with open_cluster(address="tls://HEAD:8786") as client:      # over TLS: certificates from NOE_DASK_TLS_*
        for result in run_tasks(client, WorkerRun(name, build), task, items, want_more=...):
            ...

A *run* is one collection or evaluation. Its :class:`WorkerRun` goes to every worker of the cluster
once, also to workers that join or are restarted later (a Dask worker plugin), and says how to build
the run's per-worker state: an expert, a renderer (one GL context per process) and a collision cost.
Each worker builds that state on its first task, in the thread that runs tasks, and keeps it for the
run (:func:`run_state`); worker processes are spawned, never forked (a fork inherits GL state), and
run one task at a time. Tasks are plain Dask tasks: the scheduler runs a dead worker's task again on
another worker, and results come back as they finish, so the caller can store each one at once.

Dask unpickles what it is sent: whoever reaches a scheduler runs code on every worker. A
``tls://`` address makes the client present a certificate and trust only the authority named by
:data:`TLS_VARIABLES` (the scheduler and workers started with the same files and ``--protocol
tls``, docs/scaling.md), so a scheduler beyond loopback talks only to holders of a certificate.
"""

from __future__ import annotations

import logging
import os
import threading
from collections.abc import Callable, Iterable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from distributed import Client, KilledWorker, LocalCluster, WorkerPlugin, as_completed, get_worker
from distributed.security import Security

from terrains.errors import NoeError

CONNECT_TIMEOUT_S = 10.0
"""How long to try reaching a cluster's scheduler before giving up with one line."""
WORKERS_TIMEOUT_S = 60.0
"""How long to wait for a reachable cluster to have at least one worker."""
IN_FLIGHT_PER_THREAD = 2
"""Tasks handed out per worker thread: the one it runs and the next."""
TLS_VARIABLES = {"tls_ca_file": "NOE_DASK_TLS_CA_FILE", "tls_client_cert": "NOE_DASK_TLS_CERT",
                 "tls_client_key": "NOE_DASK_TLS_KEY"}
"""The environment variables that name a ``tls://`` cluster's PEM files: the authority every node's
certificate is signed by, this node's certificate and its key (the container entrypoint reads the same)."""


def cluster_security(address: str) -> Security | None:
    """The TLS credentials for a ``tls://`` address, from :data:`TLS_VARIABLES`; None for any other."""
    if not address.startswith("tls://"):
        return None
    files = {field: os.environ.get(name, "") for field, name in TLS_VARIABLES.items()}
    missing = [TLS_VARIABLES[field] for field, path in files.items() if not path]
    if missing:
        raise NoeError(f"a tls:// cluster needs certificates: set {', '.join(missing)} (docs/scaling.md)")
    for field, path in files.items():
        if not Path(path).is_file():
            raise NoeError(f"{TLS_VARIABLES[field]}={path}: no such file")
    return Security(require_encryption=True, **files)


@contextmanager
def environment_kept() -> Iterator[None]:
    """Put ``os.environ`` back as it was on exit. Dask's ``LocalCluster`` sets ``OMP_NUM_THREADS=1``,
    ``PYTHONHASHSEED`` and more in the process that starts it; a training started after a
    collection would otherwise get one thread."""
    environ = dict(os.environ)
    try:
        yield
    finally:
        os.environ.clear()
        os.environ.update(environ)


@contextmanager
def open_cluster(*, workers: int = 1, address: str | None = None) -> Iterator[Client]:
    """A client of the cluster at ``address``, or of a local cluster of ``workers`` processes (closed after)."""
    import dask

    if address is None:
        if workers < 1:
            raise NoeError(f"need at least one worker, got {workers}")
        with environment_kept():
            try:
                with dask.config.set({"distributed.worker.multiprocessing-method": "spawn"}):
                    cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                                           host="127.0.0.1", dashboard_address=None)
            except RuntimeError as exc:  # a worker process that could not start (a script without a
                # `if __name__ == "__main__":` guard re-runs itself in every spawned worker)
                raise NoeError(f"the local Dask cluster of {workers} workers did not start: "
                               f"{_first_line(exc)}") from None
            try:
                with Client(cluster) as client:
                    yield client
            finally:
                # A worker process that holds OMPL and a GL context can take seconds to exit; the nanny
                # then kills it, which is how this local cluster should end anyway: no warning for it.
                nanny = logging.getLogger("distributed.nanny")
                level = nanny.level
                nanny.setLevel(logging.ERROR)
                try:
                    cluster.close()
                finally:
                    nanny.setLevel(level)
        return
    security = cluster_security(address)
    try:
        client = Client(address, timeout=CONNECT_TIMEOUT_S, security=security)
    except (OSError, TimeoutError, ValueError) as exc:
        raise NoeError(f"no Dask scheduler answers at {address} ({_first_line(exc)}): start one with "
                       "`dask scheduler`, see docs/scaling.md") from None
    with client:
        try:
            client.wait_for_workers(1, timeout=WORKERS_TIMEOUT_S)
        except TimeoutError:
            raise NoeError(f"the Dask cluster at {address} has no workers after {WORKERS_TIMEOUT_S:g} s: "
                           f"start some with `dask worker {address} --nthreads 1`") from None
        yield client


def _first_line(exc: BaseException) -> str:
    return (str(exc).strip().splitlines() or [type(exc).__name__])[0]


class WorkerRun(WorkerPlugin):
    """One run's recipe for the state each worker keeps: shipped once to every worker, present and future."""

    def __init__(self, name: str, build: Callable[[], Any]) -> None:
        self.name = name
        """Unique per run; tasks name the run they belong to."""
        self.build = build
        """Builds a worker's state (picklable: a top-level function or class and its arguments)."""


_HELD = threading.local()


def run_state(name: str) -> Any:
    """This worker's state for run ``name``: built on the first task of the run, kept until another run's.

    Held per thread, so a GL context is only ever used by the thread that made it; a state from an
    earlier run on a long-lived worker is closed (its ``close()``) when a new run starts here.
    """
    held = getattr(_HELD, "state", None)
    if held is not None and held[0] == name:
        return held[1]
    if held is not None:
        _HELD.state = None
        getattr(held[1], "close", lambda: None)()
    plugin = get_worker().plugins.get(name)
    if not isinstance(plugin, WorkerRun):
        raise NoeError(f"this worker has no run {name!r} (was it ended?)")
    state = plugin.build()
    _HELD.state = (name, state)
    return state


def run_tasks(client: Client, run: WorkerRun, task: Callable[[str, Any], Any], items: Iterable[Any], *,
              want_more: Callable[[int], bool] = lambda _: True) -> Iterator[Any]:
    """``task(run.name, item)`` on the cluster for each item; results in the order they finish.

    At most ``IN_FLIGHT_PER_THREAD`` tasks per worker thread are out (one running, one queued at
    the scheduler, so a worker starts its next task without waiting for this process), and a new
    one is submitted only while ``want_more(in_flight)`` holds, so a collection stops handing out
    pairs once those out would be enough. A finished task's result is dropped from the cluster as
    soon as it is yielded, so a worker that dies later costs no finished work.
    """
    todo = iter(items)
    client.register_plugin(run, name=run.name)
    finished = as_completed()
    in_flight = 0

    def refill() -> None:
        nonlocal in_flight
        slots = IN_FLIGHT_PER_THREAD * max(1, sum(client.nthreads().values()))
        while in_flight < slots and want_more(in_flight) and (item := next(todo, None)) is not None:
            finished.add(client.submit(task, run.name, item, pure=False, key=f"{run.name}-{item!r}"))
            in_flight += 1

    try:
        refill()
        for future in finished:
            in_flight -= 1
            try:
                result = future.result()
            except KilledWorker as exc:
                raise NoeError(f"task {future.key} was running on every worker that died under it "
                               f"({_first_line(exc)}); what finished before is kept") from None
            future.release()
            yield result
            refill()
    finally:
        for future in list(finished.futures):
            future.cancel()
        client.unregister_worker_plugin(run.name)
