"""Collection and evaluation on a real Dask cluster on loopback: a scheduler and two spawned worker
processes (Dask's own ``LocalCluster``), reached by address as a remote cluster would be.

The datasets and expert results made there must equal the ones this process makes alone; a worker
SIGKILLed in the middle of a trajectory must cost nothing but time; a cluster that is not there is
one line.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from dataclasses import asdict, replace
from pathlib import Path

import h5py
import numpy as np
import pytest
from distributed import Client, LocalCluster

from models.cluster import environment_kept
from models.config import NoeConfig, preset
from models.data.collect import collect
from models.evaluation.results import evaluate_to_dir
from models.evaluation.runs import run_expert, sample_pairs
from terrains import CameraConfig, ElevationMap


@pytest.fixture(scope="module")
def cluster() -> Iterator[tuple[str, Client]]:
    """Two worker processes of one thread each on loopback; the scheduler's address and a client of it
    (the environment kept: LocalCluster's OMP_NUM_THREADS=1 stays out of later tests)."""
    with environment_kept(), LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
                                          dashboard_address=None) as local, Client(local) as client:
        yield local.scheduler_address, client


def test_a_local_cluster_leaves_this_processs_environment_as_it_found_it() -> None:
    """Dask's LocalCluster sets OMP_NUM_THREADS=1 (and PYTHONHASHSEED, ...) in the process that starts it;
    ``noe reproduce`` trains after collecting, and its trainings would inherit one thread."""
    from models.cluster import open_cluster

    before = dict(os.environ)
    with open_cluster(workers=1) as client:
        assert client.submit(os.getpid).result() != os.getpid()
    assert dict(os.environ) == before


def tiny_config(*, algorithm: str = "rrtconnect", expert_time_s: float = 2.0) -> NoeConfig:
    """16 px cameras, short pairs on the small terrain's 60 m training quarter. RRT-Connect stops at
    its first path, which its seed fixes: the same pair gives the same path in any process."""
    lite = preset("lite")
    data = replace(lite.data, min_pair_distance_m=25.0, max_pair_distance_m=50.0, edge_margin_m=5.0,
                   expert_time_s=expert_time_s)
    return preset("lite", camera=CameraConfig(width=16, height=12), data=data,
                  expert=replace(lite.expert, algorithm=algorithm))


def trajectory(path: Path) -> tuple[dict[str, np.ndarray], dict[str, object]]:
    """Every array of a trajectory file, and its attributes but the machine-dependent planning time."""
    with h5py.File(path) as f:
        arrays = {key: f[key][()] for key in f}
        attrs = {key: f.attrs[key] for key in f.attrs if key != "planning_time_s"}
    return arrays, attrs


def assert_same_dataset(a: Path, b: Path) -> None:
    """Same meta.json, terrain, file names, samples and images."""
    assert json.loads((a / "meta.json").read_text()) == json.loads((b / "meta.json").read_text())
    assert (a / "terrain.npy").read_bytes() == (b / "terrain.npy").read_bytes()
    names = sorted(p.name for p in a.iterdir())
    assert names == sorted(p.name for p in b.iterdir())
    assert not [n for n in names if n.endswith(".tmp")]
    for name in names:
        if name.endswith(".skip"):
            assert (a / name).read_text() == (b / name).read_text()
        elif name.endswith(".h5"):
            (arrays_a, attrs_a), (arrays_b, attrs_b) = trajectory(a / name), trajectory(b / name)
            assert arrays_a.keys() == arrays_b.keys()
            for key in arrays_a:
                np.testing.assert_array_equal(arrays_a[key], arrays_b[key], err_msg=f"{name}: {key}")
            assert attrs_a.keys() == attrs_b.keys()
            for key in attrs_a:
                np.testing.assert_array_equal(attrs_a[key], attrs_b[key], err_msg=f"{name}: {key}")


