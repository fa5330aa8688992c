"""The serving side needs no torch: terrains, the expert, paths, verification, collection, server, console.

Each check runs in a fresh interpreter with real imports (this test process has torch loaded
already). Two kinds: ``torch`` must not be among the loaded modules (or mapped libraries)
afterwards, and, for work that runs (an expert worker planning, a collection worker writing a
trajectory, ``noe serve`` answering policy plans from the shipped ONNX files), ``import torch``
fails as on an install without it (the ``torchless_env`` fixture), and the work must still succeed.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import textwrap
import threading
import time
import urllib.request
from pathlib import Path

import pytest

from terrains import ElevationMap, save_terrain

REPO = Path(__file__).resolve().parents[1]
LINUX = sys.platform.startswith("linux")


def run_python(code: str, env: dict[str, str] | None = None, timeout: float = 300) -> str:
    """Run ``code`` in a fresh interpreter from this checkout; its stdout."""
    env = env or {**os.environ, "PYTHONPATH": str(REPO), "MUJOCO_GL": "egl"}
    result = subprocess.run([sys.executable, "-c", textwrap.dedent(code)], capture_output=True, text=True,
                            timeout=timeout, env=env, cwd=REPO)
    assert result.returncode == 0, result.stderr[-3000:]
    return result.stdout


def torch_mapped(pids: list[int]) -> list[int]:
    """Which of the processes have a file of torch mapped into memory (Linux)."""
    return [pid for pid in pids if any(mark in Path(f"/proc/{pid}/maps").read_text() for mark in ("libtorch", "/torch/"))]


def children(pid: int) -> list[int]:
    """Child processes of ``pid`` (Linux)."""
    return [int(c) for task in Path(f"/proc/{pid}/task").iterdir() for c in (task / "children").read_text().split()]


@pytest.mark.parametrize("module", ["server.service", "server.cli", "models.cluster", "console.app",
                                    "models.expert", "models.data.collect", "models.data.storage",
                                    "models.policy.inference", "models.policy.onnx_cache", "models.policy.onnx_runtime",
                                    "models.evaluation.runs", "models.flight", "terrains"])
def test_importing_the_serving_side_does_not_import_torch(module: str):
    out = run_python(f"import sys, {module}; print(sorted(m for m in sys.modules if m.split('.')[0] == 'torch'))")
    assert out.strip() == "[]", f"importing {module} imports torch"


def test_noe_help_does_not_import_torch():
    out = run_python("""
        import sys, noe
        for argv in (["--help"], ["serve", "--help"], ["demo", "--help"]):
            try:
                noe.main(argv)
            except SystemExit as exc:
                assert exc.code == 0, (argv, exc.code)
        print("torch" in sys.modules)
    """)
    assert "usage: noe" in out and out.split()[-1] == "False"


EXPERT_PLAN = """
    import multiprocessing, sys
    import numpy as np
    from server.messages import PlanRequest
    from server.service import PlanningService
    from terrains import ElevationMap
    emap = ElevationMap(np.full((101, 101), 10.0, np.float32), 1.0)
    with PlanningService(emap, policies={}) as service:
        reply = service.plan(PlanRequest.from_json(
            b'{"planner": "expert", "start": {"x": 20, "y": 20}, "goal": {"x": 80, "y": 70}, "timeout_s": 0.5}'))
        workers = [p.pid for p in multiprocessing.active_children()]
        maps = [open(f"/proc/{pid}/maps").read() for pid in workers] if sys.platform.startswith("linux") else []
        print(reply.feasible, len(reply.waypoints) > 2, len(workers), "torch" in sys.modules,
              any("libtorch" in m or "/torch/" in m for m in maps))
