"""``noe serve`` as a real subprocess: start, answer over zenoh and HTTP, stop cleanly on SIGTERM or SIGINT."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
import urllib.error
import urllib.request
from pathlib import Path

import pytest

from server.client import NoeClient
from server.messages import GoalPoint, Health, PlanRequest, StartPose
from terrains import ElevationMap, save_terrain

REPO = Path(__file__).resolve().parents[2]
NOE = [sys.executable, "-m", "noe"] if not (Path(sys.executable).parent / "noe").exists() else \
    [str(Path(sys.executable).parent / "noe")]


def _wait_for(lines: list[str], text: str, process: subprocess.Popen, timeout_s: float) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if any(text in line for line in lines):
            return
        if process.poll() is not None:
            break
        time.sleep(0.1)
    raise AssertionError(f"no {text!r} from noe serve; stderr:\n{''.join(lines)}")


def ignore_sigint() -> None:
    """In the child before exec: SIGINT ignored, as a non-interactive shell starts a background job."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)


@pytest.mark.parametrize("stop_signal", [signal.SIGTERM, signal.SIGINT], ids=["SIGTERM", "SIGINT-ignored-at-start"])
def test_noe_serve_subprocess(tmp_path: Path, small_terrain: ElevationMap, checkpoints: dict[str, Path],
                              free_port, stop_signal: signal.Signals) -> None:
    """SIGINT is sent to a server started with SIGINT ignored, as a background job is: it must still stop."""
    terrain = save_terrain(small_terrain, tmp_path / "hills.npy")
    zenoh_port, http_port = free_port(), free_port()
    config = tmp_path / "noe.toml"
    config.write_text(f'[zenoh]\nprefix = "noecli"\nlisten = ["tcp/127.0.0.1:{zenoh_port}"]\n'
                      f"[http]\nport = {http_port}\n")
    env = {**os.environ, "MUJOCO_GL": "egl"}
    process = subprocess.Popen(
        [*NOE, "serve", "--terrain", str(terrain), "--config", str(config), "--bc", str(checkpoints["bc"]),
         "--ours", str(checkpoints["ours"]), "--policy-workers", "1", "--render-threads", "auto"],
        stderr=subprocess.PIPE, stdout=subprocess.DEVNULL, text=True, env=env,
        preexec_fn=ignore_sigint if stop_signal == signal.SIGINT else None)
    lines: list[str] = []
    reader = threading.Thread(target=lambda: lines.extend(iter(process.stderr.readline, "")), daemon=True)
    reader.start()
    try:
        _wait_for(lines, "ready", process, 120)
        assert any(f"tcp/127.0.0.1:{zenoh_port}" in line for line in lines)
        with NoeClient(f"tcp/127.0.0.1:{zenoh_port}", prefix="noecli") as client:
            assert client.health().planners == ["expert", "bc", "ours"]
            reply = client.plan(PlanRequest("ours", StartPose(20, 20), GoalPoint(90, 90)))
            assert reply.feasible and reply.reached_goal and reply.guard == "map", reply.reason
        with urllib.request.urlopen(f"http://127.0.0.1:{http_port}/healthz", timeout=10) as response:
            assert Health.from_json(response.read()).prefix == "noecli"
        process.send_signal(stop_signal)
        assert process.wait(timeout=30) == 0
        _wait_for(lines, "shutting down", process, 5)
    finally:
        if process.poll() is None:
            process.kill()
            process.wait()


def children(pid: int) -> set[int]:
    """The spawned worker processes of ``pid`` (its expert workers)."""
    out = set()
    for entry in Path("/proc").iterdir():
        try:
            fields = (entry / "stat").read_text().rsplit(")", 1)[1].split()
            spawned = b"spawn_main" in (entry / "cmdline").read_bytes()
        except (OSError, IndexError):
            continue
        if entry.name.isdigit() and int(fields[1]) == pid and fields[0] != "Z" and spawned:
            out.add(int(entry.name))
    return out


def post_plan(url: str, request: PlanRequest) -> tuple[int, dict]:
    try:
        with urllib.request.urlopen(urllib.request.Request(f"{url}/plan", data=request.to_json()),
                                    timeout=120) as response:
            return response.status, json.loads(response.read())
    except urllib.error.HTTPError as exc:
        return exc.code, json.loads(exc.read())


