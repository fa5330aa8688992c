"""The containers' entrypoint and the local router, run outside Docker with the compose files' settings.

The router is docker/zenoh_router.py (the local router image's program) started with the compose
file's router command; only the router's address and the ports change (to free loopback ones,
every process bound to loopback). The router must pass compose.local.yaml's health check, the server
and console the very HEALTHCHECK commands the Dockerfile gives them, the server must be reachable
through the router, and the scheduler and worker roles must make a Dask cluster that collects.
"""

from __future__ import annotations

import os
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from waiting import wait_for

from models.config import PRESETS, preset
from models.data.collect import collect
from models.data.dataset import NoeDataset
from server.client import NoeClient
from terrains import CameraConfig, ElevationMap, save_terrain

from .test_docker_files import DOCKER, ROOT, healthcheck_command, load_compose, merged_compose

VENV_BIN = Path(sys.executable).parent


@pytest.fixture
def compose_router(tmp_path: Path, free_port: Callable[[], int]) -> Iterator[str]:
    """docker/zenoh_router.py run with the router service's command, on a free loopback port."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    command = [endpoint if arg == "tcp/[::]:7447" else arg for arg in load_compose()["services"]["router"]["command"]]
    test = merged_compose()["services"]["router"]["healthcheck"]["test"]
    assert test[:3] == ["CMD", "/opt/zenoh/bin/python", "/opt/zenoh/zenoh_router.py"]
    check = [sys.executable, str(DOCKER / "zenoh_router.py"), *test[3:-1], endpoint]  # the image's check, here
    log = tmp_path / "router.log"
    proc = subprocess.Popen([sys.executable, str(DOCKER / "zenoh_router.py"), *command],
                            stdout=log.open("wb"), stderr=subprocess.STDOUT, start_new_session=True)
    deadline = time.monotonic() + 30
    while subprocess.run(check, capture_output=True, timeout=30).returncode != 0:
        assert proc.poll() is None and time.monotonic() < deadline, log.read_text()
        time.sleep(0.2)
    yield endpoint
    proc.terminate()
    assert proc.wait(timeout=20) == 0, f"the router must stop cleanly on SIGTERM:\n{log.read_text()}"
    assert subprocess.run(check, capture_output=True, timeout=30).returncode == 1, "the check fails once it is gone"


def service_env(service: str, router: str | None = None, **overrides: str) -> dict[str, str]:
    """The process environment a compose service's container would see, pointed at ``router``."""
    env = {k: "" if v is None else str(v) for k, v in load_compose()["services"][service]["environment"].items()}
    if router is not None:
        assert env["NOE_ZENOH_CONNECT"] == "tcp/router:7447"
        env["NOE_ZENOH_CONNECT"] = router
    env.update(overrides)
    return {**os.environ, "PATH": f"{VENV_BIN}{os.pathsep}{os.environ['PATH']}", **env}


def start(service: str, env: dict[str, str], log: Path, *extra: str) -> subprocess.Popen:
    command = load_compose()["services"][service]["command"]
    return subprocess.Popen(["sh", str(DOCKER / "entrypoint.sh"), *command, *extra], env=env, cwd=ROOT,
                            stdout=log.open("wb"), stderr=subprocess.STDOUT, start_new_session=True)


def wait_healthy(stage: str, env: dict[str, str], proc: subprocess.Popen, log: Path, limit_s: float = 120) -> None:
    """Run the stage's HEALTHCHECK command until it succeeds, as Docker would."""
    argv = healthcheck_command(stage)
    deadline = time.monotonic() + limit_s
    while time.monotonic() < deadline:
        assert proc.poll() is None, f"{stage} exited with {proc.returncode}:\n{log.read_text()[-3000:]}"
        if subprocess.run(argv, env=env, capture_output=True, timeout=30).returncode == 0:
            return
        time.sleep(0.5)
    raise AssertionError(f"{stage} never became healthy:\n{log.read_text()[-3000:]}")


def stop(proc: subprocess.Popen) -> None:
    proc.terminate()
    try:
        proc.wait(timeout=20)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()


@pytest.fixture
def tiny_terrain_file(tmp_path: Path) -> Path:
    """A 60 m terrain at 2 m, so the server starts in seconds."""
    path = tmp_path / "t.npz"
    y, x = np.mgrid[0:31, 0:31] * 2.0
    save_terrain(ElevationMap((5.0 + 0.05 * x + 0.02 * y).astype(np.float32), 2.0), path)
    return path