"""
"""The planning service's spawned expert worker plans a path; reports whether torch got in anywhere
(the worker and its spare: 2 processes)."""


def test_an_expert_worker_plans_without_torch(torchless_env: dict[str, str]):
    assert run_python(EXPERT_PLAN, torchless_env).split() == ["True", "True", "2", "False", "False"]


@pytest.mark.skipif(not LINUX, reason="reads /proc/<pid>/maps")
def test_an_expert_worker_loads_no_torch_where_torch_is_installed():
    assert run_python(EXPERT_PLAN).split() == ["True", "True", "2", "False", "False"]


def test_a_collection_worker_writes_a_trajectory_without_torch(tmp_path: Path, torchless_env: dict[str, str]):
    """``collect``'s workers (expert, renderer, HDF5 writer) on a local Dask cluster fill a dataset,
    and the torch-free reader reads it back, while torch cannot be imported."""
    out = run_python(f"""
        import sys
        from dataclasses import replace
        import numpy as np
        from models.config import preset
        from models.data.collect import collect
        from models.data.storage import DatasetReader
        from terrains.camera import CameraConfig
        from terrains import ElevationMap
        x = np.arange(121.0)
        emap = ElevationMap((0.02 * x[None, :] + 3 * np.sin(x[:, None] / 15)).astype(np.float32), 1.0)
        lite = preset("lite")
        config = replace(lite, camera=CameraConfig(width=16, height=12),
                         data=replace(lite.data, expert_time_s=0.3, edge_margin_m=0.0))
        summary = collect(emap, config, {str(tmp_path / "data")!r}, trajectories=1, workers=2)
        reader = DatasetReader({str(tmp_path / "data")!r})
        print(summary.feasible, len(reader), reader.sample(0)["rgb_forward"].shape, "torch" in sys.modules)
    """, torchless_env)
    assert out.split()[0] == "1" and int(out.split()[1]) > 0
    assert out.strip().endswith("(3, 12, 16) False")


def serve_and_plan(command: list[str], env: dict[str, str], http_port: int) -> tuple[dict[str, dict], list[str], list[int]]:
    """Start ``noe serve`` (``command``), plan with every planner over HTTP, stop it with SIGINT.

    Returns the replies by planner, the server's stderr lines, and the processes (server and its
    children) that had torch mapped while serving.
    """
    process = subprocess.Popen(command, stderr=subprocess.PIPE, stdout=subprocess.DEVNULL, text=True, env=env)
    lines: list[str] = []
    threading.Thread(target=lambda: lines.extend(iter(process.stderr.readline, "")), daemon=True).start()
    try:
        deadline = time.monotonic() + 240
        while not any("ready" in line for line in lines):
            assert process.poll() is None and time.monotonic() < deadline, "".join(lines)
            time.sleep(0.2)
        replies = {}
        for planner in ("ours", "bc", "expert"):
            body = json.dumps({"planner": planner, "start": {"x": 20, "y": 20}, "goal": {"x": 90, "y": 85},
                               "timeout_s": 1.0}).encode()
            request = urllib.request.Request(f"http://127.0.0.1:{http_port}/plan", data=body, method="POST")
            with urllib.request.urlopen(request, timeout=60) as response:
                replies[planner] = json.loads(response.read())
        with_torch = torch_mapped([process.pid, *children(process.pid)]) if LINUX else []
        process.send_signal(signal.SIGINT)
        assert process.wait(timeout=60) == 0, "".join(lines)
        return replies, lines, with_torch
    finally:
        if process.poll() is None:
            process.kill()
            process.wait()


def test_noe_serve_answers_the_shipped_policies_without_torch(tmp_path: Path, small_terrain: ElevationMap,
                                                                torchless_env: dict[str, str], free_port):
    """The shipped checkpoints (the default) are served from the shipped ``.onnx`` files: no torch."""
    terrain = save_terrain(small_terrain, tmp_path / "hills.npy")
    http_port = free_port()
    command = [sys.executable, "-m", "noe", "serve", "--terrain", str(terrain), "--http-port", str(http_port),
               "--listen", f"tcp/127.0.0.1:{free_port()}", "--policy-workers", "1"]
    replies, lines, with_torch = serve_and_plan(command, torchless_env, http_port)
    text = "".join(lines)
    assert "planners: expert, bc, ours" in text and "ours.onnx on onnx" in text and "bc.onnx on onnx" in text
    for planner, reply in replies.items():
        assert reply["planner"] == planner and reply["feasible"] and len(reply["waypoints"]) > 2, reply
    assert replies["ours"]["inference_ms"] > 0 and not with_torch


@pytest.mark.slow
@pytest.mark.skipif(not LINUX, reason="a POSIX virtual environment")
def test_a_fresh_serve_install_has_no_torch_and_answers_plans(tmp_path: Path, small_terrain: ElevationMap,
                                                             free_port):
    """``pip install 'noe[serve]'`` into a new virtual environment (from PyPI or pip's cache, minutes):
    torch is not installed, and ``noe serve`` answers plans with the shipped policies."""
    source = tmp_path / "src"
    source.mkdir()
    for name in ("pyproject.toml", "README.md", "noe.py"):
        shutil.copy(REPO / name, source / name)
    for package in ("terrains", "models", "server", "console"):
        shutil.copytree(REPO / package, source / package, ignore=shutil.ignore_patterns("__pycache__", "*.tmp"))
    venv = tmp_path / "venv"
    subprocess.run([sys.executable, "-m", "venv", str(venv)], check=True, timeout=120)
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"} | {"MUJOCO_GL": "egl"}
    install = subprocess.run([str(venv / "bin" / "pip"), "install", "-q", f"{source}[serve]"], capture_output=True,
                             text=True, timeout=1500, env=env)
    assert install.returncode == 0, install.stderr[-3000:]
    probe = subprocess.run([str(venv / "bin" / "python"), "-c", "import importlib.util as u; "
                            "print(u.find_spec('torch'), u.find_spec('onnxruntime') is not None)"],
                           capture_output=True, text=True, env=env, cwd=tmp_path, timeout=60)
    assert probe.stdout.split() == ["None", "True"], probe.stdout + probe.stderr
    terrain = save_terrain(small_terrain, tmp_path / "hills.npy")
    http_port = free_port()
    command = [str(venv / "bin" / "noe"), "serve", "--terrain", str(terrain), "--http-port", str(http_port),
               "--listen", f"tcp/127.0.0.1:{free_port()}", "--policy-workers", "1"]
    replies, _, with_torch = serve_and_plan(command, env, http_port)
    assert all(reply["feasible"] for reply in replies.values()) and not with_torch