def test_shipped_checkpoints_are_served_and_a_ctrl_c_answers_the_plan_in_flight(free_port) -> None:
    """``noe serve`` as a user starts it (embedded terrain, shipped checkpoints; SIGINT ignored at
    start, as in a background job): every planner answers a pair of the shipped results with the
    shipped table's figures, the fixed-wing's shipped pair answers for the fixed-wing, and Ctrl-C
    with an expert plan in flight answers it with a 503 at once and leaves no expert worker behind."""
    results = json.loads((REPO / "docs" / "results" / "results.json").read_text())
    # the first pair whose policy plans the server's independent check passes (the table counts a
    # plan that climbs too steeply as collision-free; the server's `feasible` does not)
    index = next(i for i in range(len(results["pair_list"])) if all(
        results["per_pair"][name][i]["feasible"] and results["per_pair"][name][i]["dynamic_infeasible_share"] == 0
        for name in ("bc", "ours")))
    pair = results["pair_list"][index]
    zenoh_port, http_port = free_port(), free_port()
    process = subprocess.Popen(  # the evaluation rendered at the training detail: so does this server
        [*NOE, "serve", "--listen", f"tcp/127.0.0.1:{zenoh_port}", "--http-port", str(http_port),
         "--render", "training"], stderr=subprocess.PIPE, stdout=subprocess.DEVNULL, text=True,
        env={**os.environ, "MUJOCO_GL": "egl"}, preexec_fn=ignore_sigint)
    lines: list[str] = []
    threading.Thread(target=lambda: lines.extend(iter(process.stderr.readline, "")), daemon=True).start()
    try:
        _wait_for(lines, "ready", process, 300)
        with NoeClient(f"tcp/127.0.0.1:{zenoh_port}") as client:
            health = client.health()
            assert health.planners == ["expert", "bc", "ours"] and health.missing == {}
            assert health.preset == "lite" and health.terrain_id == results["terrain_id"]
            for name in health.planners:
                policy = name != "expert"  # the table's plan: the paper's single plan, unguarded
                reply = client.plan(PlanRequest(name, StartPose(*pair["start"][:2]), GoalPoint(*pair["goal"][:2]),
                                                timeout_s=None if policy else 2.0, mode="single" if policy else None,
                                                guard="none" if policy else "map"))
                assert reply.planner == name and reply.feasible, reply.reason
                assert reply.waypoints[0] == pytest.approx(pair["start"], abs=1e-3)
                if name != "expert":  # the policies are deterministic: the table's own plan
                    assert reply.length_m == pytest.approx(results["per_pair"][name][index]["length_m"], abs=0.01)
            own = client.plan(PlanRequest("ours", StartPose(200.0, 200.0), GoalPoint(600.0, 600.0), mode="single",
                                          guard="none", vehicle="fixed-wing"))  # models/checkpoints/fixed-wing/'s
            assert own.vehicle == "fixed-wing" and own.policy_scale == pytest.approx(66.67 / 3), own.reason
        workers = children(process.pid)
        url = f"http://127.0.0.1:{http_port}"
        request = PlanRequest("expert", StartPose(*pair["start"][:2]), GoalPoint(*pair["goal"][:2]), timeout_s=60.0)
        out: dict = {}
        asking = threading.Thread(target=lambda: out.update(reply=post_plan(url, request)), daemon=True)
        asking.start()
        time.sleep(1.5)
        t0 = time.monotonic()
        process.send_signal(signal.SIGINT)
        assert process.wait(timeout=45) == 0
        asking.join(10)
        status, body = out["reply"]
        assert (status, body["error"], len(body["request_id"])) == (503, "the planning server is shutting down", 12)
        assert time.monotonic() - t0 < 45
        assert workers and not [w for w in workers if Path(f"/proc/{w}").exists()], "an expert worker outlived the server"
    finally:
        if process.poll() is None:
            process.kill()
            process.wait()


def test_bad_serve_arguments_are_one_line_errors() -> None:
    result = subprocess.run([*NOE, "serve", "--http-port", "99999"], capture_output=True, text=True, timeout=60)
    assert result.returncode == 2
    assert result.stderr.startswith("noe: error:") and "http port must be in 0..65535" in result.stderr
    assert len(result.stderr.strip().splitlines()) == 1
    result = subprocess.run([*NOE, "serve", "--render-threads", "many"], capture_output=True, text=True, timeout=60)
    assert result.returncode == 2
    assert result.stderr.strip().splitlines()[-1] == ("noe serve: error: argument --render-threads: expected a "
                                                      "non-negative integer or 'auto', got 'many'")
    for flags, message in ((["--token-file", "/nonexistent/token"], "token file /nonexistent/token: cannot read it"),
                           (["--allow-origin", "evil.example"], "allowed origin must look like")):
        result = subprocess.run([*NOE, "serve", *flags], capture_output=True, text=True, timeout=60)
        assert result.returncode == 2 and len(result.stderr.strip().splitlines()) == 1
        assert result.stderr.startswith("noe: error: ") and message in result.stderr


