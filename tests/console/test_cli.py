"""`noe console` and `noe demo` on the command line: bad input is one line and exit 2; the demo
starts a real server and page, prints the URL, and shuts both down cleanly on Ctrl-C."""

from __future__ import annotations

import http.client
import signal
import socket
import subprocess
import sys
import time
import urllib.error
import urllib.request
from pathlib import Path

import numpy as np
import pytest

import noe
from console.cli import SERVER_STOP_TIMEOUT_S
from terrains import ElevationMap, save_terrain

REPO = Path(__file__).resolve().parents[2]


def port_is_free(port: int) -> bool:
    with socket.socket() as s:
        return s.connect_ex(("127.0.0.1", port)) != 0


@pytest.mark.parametrize(
    "argv, message",
    [
        (["console", "--port", "0"], "--port must be in 1..65535, got 0"),
        (["console", "--port", "70000"], "--port must be in 1..65535, got 70000"),
        (["console", "--connect", "tcp/127.0.0.1:{free}", "--expert-time-s", "-1"],
         "expert time budget must be positive, got -1.0"),
        (["console", "--connect", "tcp/127.0.0.1:{free}"], "cannot open the zenoh session"),
        (["console", "--connect", "127.0.0.1"], "zenoh endpoint must look like tcp/127.0.0.1:7447"),
        (["demo", "--http-port", "0"], "--http-port must be in 1..65535, got 0"),
        (["console", "--token-file", "/nonexistent/token"], "token file /nonexistent/token: cannot read it"),
        (["demo", "--token-file", "/nonexistent/token"], "token file /nonexistent/token: cannot read it"),
        (["console", "--connect", "tcp/127.0.0.1:{free}", "--zenoh-config", "/nonexistent.json5"],
         "zenoh config /nonexistent.json5: No such file"),
    ],
)
def test_bad_input_is_one_line_and_exit_2(argv, message, capsys, free_port):
    argv = [a.format(free=free_port()) for a in argv]
    assert noe.main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("noe: error: ") and message in err[0]


TOKEN = "a-demo-token-of-some-length"


def status_of(url: str) -> int:
    try:
        with urllib.request.urlopen(url, timeout=10) as response:
            return response.status
    except urllib.error.HTTPError as refused:
        return refused.code


def ignore_sigint() -> None:
    """In the child before exec: SIGINT ignored, as a non-interactive shell starts a background job."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def test_demo_serves_the_page_behind_its_token_and_stops_cleanly_on_ctrl_c(tmp_path, free_port):
    """With ``--token-file`` the server and the page both ask for the token. Started as a background
    job would be (SIGINT ignored at start), Ctrl-C still stops it.

    Ctrl-C comes the moment the URL is out, and the demo must act on it at once: a main thread that
    waits without a timeout may never run the handler (it once sat out a 60 s wait that way).
    """
    x = np.arange(61) * 2.0
    X, Y = np.meshgrid(x, x)
    emap = ElevationMap((10 + 8 * np.sin(X / 20) * np.cos(Y / 25)).astype(np.float32), 2.0)
    terrain = save_terrain(emap, tmp_path / "demo.npz")
    (tmp_path / "token.txt").write_text(f"{TOKEN}\n")
    port, http_port = free_port(), free_port()
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    process = subprocess.Popen(
        [sys.executable, "-m", "noe", "demo", "--terrain", str(terrain), "--port", str(port),
         "--http-port", str(http_port), "--endpoint", endpoint, "--token-file", str(tmp_path / "token.txt")],
        cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, preexec_fn=ignore_sigint,
    )
    try:
        url = process.stdout.readline().strip()  # blocks until the demo prints its URL (or exits)
        assert url == f"http://127.0.0.1:{port}", process.stderr.read()[-2000:] if not url else url
        assert status_of(url) == 401 and status_of(f"http://127.0.0.1:{http_port}/healthz") == 401
        opened = http.client.HTTPConnection("127.0.0.1", port, timeout=10)
        opened.request("GET", f"/?token={TOKEN}")
        assert opened.getresponse().status == 303  # the page's cookie: the token was right
        opened.close()
        health = urllib.request.Request(f"http://127.0.0.1:{http_port}/healthz",
                                        headers={"Authorization": f"Bearer {TOKEN}"})
        with urllib.request.urlopen(health, timeout=10) as response:
            assert response.status == 200
        process.send_signal(signal.SIGINT)
        assert process.wait(SERVER_STOP_TIMEOUT_S + 30) == 0
        stderr = process.stderr.read()
        assert "noe demo: open " + url in stderr and "noe demo: stopped" in stderr
        assert "server and page ask for the token" in stderr and "a token on every request" in stderr
        assert "Traceback" not in stderr
        deadline = time.monotonic() + 10
        while not (port_is_free(port) and port_is_free(http_port)) and time.monotonic() < deadline:
            time.sleep(0.2)
        assert port_is_free(port) and port_is_free(http_port)
    finally:
        if process.poll() is None:
            process.send_signal(signal.SIGINT)
            try:
                process.wait(30)
            except subprocess.TimeoutExpired:
                process.kill()
                process.wait()


def test_demo_killed_outright_takes_its_server_with_it(tmp_path, free_port):
    """SIGKILL gives the demo no chance to clean up: the server must still not outlive it."""
    terrain = save_terrain(ElevationMap(np.full((41, 41), 5.0, dtype=np.float32), 2.0), tmp_path / "flat.npz")
    http_port = free_port()
    process = subprocess.Popen(
        [sys.executable, "-m", "noe", "demo", "--terrain", str(terrain), "--port", str(free_port()),
         "--http-port", str(http_port), "--endpoint", f"tcp/127.0.0.1:{free_port()}"],
        cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True,
    )
    try:
        assert process.stdout.readline().startswith("http://127.0.0.1:")
        assert not port_is_free(http_port)
    finally:
        process.kill()
        process.wait()
    deadline = time.monotonic() + 30
    while not port_is_free(http_port) and time.monotonic() < deadline:
        time.sleep(0.2)
    assert port_is_free(http_port), "the server outlived its killed demo"
