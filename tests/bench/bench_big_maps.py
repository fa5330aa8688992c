"""Kilometre-scale maps in the camera renderer and the console, against the default terrain in the same run.

    .venv/bin/python tests/bench/bench_big_maps.py                    # renderer + console (about 10 min)
    .venv/bin/python tests/bench/bench_big_maps.py --poses 10 --no-console
    .venv/bin/python tests/bench/bench_big_maps.py --json runs/big_maps.json

The maps, generated once into ``--cache`` (never committed):

- *default*: the embedded 820 m terrain at 1 m (821 x 821 nodes): today's figures, the baseline;
- *30 km at 30 m* (1001 x 1001): the fixed-wing stand-in for the true-size Jacksboro DEM
  (``bench_fixed_wing.STAND_IN``);
- *10 km at 5 m* (2001 x 2001): seed 8, 600 m of relief, hills up to 3 km long.

Renderer, per map and per camera (the ``lite`` policies' 64 x 64 and the ``paper`` 224 x 224, both
90 degrees): the scene's compile (``build_scene``: tiles, texture, ``MjSpec.compile``), the whole
renderer's build (scene and GL upload) in a fresh process and that process's peak memory, and the median
three-image sample (forward RGB + depth, tilted RGB) over ``--poses`` poses, timed in turns with the
default map's so that the machine's load falls on all alike; the triangles of a pass. Poses: the
default map's 10 m above the ground (the paper's band), the big maps' 85 m (the fixed-wing band's
middle) at least 1 km inside the edges; random yaw, level.

Console, per map (default, 10 km at 5 m): ``noe serve`` on the map (real untrained ``lite``
policies, as the browser tests; ``--render-workers 0``, so its renderers wait for a first policy
request and its start-up measures no scene), then the console's start (``NoeConsole.connect``: terrain over
zenoh, the browser mesh, the panels) and the page's load in Chromium (from ``goto`` until the scene
shows the terrain mesh), and the mesh's triangles.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np  # noqa: E402

REPO = Path(__file__).resolve().parents[2]
sys.path[:0] = [str(REPO), str(REPO / "tests")]
from waiting import healthy, wait_for  # noqa: E402

from server.session import free_loopback_port  # noqa: E402

BIG_MAPS = {
    "30 km at 30 m": {"seed": 7, "size_m": 30000.0, "relief_m": 840.0, "resolution_m": 30.0, "feature_m": 6000.0},
    "10 km at 5 m": {"seed": 8, "size_m": 10000.0, "relief_m": 600.0, "resolution_m": 5.0, "feature_m": 3000.0},
}
"""The generated big maps (``terrains.generate_terrain`` arguments)."""
CAMERAS = {"lite 64x64": 64, "paper 224x224": 224}
DEFAULT_AGL_M, BIG_AGL_M, BIG_EDGE_M = 10.0, 85.0, 1000.0
CONSOLE_MAP = "10 km at 5 m"
PAGE_TIMEOUT_S = 120.0
CHROMIUM_ARGS = ["--no-sandbox", "--disable-gpu", "--disable-background-networking",
                 "--disable-component-update", "--disable-sync", "--no-first-run"]


def load_maps(cache: Path) -> dict:
    """The default terrain and the big maps, generated into ``cache`` the first time."""
    from terrains import default_terrain, generate_terrain, load_terrain, save_terrain

    cache.mkdir(parents=True, exist_ok=True)
    maps = {"default": default_terrain()}
    for name, kwargs in BIG_MAPS.items():
        path = cache / f"seed{kwargs['seed']}_{kwargs['size_m']:.0f}m_{kwargs['resolution_m']:g}m.npz"
        if not path.exists():
            print(f"generating {name} into {path} ...", file=sys.stderr, flush=True)
            save_terrain(generate_terrain(**kwargs), path)
        maps[name] = load_terrain(path)
    return maps


def build_in_fresh_process(elevations: np.ndarray, resolution_m: float, side: int) -> tuple[float, float]:
    """(seconds, peak resident MB) of building a renderer in a new process, as a render worker does."""
    import multiprocessing

    with multiprocessing.get_context("spawn").Pool(1) as pool:  # spawn: no inherited GL state
        return pool.apply(_build_and_measure, (elevations, resolution_m, side))


def _build_and_measure(elevations: np.ndarray, resolution_m: float, side: int) -> tuple[float, float]:
    from terrains import ElevationMap
    from terrains.camera import CameraConfig
    from terrains.rendering import TerrainRenderer

    t0 = time.perf_counter()
    TerrainRenderer(ElevationMap(elevations, resolution_m), CameraConfig(width=side, height=side)).close()
    seconds = time.perf_counter() - t0
    peak = next(line for line in Path("/proc/self/status").read_text().splitlines() if line.startswith("VmHWM:"))
    return seconds, int(peak.split()[1]) / 1024  # VmHWM, not ru_maxrss: that keeps the forking parent's


def poses(emap, n: int, agl_m: float, edge_m: float, seed: int = 0) -> list[tuple[np.ndarray, np.ndarray]]:  # noqa: ANN001
    """``n`` level poses ``agl_m`` above the ground, at least ``edge_m`` inside the map, random yaw."""
    from terrains.camera import quaternion_from_euler

    rng = np.random.default_rng(seed)
    sx, sy = emap.size_m
    out = []
    for _ in range(n):
        x, y = rng.uniform(edge_m, sx - edge_m), rng.uniform(edge_m, sy - edge_m)
        out.append((np.array([x, y, float(emap.elevation(x, y)) + agl_m]),
                    quaternion_from_euler(0.0, 0.0, rng.uniform(-np.pi, np.pi))))
    return out


def shown_triangles(renderer) -> int:  # noqa: ANN001
    """Triangles of the heightfields the last pass drew."""
    model = renderer.model
    hfields = model.geom_dataid[model.geom_group == 0]
    return int((2 * (model.hfield_nrow[hfields] - 1) * (model.hfield_ncol[hfields] - 1)).sum())


def bench_renderer(maps: dict, n_poses: int) -> list[dict]:
    """Per camera: build each map's renderer, then time their samples in turns, pose by pose."""
    from terrains.camera import CameraConfig
    from terrains.render_scene import build_scene, tile_cells
    from terrains.rendering import TerrainRenderer

    rows = []
    for cam_name, side in CAMERAS.items():
        camera = CameraConfig(width=side, height=side)
        renderers, items = {}, {}
        for name, emap in maps.items():
            t0 = time.perf_counter()
            build_scene(emap, camera)
            compile_s = time.perf_counter() - t0
            build_s, peak_mb = build_in_fresh_process(emap.elevations, emap.resolution_m, side)
            renderers[name] = TerrainRenderer(emap, camera)
            row = {"camera": cam_name, "map": name, "nodes": list(emap.shape), "tile_cells": tile_cells(emap.shape),
                   "geoms": int(renderers[name].model.ngeom), "compile_s": compile_s, "build_s": build_s,
                   "memory_mb": peak_mb}
            rows.append(row)
            big = name != "default"
            items[name] = poses(emap, n_poses + 1, BIG_AGL_M if big else DEFAULT_AGL_M, BIG_EDGE_M if big else 30.0)
            print(f"  {cam_name} {name}: compile {compile_s:.1f} s, build {build_s:.1f} s, "
                  f"peak {row['memory_mb']:.0f} MB", file=sys.stderr, flush=True)
        times = {name: [] for name in maps}
        triangles = {name: [] for name in maps}
        for k in range(n_poses + 1):
            for name, renderer in renderers.items():
                t0 = time.perf_counter()
                renderer.render(*items[name][k])
                if k:  # the first is a warm-up
                    times[name].append(time.perf_counter() - t0)
                    triangles[name].append(shown_triangles(renderer))
        base = statistics.median(times["default"])
        for row in rows[-len(maps):]:
            frame = statistics.median(times[row["map"]])
            row.update(frame_ms=frame * 1e3, frame_ratio=frame / base,
                       triangles_per_pass=int(statistics.median(triangles[row["map"]])))
        for renderer in renderers.values():
            renderer.close()
    return rows