def test_collection_on_two_workers_equals_the_local_run(cluster, small_terrain: ElevationMap,
                                                        tmp_path: Path) -> None:
    from distributed import get_task_stream

    address, client = cluster
    config = tiny_config()
    local = collect(small_terrain, config, tmp_path / "local", trajectories=4, seed=3)
    with get_task_stream(client) as stream:
        remote = collect(small_terrain, config, tmp_path / "remote", trajectories=4, seed=3, cluster=address)
    assert local.feasible == remote.feasible == 4 and remote.samples_written == local.samples_written
    assert len({task["worker"] for task in stream.data if task["key"].startswith("noe-collect-")}) == 2
    assert_same_dataset(tmp_path / "local", tmp_path / "remote")
    resumed = collect(small_terrain, config, tmp_path / "remote", trajectories=5, seed=3, cluster=address)
    local_more = collect(small_terrain, config, tmp_path / "local", trajectories=5, seed=3)
    assert resumed.resumed == local_more.resumed >= 4 and resumed.feasible == 5
    assert_same_dataset(tmp_path / "local", tmp_path / "remote")


def _kill_the_worker_running(client: Client, key_suffix: str, killed: list[int], stop: threading.Event) -> None:
    """SIGKILL the worker process that runs a task whose key ends in ``key_suffix``, once it has run 1 s."""
    while not stop.is_set():
        for worker, keys in client.processing().items():
            if any(str(k).startswith("noe-collect-") and str(k).endswith(key_suffix) for k in keys):
                time.sleep(1.0)
                pid = client.run(os.getpid, workers=[worker])[worker]
                os.kill(pid, signal.SIGKILL)
                killed.append(pid)
                return
        time.sleep(0.05)


def test_a_killed_workers_trajectory_is_collected_elsewhere(cluster, small_terrain: ElevationMap,
                                                            tmp_path: Path) -> None:
    address, client = cluster
    config = tiny_config(algorithm="rrtstar", expert_time_s=3.0)  # each task runs 3 s: time to kill it
    killed: list[int] = []
    stop = threading.Event()
    killer = threading.Thread(target=_kill_the_worker_running, args=(client, "-1", killed, stop), daemon=True)
    killer.start()
    try:
        summary = collect(small_terrain, config, tmp_path / "d", trajectories=3, seed=1, cluster=address)
    finally:
        stop.set()
        killer.join(timeout=30)
    assert len(killed) == 1, "the worker running pair 1 was killed"
    assert summary.feasible == 3
    assert (tmp_path / "d" / "traj_00001.h5").is_file() or (tmp_path / "d" / "traj_00001.skip").is_file()
    assert not list((tmp_path / "d").glob("*.tmp"))
    client.wait_for_workers(2, timeout=60)  # the nanny restarts the killed process
    assert killed[0] not in client.run(os.getpid).values()


def test_parallel_expert_evaluation_equals_the_serial_one(cluster, small_terrain: ElevationMap) -> None:
    """RRT* with a fixed seed and iteration count: the same paths on 2 workers as in this process."""
    address, _ = cluster
    pairs = sample_pairs(small_terrain, 4, seed=2, min_distance_m=30.0, max_distance_m=50.0)
    expert = preset("lite").expert
    serial = run_expert(small_terrain, pairs, expert, time_s=60.0, seed=5, iterations=150)
    parallel = run_expert(small_terrain, pairs, expert, time_s=60.0, seed=5, iterations=150, cluster=address)
    assert [r.pair.index for r in parallel] == [0, 1, 2, 3]
    assert any(r.path.feasible for r in serial)
    for s, p in zip(serial, parallel, strict=True):
        assert s.path.feasible == p.path.feasible and s.path.extras["iterations"] == p.path.extras["iterations"]
        np.testing.assert_array_equal(s.path.positions, p.path.positions)
        np.testing.assert_equal(asdict(s.metrics), asdict(p.metrics))  # NaN equals NaN here


