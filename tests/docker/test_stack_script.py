"""docker/stack.sh's bad input: a port in use, too little disk, no root to start dockerd.

Each must end as one line on stderr naming what to do, exit 2, with nothing started. The script
checks all three before it touches Docker, so these run without it (and leave a running dockerd,
if there is one, alone: they use a project name of their own and free ports).
"""

from __future__ import annotations

import os
import shutil
import socket
import subprocess
import tempfile
import uuid
from collections.abc import Iterator
from pathlib import Path

import pytest

from server.session import free_loopback_port

from .test_docker_files import DOCKER

STACK = DOCKER / "stack.sh"


def listening_socket() -> socket.socket:
    sock = socket.socket()
    sock.bind(("127.0.0.1", 0))
    sock.listen()
    return sock


@pytest.fixture
def held_ports() -> Iterator[list[socket.socket]]:
    """Three loopback ports held open (bound and listening) for the duration of a test."""
    socks = [listening_socket() for _ in range(3)]
    yield socks
    for sock in socks:
        sock.close()


def free_port_env(project: str) -> dict[str, str]:
    """Settings that point every host port of the stack at a port that is free right now."""
    ports = [free_loopback_port() for _ in range(3)]
    return {"COMPOSE_PROJECT_NAME": project, "NOE_ZENOH_PORT": str(ports[0]), "NOE_CONSOLE_PORT": str(ports[1]),
            "NOE_HTTP_PORTS": f"{ports[2]}-{ports[2]}", "NOE_SERVERS": "1"}


def run_up(env: dict[str, str], *, as_nobody: bool = False) -> subprocess.CompletedProcess[str]:
    """``stack.sh up``; ``as_nobody`` (when root) as user 65534, from a copy of ``docker/`` that user
    can reach (a checkout under a private directory, such as a fresh ``mktemp -d``, is not)."""
    if not (as_nobody and os.getuid() == 0):
        return subprocess.run(["bash", str(STACK), "up"], env={**os.environ, **env}, capture_output=True,
                              text=True, timeout=120)
    with tempfile.TemporaryDirectory() as tmp:
        os.chmod(tmp, 0o755)
        stack = Path(shutil.copytree(DOCKER, Path(tmp) / "docker")) / "stack.sh"
        return subprocess.run(["setpriv", "--reuid=65534", "--regid=65534", "--clear-groups", "bash", str(stack), "up"],
                              env={**os.environ, **env}, capture_output=True, text=True, timeout=120)


def project_containers(project: str) -> str:
    """The ids of every container of ``project`` (empty where no dockerd answers)."""
    try:
        out = subprocess.run(["docker", "ps", "-aq", "--filter", f"label=com.docker.compose.project={project}"],
                             capture_output=True, text=True, timeout=30)
    except FileNotFoundError:
        return ""
    return out.stdout.strip() if out.returncode == 0 else ""


def assert_one_line(result: subprocess.CompletedProcess[str], *words: str) -> str:
    lines = result.stderr.strip().splitlines()
    assert result.returncode == 2, result.stderr
    assert len(lines) == 1 and lines[0].startswith("noe docker: "), result.stderr
    for word in words:
        assert word in lines[0], lines[0]
    return lines[0]


@pytest.fixture
def project() -> Iterator[str]:
    name = f"noecheck{uuid.uuid4().hex[:8]}"
    yield name
    assert project_containers(name) == "", "nothing of the stack may be left behind"


@pytest.mark.parametrize("variable", ["NOE_ZENOH_PORT", "NOE_CONSOLE_PORT"])
def test_a_port_in_use_is_one_line_naming_the_port_and_the_setting(variable: str, project: str,
                                                                   held_ports: list[socket.socket]) -> None:
    port = held_ports[0].getsockname()[1]
    result = run_up({**free_port_env(project), variable: str(port)})
    assert_one_line(result, f"127.0.0.1:{port} is in use", variable)


def test_no_free_port_for_the_servers_is_one_line(project: str, held_ports: list[socket.socket]) -> None:
    port = held_ports[0].getsockname()[1]
    result = run_up({**free_port_env(project), "NOE_HTTP_PORTS": f"{port}-{port}", "NOE_SERVERS": "1"})
    assert_one_line(result, f"only 0 of the ports {port}-{port}", "NOE_HTTP_PORTS")


def test_too_little_disk_is_one_line_with_the_free_space(project: str) -> None:
    result = run_up({**free_port_env(project), "NOE_DOCKER_MIN_FREE_GB": str(10**9)})
    assert_one_line(result, "GB free on", f"wants {10**9} GB", "docker system prune")


def test_starting_dockerd_without_root_is_one_line_saying_to_use_root(project: str) -> None:
    result = run_up({**free_port_env(project), "DOCKER_HOST": "unix:///nonexistent/docker.sock"}, as_nobody=True)
    assert_one_line(result, "dockerd is not running and starting it needs root", "sudo make docker-up")


def test_a_docker_socket_that_refuses_the_user_is_one_line_saying_how_to_get_in(project: str) -> None:
    """A socket the user may not open: root's, mode 0600, for user 65534 when the tests run as root;
    else one of the user's own with mode 0 (its owner cannot connect either)."""
    folder = Path(tempfile.mkdtemp(prefix="noe-sock-"))
    folder.chmod(0o755)
    sock = socket.socket(socket.AF_UNIX)
    try:
        sock.bind(str(folder / "docker.sock"))
        (folder / "docker.sock").chmod(0o600 if os.getuid() == 0 else 0)
        result = run_up({**free_port_env(project), "DOCKER_HOST": f"unix://{folder}/docker.sock"}, as_nobody=True)
    finally:
        sock.close()
        (folder / "docker.sock").unlink()
        folder.rmdir()
    assert_one_line(result, "does not let you in", "docker group")


def test_an_unknown_command_prints_the_usage() -> None:
    result = subprocess.run(["bash", str(STACK), "sideways"], capture_output=True, text=True, timeout=30)
    assert result.returncode == 2 and result.stderr.startswith("usage: docker/stack.sh up|down|compose")