DISTINCT_COLOURS_JS = """() => {
  const canvas = [...document.querySelectorAll("canvas")].find((c) => c.width > 0 && c.height > 0);
  if (!canvas) return 0;
  const small = document.createElement("canvas");
  small.width = 64; small.height = 40;
  const g = small.getContext("2d");
  g.drawImage(canvas, 0, 0, 64, 40);
  const d = g.getImageData(0, 0, 64, 40).data, seen = new Set();
  for (let i = 0; i < d.length; i += 4) seen.add(((d[i] >> 3) << 10) | ((d[i + 1] >> 3) << 5) | (d[i + 2] >> 3));
  return seen.size;
}"""
"""Distinct colours (5 bits a channel) of the scene canvas, read in the page (viser keeps its drawing
buffer): a screenshot's compositing costs seconds in software WebGL, this a few milliseconds."""


def terrain_drawn(page) -> bool:  # noqa: ANN001
    """Whether the scene's canvas shows a coloured mesh, not the empty background."""
    return page.evaluate(DISTINCT_COLOURS_JS) > 30


def bench_console(emap, name: str, browser, root: Path, shots: Path) -> dict:  # noqa: ANN001
    """``noe serve`` on the map, then the console's start and the page's load in Chromium; the
    page as loaded goes to ``shots``."""
    from console.app import NoeConsole
    from models.config import PRESETS
    from models.policy.checkpoint import save_untrained_checkpoint
    from terrains import save_terrain, terrain_id

    terrain = save_terrain(emap, root / f"{name.replace(' ', '_')}.npz")
    policies = [arg for m in ("bc", "ours") for arg in
                (f"--{m}", str(save_untrained_checkpoint(root / f"{m}.pt", PRESETS["lite"], m, terrain_id(emap))))]
    endpoint, http_port = f"tcp/127.0.0.1:{free_loopback_port()}", free_loopback_port()
    log = open(root / "serve.log", "w")  # noqa: SIM115 (closed below)
    t0 = time.perf_counter()
    process = subprocess.Popen([sys.executable, "-m", "noe", "serve", "--terrain", str(terrain), "--listen", endpoint,
                                "--http-port", str(http_port), "--render-workers", "0", *policies],
                               cwd=REPO, stdout=log, stderr=subprocess.STDOUT)
    try:
        wait_for(lambda: healthy(http_port) or process.poll() is not None, 600.0, "noe serve", interval_s=0.1)
        if process.poll() is not None:
            raise SystemExit((root / "serve.log").read_text()[-2000:])
        serve_s = time.perf_counter() - t0
        t0 = time.perf_counter()
        console = NoeConsole.connect(endpoint, port=free_loopback_port())
        connect_s = time.perf_counter() - t0
        try:
            page = browser.new_page(viewport={"width": 1280, "height": 800})
            t0 = time.perf_counter()
            page.goto(console.url)
            page.wait_for_selector("canvas", timeout=PAGE_TIMEOUT_S * 1000)
            wait_for(lambda: page.get_by_text("Reset start and goal").count() > 0, PAGE_TIMEOUT_S, "the GUI",
                     interval_s=0.1)
            gui_s = time.perf_counter() - t0
            blank = page.evaluate(DISTINCT_COLOURS_JS)
            wait_for(lambda: terrain_drawn(page), PAGE_TIMEOUT_S, "the terrain in the page", interval_s=0.1)
            load_s = time.perf_counter() - t0
            print(f"  {name}: {blank} colours with the GUI, {page.evaluate(DISTINCT_COLOURS_JS)} with the terrain",
                  file=sys.stderr, flush=True)
            time.sleep(3.0)  # the first frames come before the page's lighting: the shot is for a person to look at
            page.screenshot(path=str(shots / f"console_{name.replace(' ', '_')}.png"))
            page.close()
        finally:
            console.close()
    finally:
        process.send_signal(signal.SIGINT)
        try:
            process.wait(60)
        except subprocess.TimeoutExpired:
            process.kill()
            process.wait()
        log.close()
    from console.terrain_panel import MAX_BROWSER_FACES
    from terrains.mesh import terrain_mesh

    faces = len(terrain_mesh(emap, MAX_BROWSER_FACES).faces)
    return {"map": name, "nodes": list(emap.shape), "serve_ready_s": serve_s, "console_connect_s": connect_s,
            "page_gui_s": gui_s, "page_terrain_s": load_s, "mesh_triangles": faces}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--poses", type=int, default=15, help="timed poses per map and camera")
    parser.add_argument("--cache", type=Path, default=Path(tempfile.gettempdir()) / "noe-big-maps",
                        help="where the generated maps are kept")
    parser.add_argument("--no-console", action="store_true", help="the renderer only")
    parser.add_argument("--no-renderer", action="store_true", help="the console only")
    parser.add_argument("--json", type=Path, help="also write the figures here")
    args = parser.parse_args()

    maps = load_maps(args.cache)
    load_before = os.getloadavg()
    console_rows = []
    if not args.no_console:  # first: torch (the checkpoints) must be imported before any GL context
        from playwright.sync_api import sync_playwright

        root = Path(tempfile.mkdtemp(prefix="noe-big-console-"))
        try:
            with sync_playwright() as p:
                browser = p.chromium.launch(executable_path="/usr/bin/chromium", headless=True, args=CHROMIUM_ARGS)
                for name in ("default", CONSOLE_MAP):
                    print(f"console on {name} ...", file=sys.stderr, flush=True)
                    console_rows.append(bench_console(maps[name], name, browser, root, args.cache))
                browser.close()
        finally:
            shutil.rmtree(root, ignore_errors=True)
    render_rows = []
    if not args.no_renderer:
        print("renderer ...", file=sys.stderr, flush=True)
        render_rows = bench_renderer(maps, args.poses)
    load_after = os.getloadavg()

    print(f"\n{os.cpu_count()} cores (shared); load average {load_before[0]:.2f} before, {load_after[0]:.2f} after.\n")
    print("| camera | map | nodes | tile | compile | build | peak memory | frame | vs default | triangles/pass |")
    print("| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |")
    for r in render_rows:
        print(f"| {r['camera']} | {r['map']} | {r['nodes'][1]}x{r['nodes'][0]} | {r['tile_cells']} | "
              f"{r['compile_s']:.1f} s | {r['build_s']:.1f} s | {r['memory_mb']:.0f} MB | {r['frame_ms']:.1f} ms | "
              f"{r['frame_ratio']:.2f}x | {r['triangles_per_pass']:,} |")
    if console_rows:
        print("\n| console map | nodes | serve ready | console start | page GUI | page terrain | mesh triangles |")
        print("| --- | --- | --- | --- | --- | --- | --- |")
        for r in console_rows:
            print(f"| {r['map']} | {r['nodes'][1]}x{r['nodes'][0]} | {r['serve_ready_s']:.1f} s | "
                  f"{r['console_connect_s']:.1f} s | {r['page_gui_s']:.1f} s | {r['page_terrain_s']:.1f} s | "
                  f"{r['mesh_triangles']:,} |")
    if args.json:
        args.json.write_text(json.dumps({"load": [load_before, load_after], "renderer": render_rows,
                                         "console": console_rows}, indent=1))


if __name__ == "__main__":
    main()
