"""The console when its server fails: one that stops answering, one that dies, one with no planner.

Real `noe serve` subprocesses (the expert alone, on a small terrain, so they start in seconds), the
console's own viser page in this process, and the system Chromium. Start and goal are set through
the picker (the canvas clicks are tested in test_console_browser.py); Plan is clicked in the page.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from waiting import healthy, wait_for

import noe
from console.app import NoeConsole
from terrains import ElevationMap, save_terrain

pytestmark = pytest.mark.browser

REPO = Path(__file__).resolve().parents[2]
EXPERT_TIME_S = 1.0




def start_server(root: Path, free_port, env: dict[str, str] | None = None) -> tuple[subprocess.Popen, str]:
    """`noe serve` on a 60 m terrain with no policy checkpoint; returns it and its zenoh endpoint."""
    y, x = np.mgrid[0:31, 0:31] * 2.0
    terrain = save_terrain(ElevationMap((5 + 0.05 * x + 0.03 * y).astype(np.float32), 2.0), root / "t.npz")
    endpoint, http_port = f"tcp/127.0.0.1:{free_port()}", free_port()
    process = subprocess.Popen(
        [sys.executable, "-m", "noe", "serve", "--terrain", str(terrain), "--listen", endpoint, "--http-port",
         str(http_port), "--bc", str(root / "none.pt"), "--ours", str(root / "none.pt")],
        cwd=REPO, stdout=subprocess.DEVNULL, stderr=(root / "serve.log").open("w"), env=env)
    wait_for(lambda: healthy(http_port) or process.poll() is not None, 240.0, "noe serve to be healthy")
    assert process.poll() is None, (root / "serve.log").read_text()[-2000:]
    return process, endpoint


def spawned_children(pid: int) -> list[int]:
    """The multiprocessing workers ``pid`` started (a server's expert workers)."""
    out = []
    for entry in Path("/proc").iterdir():
        try:
            ppid = int((entry / "stat").read_text().rsplit(")", 1)[1].split()[1])
            spawned = b"spawn_main" in (entry / "cmdline").read_bytes()
        except (OSError, IndexError, ValueError):
            continue
        if ppid == pid and spawned:
            out.append(int(entry.name))
    return out


def stop(process: subprocess.Popen) -> None:
    if process.poll() is None:
        process.kill()
        process.wait()


def body(page) -> str:
    return page.locator("body").inner_text()


def plan_in_the_page(page, console: NoeConsole) -> None:
    console.picker.picks.pick(np.array([10.0, 10.0, 6.0]))
    console.picker.picks.pick(np.array([50.0, 40.0, 8.0]))
    console.planning.status.content = "(the test clicks Plan)"
    page.get_by_role("button", name="Plan", exact=True).click(force=True)
    wait_for(lambda: console.planning.status.content != "(the test clicks Plan)", 20.0, "the Plan click")


GONE = ("no planning server answered", "no reply within")
"""What the client says when nobody answers, or nobody answers in time."""


def failed(page, console: NoeConsole, what: str, reasons: tuple[str, ...] = GONE) -> None:
    """The expert's row gave up: the status line says why, in the page too, and nothing is pending."""
    status = console.planning.status
    wait_for(lambda: status.content.startswith("**Expert (RRT*)**: "), 60.0, f"{what}'s error")
    assert any(why in status.content for why in reasons), status.content
    wait_for(lambda: "planning…" not in (text := body(page)) and any(why in text for why in reasons), 20.0,
             f"{what}'s error in the page")
    assert not console.planning.pending and "Traceback" not in body(page)


def test_a_server_that_stops_answering_then_dies_is_an_error_in_the_page(tmp_path, free_port, browser) -> None:
    """The server stopped (SIGSTOP: connected, silent), then killed, then the console's own zenoh
    session closed (zenoh's error, not noe's): each time the page says why and stops saying planning…."""
    process, endpoint = start_server(tmp_path, free_port)
    console = NoeConsole.connect(endpoint, port=free_port(), expert_time_s=EXPERT_TIME_S)
    page = browser.new_page(viewport={"width": 1280, "height": 800})
    try:
        page.goto(console.url)
        wait_for(lambda: page.get_by_text("Reset start and goal").count() > 0, 60.0, "the GUI panel")
        time.sleep(2.0)
        warning = page.locator(".mantine-Notification-root", has_text="Software WebGL rendering detected")
        if warning.count():  # viser's note about software WebGL would lie over the Plan button
            warning.locator("button").first.click(force=True)
        process.send_signal(signal.SIGSTOP)
        plan_in_the_page(page, console)
        failed(page, console, "the silent server")
        workers = spawned_children(process.pid)
        process.send_signal(signal.SIGKILL)
        process.wait()
        wait_for(lambda: not [w for w in workers if Path(f"/proc/{w}").exists()], 30.0,
                 "the killed server's expert worker to exit")
        plan_in_the_page(page, console)
        failed(page, console, "the dead server")
        console.client._session.close()  # the console's own link gone: zenoh raises its own error, not noe's
        plan_in_the_page(page, console)
        failed(page, console, "the closed session", ("ZError",))
    finally:
        page.close()
        console.close()
        if process.poll() is None:
            process.send_signal(signal.SIGCONT)
        stop(process)


def test_a_server_with_no_planner_is_refused_in_one_line(tmp_path, free_port, capsys) -> None:
    """No checkpoint and no OMPL (hidden from this server): `noe console` says so and why, exit 2."""
    hidden = tmp_path / "hide"
    (hidden / "ompl").mkdir(parents=True)
    (hidden / "ompl" / "__init__.py").write_text('raise ImportError("ompl is hidden from this server")\n')
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(hidden), os.environ.get("PYTHONPATH", "")])}
    process, endpoint = start_server(tmp_path, free_port, env)
    try:
        assert noe.main(["console", "--connect", endpoint, "--port", str(free_port())]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and err[0].startswith("noe: error: ") and "has no planner loaded" in err[0], err
        assert "ompl is hidden from this server" in err[0] and "no checkpoint" in err[0]
    finally:
        stop(process)
