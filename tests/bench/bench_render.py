"""Rendering and collection timings on the default 820 m terrain, against baselines from the same run.

    .venv/bin/python tests/bench/bench_render.py [--poses 40] [--trajectories 10] [--workers 2]
    LP_NUM_THREADS=0 .venv/bin/python tests/bench/bench_render.py --pass-cost [--poses 100]

Prints a markdown table of medians:

- the three-image sample (forward RGB + depth in one pass, tilted RGB in a second) at the
  ``lite`` and ``paper`` resolutions, against MuJoCo's stock ``mujoco.Renderer`` making the same
  three images in three passes (RGB, depth, RGB) on the same model;
- expert paths per minute (the ``lite`` budget per path, one process);
- a measured ``lite`` collection of ``--trajectories`` paths with ``--workers`` processes, and the
  1200-trajectory cost projected from it (trajectory time scales linearly: pairs are independent).

``--pass-cost`` instead says what one ``lite`` pass costs and why (the render pool's setting: one
llvmpipe thread): the heightfield triangles it draws, its time with them and with none (the fixed
cost), and how many of those triangles belong to tiles that put at least one pixel in the image (an
ID-colour pass): the most that any exact visibility cull could take out.

The machine is shared by several engineers: read the numbers as upper bounds on the cost.
"""

from __future__ import annotations

import argparse
import os
import shutil
import statistics
import sys
import tempfile
import time

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np  # noqa: E402


def poses(emap, n: int, seed: int = 0) -> list[tuple[np.ndarray, np.ndarray]]:
    """Random level poses 10 m above the training quarter, random yaw."""
    from terrains.camera import quaternion_from_euler
    from terrains.regions import TerrainSplit

    rng = np.random.default_rng(seed)
    xy = TerrainSplit.of(emap, margin_m=30.0).train.sample(rng, n)
    out = []
    for (x, y), yaw in zip(xy, rng.uniform(-np.pi, np.pi, n), strict=True):
        out.append((np.array([x, y, float(emap.elevation(x, y)) + 10.0]), quaternion_from_euler(0.0, 0.0, yaw)))
    return out


def time_interleaved(fns, items) -> list[float]:
    """Median seconds of each function over the poses, taking turns per pose so that the load of
    a shared machine falls on all of them alike."""
    for fn in fns:
        fn(*items[0])  # warm up
    times = [[] for _ in fns]
    for item in items[1:]:
        for fn, out in zip(fns, times, strict=True):
            t = time.perf_counter()
            fn(*item)
            out.append(time.perf_counter() - t)
    return [statistics.median(t) for t in times]


def stock_renderer_sample(emap, camera):
    """The baseline: ``mujoco.Renderer``, three passes, every tile at full resolution."""
    import mujoco

    from terrains.render_scene import HIDDEN_GROUP
    from terrains.rendering import TerrainRenderer, camera_rotations

    ours = TerrainRenderer(emap, camera)  # for its model and camera placement only
    ours.model.geom_group[:] = HIDDEN_GROUP
    ours.model.geom_group[ours.full_resolution_geoms()] = 0
    stock = mujoco.Renderer(ours.model, camera.height, camera.width)

    def sample(position, quaternion):
        ours._set_cameras(position, camera_rotations(quaternion, camera.tilt_deg))
        stock.update_scene(ours.data, camera=0)
        stock.render()
        stock.enable_depth_rendering()
        stock.render()
        stock.disable_depth_rendering()
        stock.update_scene(ours.data, camera=1)
        stock.render()

    return sample, lambda: (stock.close(), ours.close())


