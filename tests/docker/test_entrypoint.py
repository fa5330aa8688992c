"""The containers' entrypoint, run outside Docker with the compose file's settings.

A Python zenoh router stands in for the ``eclipse/zenoh`` container; only the router's address and
the ports change (to free loopback ones). The server and console must then pass the very
HEALTHCHECK commands the Dockerfile gives them, and the server must be reachable through the router.
"""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from models.config import PRESETS, preset
from server.client import NoeClient
from server.collection import CollectionCoordinator
from server.session import ZenohSettings
from terrains import CameraConfig, ElevationMap, save_terrain

from .test_docker_files import DOCKER, ROOT, healthcheck_command, load_compose

VENV_BIN = Path(sys.executable).parent


def free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def service_env(service: str, router: str, **overrides: str) -> dict[str, str]:
    """The process environment a compose service's container would see, pointed at ``router``."""
    env = {k: str(v) for k, v in load_compose()["services"][service]["environment"].items()}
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


def test_server_and_console_roles_run_with_the_compose_settings(router: str, tiny_terrain_file: Path,
                                                                 tmp_path: Path) -> None:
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


def test_worker_role_collects_for_a_coordinator_behind_the_router(router: str, small_terrain: ElevationMap,
                                                                 tmp_path: Path) -> None:
    """As with ``docker compose --profile collect``: worker and coordinator both clients of the router."""
    config = preset("lite", camera=CameraConfig(width=16, height=16),
                    data=replace(PRESETS["lite"].data, min_pair_distance_m=25.0, max_pair_distance_m=50.0,
                                 edge_margin_m=5.0, expert_time_s=0.5))
    worker = start("worker", service_env("worker", router, NOE_PREFIX="noedocker"), tmp_path / "worker.log",
                   "--exit-when-done")
    session = ZenohSettings(mode="client", listen=(), connect=(router,), prefix="noedocker").open()
    try:
        coordinator = CollectionCoordinator(session, "noedocker", small_terrain, config, tmp_path / "data",
                                            trajectories=1)

        def alive(_: CollectionCoordinator) -> None:
            assert worker.poll() is None, (tmp_path / "worker.log").read_text()[-3000:]

        summary = coordinator.wait(alive)
        coordinator.close()
        assert worker.wait(timeout=60) == 0
    finally:
        session.close()
        if worker.poll() is None:
            stop(worker)
    assert summary.feasible == 1 and len(list((tmp_path / "data").glob("traj_*.h5"))) == 1