def test_a_policies_folder_is_in_the_help_and_a_missing_one_a_one_line_error(tmp_path: Path) -> None:
    result = subprocess.run([*NOE, "serve", "--help"], capture_output=True, text=True, timeout=60)
    assert result.returncode == 0 and "--policies DIR" in result.stdout and "noe serve --terrain jacksboro.tif " \
        "--policies runs/fw" in result.stdout
    result = subprocess.run([*NOE, "serve", "--policies", str(tmp_path / "fw")], capture_output=True, text=True,
                            timeout=120, env={**os.environ, "MUJOCO_GL": "egl"})
    assert result.returncode == 2 and "Traceback" not in result.stderr, result.stderr
    assert result.stderr.strip().splitlines()[-1] == f"noe: error: policies folder {tmp_path / 'fw'}: no such folder"


def test_a_burst_of_stop_signals_still_stops_the_serving_loop() -> None:
    """The serving loop's stop handler runs between two bytecodes of the main thread, even inside an
    earlier handler: one that takes a lock (``threading.Event.set``) deadlocks when a second signal
    lands while the first holds it (found: a ``noe serve`` that outlived its killed demo, stuck in
    nested ``Event.set`` frames). A burst of SIGTERMs must end the loop every time."""
    script = ("import signal; from server.cli import stop_on_signals; stop = stop_on_signals(); "
              "print('ready', flush=True); stop.wait(); signal.signal(signal.SIGTERM, signal.SIG_IGN); "
              "print('stopped', flush=True)")  # ignored after: at exit Python restores the default, which the
    # rest of the burst would meet (exit -15, found in CI)
    for _ in range(10):  # the Event handler hung in 3 of 10 such bursts
        process = subprocess.Popen([sys.executable, "-c", script], cwd=REPO, stdout=subprocess.PIPE, text=True)
        try:
            assert process.stdout.readline().strip() == "ready"
            for _ in range(3000):
                process.send_signal(signal.SIGTERM)
            assert process.wait(20) == 0 and process.stdout.read().strip() == "stopped"
        finally:
            if process.poll() is None:
                process.kill()
                process.wait()


def test_with_a_token_file_noe_serve_asks_for_it_and_slow_flights_stop_within_the_shutdown_budget(
        tmp_path: Path, small_terrain: ElevationMap, checkpoints: dict[str, Path], free_port) -> None:
    """A token on both transports, and two flights that sleep 10 s between poses when SIGTERM comes:
    the server stops within SHUTDOWN_S, quietly (Docker kills it 10 s after SIGTERM)."""
    from server.cli import SHUTDOWN_S
    from server.client import ServerError
    from server.messages import FlightRequest

    terrain = save_terrain(small_terrain, tmp_path / "hills.npy")
    token = "serve-cli-token-of-some-length"
    (tmp_path / "token").write_text(token + "\n")
    zenoh_port, http_port = free_port(), free_port()
    process = subprocess.Popen(
        [*NOE, "serve", "--terrain", str(terrain), "--listen", f"tcp/127.0.0.1:{zenoh_port}", "--http-port",
         str(http_port), "--bc", str(checkpoints["bc"]), "--ours", str(checkpoints["ours"]), "--policy-workers", "1",
         "--render-workers", "1", "--token-file", str(tmp_path / "token")],
        stderr=subprocess.PIPE, stdout=subprocess.DEVNULL, text=True, env={**os.environ, "MUJOCO_GL": "egl"})
    lines: list[str] = []
    reader = threading.Thread(target=lambda: lines.extend(iter(process.stderr.readline, "")), daemon=True)
    reader.start()
    try:
        _wait_for(lines, "ready", process, 120)
        assert any("access: a token on every request" in line for line in lines)
        with pytest.raises(urllib.error.HTTPError, match="401"):
            urllib.request.urlopen(f"http://127.0.0.1:{http_port}/healthz", timeout=10)
        request = urllib.request.Request(f"http://127.0.0.1:{http_port}/healthz",
                                         headers={"Authorization": f"Bearer {token}"})
        with urllib.request.urlopen(request, timeout=10) as response:
            assert response.status == 200
        with NoeClient(f"tcp/127.0.0.1:{zenoh_port}") as client, pytest.raises(ServerError, match="needs a token"):
            client.health()
        with NoeClient(f"tcp/127.0.0.1:{zenoh_port}", token=token) as client:
            for planner in ("ours", "bc"):
                client.fly(FlightRequest(planner, StartPose(20, 20), GoalPoint(90, 90), rate_hz=1.0, time_scale=0.1))
            time.sleep(3.0)  # planned, and asleep between poses
        t0 = time.monotonic()
        process.send_signal(signal.SIGTERM)
        assert process.wait(timeout=60) == 0
        took = time.monotonic() - t0
        reader.join(10)
        assert took < SHUTDOWN_S + 2.0, f"shutdown took {took:.1f} s"
        assert not any("Traceback" in line for line in lines), "".join(lines)
    finally:
        if process.poll() is None:
            process.kill()
            process.wait()