def test_evaluation_on_two_workers_equals_the_local_run(cluster, small_terrain: ElevationMap,
                                                        tmp_path: Path) -> None:
    address, _ = cluster
    docs = [evaluate_to_dir(small_terrain, {}, tmp_path / name, pairs=2, seed=4, expert_time_s=60.0,
                            expert_iterations=100, **where)
            for name, where in (("local", {}), ("remote", {"cluster": address}))]
    for doc in docs:
        for row in doc["per_pair"]["expert"]:
            row.pop("inference_ms")  # the planning time spent
        doc["planners"]["expert"] = {k: v for k, v in doc["planners"]["expert"].items() if "inference" not in k}
    assert docs[0] == docs[1]
    assert docs[0]["expert_iterations"] == 100 and docs[0]["planners"]["expert"]["planned"] >= 1


@pytest.mark.parametrize("command", [
    ["collect", "--terrain", "{terrain}", "--out", "{out}"],
    ["evaluate", "--terrain", "{terrain}", "--out", "{out}", "--pairs", "1"],
])
def test_an_unreachable_cluster_is_one_line(command: list[str], small_terrain: ElevationMap, tmp_path: Path,
                                           free_port) -> None:
    from terrains import save_terrain

    terrain = save_terrain(small_terrain, tmp_path / "t.npz")
    address = f"tcp://127.0.0.1:{free_port()}"
    args = [a.format(terrain=terrain, out=tmp_path / "out") for a in command]
    t0 = time.monotonic()
    done = subprocess.run([sys.executable, "-m", "noe", *args, "--cluster", address], capture_output=True,
                          text=True, timeout=120)
    assert done.returncode == 2
    lines = [line for line in done.stderr.splitlines() if line.startswith("noe: error:")]
    assert lines == [f"noe: error: no Dask scheduler answers at {address} (Timed out trying to connect to "
                     f"{address} after 10 s): start one with `dask scheduler`, see docs/scaling.md"]
    assert "Traceback" not in done.stderr
    assert time.monotonic() - t0 < 60


def test_a_tls_cluster_is_reached_with_the_certificates_the_environment_names(tmp_path: Path, monkeypatch) -> None:
    """A scheduler and worker that speak only TLS: ``open_cluster("tls://...")`` presents the
    certificate named by NOE_DASK_TLS_*, and without those variables it is one line."""
    from certificates import make_certificates
    from distributed.security import Security

    from models.cluster import TLS_VARIABLES, open_cluster
    from terrains.errors import NoeError

    certs = make_certificates(tmp_path)
    files = {"ca_file": str(certs.ca), "cert": str(certs.cert), "key": str(certs.key)}
    nodes = Security(require_encryption=True, tls_ca_file=files["ca_file"],
                     **{f"tls_{role}_{part}": files[part] for role in ("scheduler", "worker", "client")
                        for part in ("cert", "key")})
    with environment_kept(), LocalCluster(n_workers=1, threads_per_worker=1, processes=True, protocol="tls",
                                          host="127.0.0.1", security=nodes, dashboard_address=None) as local:
        address = local.scheduler_address
        assert address.startswith("tls://")
        with pytest.raises(NoeError, match="a tls:// cluster needs certificates: set NOE_DASK_TLS_CA_FILE, "
                                           "NOE_DASK_TLS_CERT, NOE_DASK_TLS_KEY"):
            with open_cluster(address=address):
                pass
        for variable, path in zip(TLS_VARIABLES.values(), (certs.ca, certs.cert, certs.key), strict=True):
            monkeypatch.setenv(variable, str(path))
        with open_cluster(address=address) as client:
            assert client.submit(os.getpid).result(timeout=60) != os.getpid()
        monkeypatch.setenv("NOE_DASK_TLS_KEY", str(tmp_path / "missing.key"))
        with pytest.raises(NoeError, match="NOE_DASK_TLS_KEY=.*missing.key: no such file"):
            with open_cluster(address=address):
                pass