def test_server_and_console_roles_run_with_the_compose_settings(compose_router: str, tiny_terrain_file: Path,
                                                                 tmp_path: Path, free_port) -> None:
    router = compose_router
    http_port, console_port = free_port(), free_port()
    server_env = service_env("server", router, NOE_HTTP_HOST="127.0.0.1", NOE_HTTP_PORT=str(http_port),
                             NOE_TERRAIN=str(tiny_terrain_file))
    server = start("server", server_env, tmp_path / "server.log")
    try:
        wait_healthy("server", server_env, server, tmp_path / "server.log")
        with NoeClient(router) as client:
            health = client.health(timeout_s=10)
        assert health.terrain_size_m == pytest.approx([60.0, 60.0])
        assert health.prefix == "noe"
        console_env = service_env("console", router, NOE_CONSOLE_HOST="127.0.0.1",
                                  NOE_CONSOLE_PORT=str(console_port))
        console = start("console", console_env, tmp_path / "console.log")
        try:
            wait_healthy("console", console_env, console, tmp_path / "console.log")
        finally:
            stop(console)
    finally:
        stop(server)


def test_scheduler_and_worker_roles_form_the_cluster_noe_collect_runs_on(small_terrain: ElevationMap,
                                                                         tmp_path: Path, free_port) -> None:
    """As with ``docker compose --profile collect``: a Dask scheduler, a worker of two processes, and
    ``noe collect --cluster`` from outside; the dataset is the one a local collection writes."""
    address = f"tcp://127.0.0.1:{free_port()}"
    port = address.rsplit(":", 1)[1]
    scheduler_env = service_env("scheduler", NOE_SCHEDULER_PORT=port)
    scheduler = start("scheduler", scheduler_env, tmp_path / "scheduler.log", "--host", "127.0.0.1")
    worker_env = service_env("worker", NOE_SCHEDULER=address, NOE_WORKER_PROCESSES="2")
    worker = start("worker", worker_env, tmp_path / "worker.log", "--host", "127.0.0.1")
    config = preset("lite", camera=CameraConfig(width=16, height=16),
                    data=replace(PRESETS["lite"].data, min_pair_distance_m=25.0, max_pair_distance_m=50.0,
                                 edge_margin_m=5.0, expert_time_s=0.5))
    try:
        summary = collect(small_terrain, config, tmp_path / "data", trajectories=2, cluster=address)
        for proc, log in ((scheduler, "scheduler.log"), (worker, "worker.log")):
            assert proc.poll() is None, (tmp_path / log).read_text()[-3000:]
    finally:
        stop(worker)
        stop(scheduler)
    assert summary.feasible == 2 and len(NoeDataset(tmp_path / "data").files) == 2
    assert "Starting established connection" in (tmp_path / "worker.log").read_text()


def test_with_a_token_file_the_roles_ask_for_it_and_their_health_checks_still_pass(
        compose_router: str, tiny_terrain_file: Path, tmp_path: Path, free_port) -> None:
    from server.client import ServerError

    token_file = tmp_path / "token"
    token_file.write_text("entrypoint-token-of-some-length\n")
    http_port, console_port = free_port(), free_port()
    server_env = service_env("server", compose_router, NOE_HTTP_HOST="127.0.0.1", NOE_HTTP_PORT=str(http_port),
                             NOE_TERRAIN=str(tiny_terrain_file), NOE_TOKEN_FILE=str(token_file))
    server = start("server", server_env, tmp_path / "server.log")
    try:
        wait_healthy("server", server_env, server, tmp_path / "server.log")
        with NoeClient(compose_router) as client, pytest.raises(ServerError, match="needs a token"):
            client.health(timeout_s=10)
        with NoeClient(compose_router, token="entrypoint-token-of-some-length") as client:
            assert client.health(timeout_s=10).prefix == "noe"
        unauthenticated = {k: v for k, v in server_env.items() if k != "NOE_TOKEN_FILE"}
        assert subprocess.run(healthcheck_command("server"), env=unauthenticated, capture_output=True,
                              timeout=30).returncode != 0
        console_env = service_env("console", compose_router, NOE_CONSOLE_HOST="127.0.0.1",
                                  NOE_CONSOLE_PORT=str(console_port), NOE_TOKEN_FILE=str(token_file))
        console = start("console", console_env, tmp_path / "console.log")
        try:
            wait_healthy("console", console_env, console, tmp_path / "console.log")
        finally:
            stop(console)
    finally:
        stop(server)