def bench_rendering(emap, n: int) -> list[tuple[str, str, str]]:
    from models.config import PRESETS
    from terrains.rendering import TerrainRenderer

    rows = []
    items = poses(emap, n)
    for name in ("lite", "paper"):
        camera = PRESETS[name].camera
        t0 = time.perf_counter()
        renderer = TerrainRenderer(emap, camera)
        build = time.perf_counter() - t0
        full_res = TerrainRenderer(emap, camera, lod_pixels=0.0)
        baseline, close = stock_renderer_sample(emap, camera)
        ours, full, stock = time_interleaved([renderer.render, full_res.render, baseline], items)
        for r in (renderer, full_res):
            r.close()
        close()
        size = f"{camera.width}x{camera.height}"
        rows.append((f"three-image sample, {name} {size}", f"{ours * 1e3:.1f} ms ({1 / ours:.1f} samples/s)",
                     f"full resolution (lod_pixels=0): {full * 1e3:.1f} ms ({full / ours:.1f}x ours); "
                     f"stock mujoco.Renderer, 3 passes, no culling: {stock * 1e3:.1f} ms ({stock / ours:.1f}x ours)"))
        rows.append((f"renderer build (scene + texture + GL), {name}", f"{build:.2f} s", "once per process"))
    return rows


def bench_pass_cost(emap, n: int) -> list[tuple[str, str, str]]:
    """Triangles and time of one ``lite`` pass, and the share a perfect visibility cull would leave."""
    import mujoco

    from models.config import PRESETS
    from terrains.render_scene import HIDDEN_GROUP
    from terrains.rendering import TerrainRenderer, camera_rotations

    camera = PRESETS["lite"].camera
    renderer = TerrainRenderer(emap, camera)
    model, scene = renderer.model, renderer._scene
    hfield = model.geom_dataid[renderer._all_geoms]
    triangles_of = 2 * (model.hfield_nrow[hfield] - 1) * (model.hfield_ncol[hfield] - 1)

    def passes(empty: bool, ids: bool):
        """(seconds, triangles drawn, triangles of tiles with a pixel) per pass over the poses."""
        scene.flags[mujoco.mjtRndFlag.mjRND_SEGMENT] = ids
        scene.flags[mujoco.mjtRndFlag.mjRND_IDCOLOR] = ids
        out = []
        for position, quaternion in items:
            rotations = camera_rotations(quaternion, camera.tilt_deg)
            renderer._set_cameras(position, rotations)
            for camera_id, rotation in enumerate(rotations):
                renderer._show_levels(position, rotation)
                if empty:
                    model.geom_group[renderer._all_geoms] = HIDDEN_GROUP
                shown = model.geom_group[renderer._all_geoms] == 0
                renderer._mjcam.fixedcamid = camera_id
                mujoco.mjv_updateScene(model, renderer.data, renderer._option, None, renderer._mjcam,
                                       mujoco.mjtCatBit.mjCAT_ALL.value, scene)
                t = time.perf_counter()
                mujoco.mjr_render(renderer._rect, scene, renderer._context)
                mujoco.mjr_readPixels(renderer._rgb, None, renderer._rect, renderer._context)
                seconds = time.perf_counter() - t
                seen = 0
                if ids:  # segid + 1 in the colour's bytes; segid indexes the scene's geoms
                    rgb = renderer._rgb.astype(np.int64)
                    seg = np.unique(rgb[..., 0] + 256 * rgb[..., 1] + 65536 * rgb[..., 2]) - 1
                    geoms = {scene.geoms[i].objid for i in seg[(seg >= 0) & (seg < scene.ngeom)]}
                    seen = int(triangles_of[shown & np.isin(renderer._all_geoms, list(geoms))].sum())
                out.append((seconds, int(triangles_of[shown].sum()), seen))
        return np.array(out)

    items = poses(emap, n)
    passes(False, False)  # warm up
    drawn, empty, visible = passes(False, False), passes(True, False), passes(False, True)
    renderer.close()
    ms, tris = np.median(drawn[:, 0]) * 1e3, drawn[:, 1].mean()
    share = visible[:, 2].sum() / visible[:, 1].sum()
    return [
        ("one lite pass: heightfield triangles drawn", f"{tris:,.0f}", f"{len(drawn)} passes, two per pose"),
        ("one lite pass: render + read", f"{ms:.2f} ms", f"{tris / ms / 1e3:.2f} M triangles/s; "
         f"no geometry: {np.median(empty[:, 0]) * 1e3:.2f} ms"),
        ("triangles in tiles with at least one pixel", f"{share:.2f}",
         f"a perfect visibility cull would leave {share:.2f}x of the pass's triangles"),
    ]