def test_the_servers_health_check_fails_while_its_router_is_gone(small_terrain: ElevationMap, free_port) -> None:
    """The server's HEALTHCHECK command against a real server: healthy with no router configured,
    and with its router there; unhealthy, saying why, once the router it connects to is gone."""
    from server.http_transport import HttpServer
    from server.service import PlanningService
    from server.session import ZenohSettings
    from server.zenoh_transport import ZenohServer

    def check(port: int) -> subprocess.CompletedProcess:
        env = {**os.environ, "PATH": f"{VENV_BIN}{os.pathsep}{os.environ['PATH']}", "NOE_HTTP_PORT": str(port)}
        env.pop("NOE_TOKEN_FILE", None)
        return subprocess.run(healthcheck_command("server"), env=env, capture_output=True, text=True, timeout=30)

    endpoint = f"tcp/127.0.0.1:{free_port()}"
    router = ZenohSettings(mode="router", listen=(endpoint,)).open()
    with PlanningService(small_terrain) as service:
        http = HttpServer(service, "127.0.0.1", 0)
        try:
            assert check(http.port).returncode == 0  # no zenoh at all: router_connected is null
            zenoh = ZenohServer(service, ZenohSettings(listen=(f"tcp/127.0.0.1:{free_port()}",),
                                                       connect=(endpoint,), prefix="noecheck"))
            try:
                wait_for(lambda: service.health().router_connected is True, 30.0, "the router link", interval_s=0.1)
                assert check(http.port).returncode == 0
                router.close()
                wait_for(lambda: service.health().router_connected is False, 30.0, "the link to drop", interval_s=0.1)
                failed = check(http.port)
                assert failed.returncode == 1 and "the server does not reach its zenoh router" in failed.stderr
            finally:
                zenoh.close()
        finally:
            http.close()
            router.close()


def test_with_certificates_the_scheduler_and_worker_roles_speak_tls_only(tmp_path: Path, free_port,
                                                                        monkeypatch) -> None:
    from certificates import make_certificates
    from distributed import Client

    from models.cluster import TLS_VARIABLES, open_cluster

    certs = make_certificates(tmp_path)
    tls = dict(zip(TLS_VARIABLES.values(), (str(certs.ca), str(certs.cert), str(certs.key)), strict=True))
    port = str(free_port())
    scheduler_env = {**service_env("scheduler", NOE_SCHEDULER_PORT=port), **tls}
    scheduler = start("scheduler", scheduler_env, tmp_path / "scheduler.log", "--host", "127.0.0.1")
    worker_env = {**service_env("worker", NOE_SCHEDULER=f"tls://127.0.0.1:{port}"), **tls}
    worker = start("worker", worker_env, tmp_path / "worker.log", "--host", "127.0.0.1")
    try:
        for variable, path in tls.items():
            monkeypatch.setenv(variable, path)
        with open_cluster(address=f"tls://127.0.0.1:{port}") as client:
            assert client.submit(os.getpid).result(timeout=60) != os.getpid()
        with pytest.raises((OSError, TimeoutError)):  # plain TCP gets nowhere
            Client(f"tcp://127.0.0.1:{port}", timeout=3).close()
    finally:
        stop(worker)
        stop(scheduler)
    broken = {**service_env("worker"), **tls, "NOE_DASK_TLS_KEY": ""}
    done = subprocess.run(["sh", str(DOCKER / "entrypoint.sh"), "worker"], env=broken, capture_output=True,
                          text=True, timeout=30)
    assert done.returncode == 2 and "NOE_DASK_TLS_CERT needs NOE_DASK_TLS_CA_FILE and NOE_DASK_TLS_KEY" in done.stderr


def test_the_local_router_takes_a_zenoh_config_file_as_zenohd_does(tmp_path: Path, free_port) -> None:
    """``-c FILE``: the file's listen endpoint when no flag names one, the flag's when one does."""
    from_file, from_flag = free_port(), free_port()
    path = tmp_path / "router.json5"
    path.write_text(f'{{ listen: {{ endpoints: ["tcp/127.0.0.1:{from_file}"] }} }}\n')
    router = [sys.executable, str(DOCKER / "zenoh_router.py")]
    for flags, port in (([], from_file), (["--listen", f"tcp/127.0.0.1:{from_flag}"], from_flag)):
        proc = subprocess.Popen([*router, "-c", str(path), *flags], stdout=subprocess.DEVNULL,
                                stderr=subprocess.PIPE, start_new_session=True)
        try:
            deadline = time.monotonic() + 30
            while subprocess.run([*router, "--check", f"tcp/127.0.0.1:{port}"], capture_output=True,
                                 timeout=30).returncode != 0:
                assert proc.poll() is None and time.monotonic() < deadline, proc.stderr.read() if proc.stderr else ""
                time.sleep(0.2)
        finally:
            proc.terminate()
            assert proc.wait(timeout=20) == 0