def bench_expert(emap, n: int) -> tuple[str, str, str]:
    from models.config import PRESETS
    from models.data.collect import draw_pair
    from models.expert.planner import ExpertPlanner
    from models.path import Waypoint
    from terrains.regions import TerrainSplit

    cfg = PRESETS["lite"]
    expert = ExpertPlanner(emap, cfg.expert)
    region = TerrainSplit.of(emap, margin_m=cfg.data.edge_margin_m).train
    times, feasible = [], 0
    for k in range(n):
        start, goal = draw_pair(region, k, 0, cfg.data.min_pair_distance_m, cfg.data.max_pair_distance_m)
        t = time.perf_counter()
        path = expert.plan(Waypoint(*start), Waypoint(*goal), time_s=cfg.data.expert_time_s, seed=k,
                           iterations=cfg.data.expert_iterations)
        times.append(time.perf_counter() - t)
        feasible += path.feasible
    per = statistics.median(times)
    return (f"expert path, lite: {cfg.data.expert_iterations} RRT* iterations (cap {cfg.data.expert_time_s:g} s), "
            "1 process",
            f"{per:.2f} s ({60 / per:.1f} paths/min)", f"{feasible}/{n} feasible")


def bench_collection(emap, trajectories: int, workers: int) -> list[tuple[str, str, str]]:
    """The collection's rows."""
    from models.config import PRESETS
    from models.data.collect import collect

    cfg = PRESETS["lite"]
    root = tempfile.mkdtemp(prefix="noe-bench-collect-")
    t0, finished = time.perf_counter(), []
    try:
        summary = collect(emap, cfg, root, trajectories=trajectories, workers=workers, seed=0,
                          progress=lambda result: finished.append(time.perf_counter() - t0))
    finally:
        shutil.rmtree(root, ignore_errors=True)
    # Startup (spawning workers, building their expert and renderer) once, then the steady rate.
    per = (finished[-1] - finished[0]) / max(len(finished) - 1, 1)
    projected_h = (finished[0] + per * (1200 - 1)) / 3600
    return [
        (f"lite collection, {summary.feasible} trajectories, {workers} workers",
         f"{summary.seconds:.0f} s ({summary.samples_written} samples, "
         f"{summary.samples_written / summary.seconds:.1f} samples/s)",
         f"first trajectory after {finished[0]:.0f} s (startup), then {per:.1f} s each; "
         f"{summary.skipped} pairs infeasible"),
        ("projected 1200-trajectory lite collection", f"{projected_h:.2f} h",
         f"startup + 1199 x {per:.1f} s, {workers} workers"),
    ]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--poses", type=int, default=40, help="render poses per resolution")
    parser.add_argument("--expert-pairs", type=int, default=4, help="pairs for the expert timing")
    parser.add_argument("--trajectories", type=int, default=10, help="trajectories of the measured collection")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--pass-cost", action="store_true", help="only the cost of one lite pass, and why")
    args = parser.parse_args()

    from terrains.io import default_terrain

    emap = default_terrain()
    if args.pass_cost:
        rows = bench_pass_cost(emap, args.poses)
        print(f"{os.cpu_count()} cores (shared), LP_NUM_THREADS={os.environ.get('LP_NUM_THREADS', 'unset')}.\n")
        print("| what | measured | note |")
        print("| --- | --- | --- |")
        for row in rows:
            print("| " + " | ".join(row) + " |")
        return
    print("rendering ...", file=sys.stderr)
    rows = bench_rendering(emap, args.poses)
    print("expert ...", file=sys.stderr)
    rows.append(bench_expert(emap, args.expert_pairs))
    print("collection ...", file=sys.stderr)
    rows += bench_collection(emap, args.trajectories, args.workers)
    print(f"Default terrain {emap.shape[1]}x{emap.shape[0]} nodes at {emap.resolution_m:g} m; "
          f"{os.cpu_count()} cores (shared).\n")
    print("| what | median | baseline / note |")
    print("| --- | --- | --- |")
    for row in rows:
        print("| " + " | ".join(row) + " |")


if __name__ == "__main__":
    main()
