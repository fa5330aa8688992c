"""Serving benchmark: ``ours`` plans per second and latency from outside clients against ``noe serve``.

    .venv/bin/python tests/bench/bench_server.py                       # about 12 minutes on 2 cores
    .venv/bin/python tests/bench/bench_server.py --seconds 5 --rounds 2 --long-seconds 20   # quicker
    .venv/bin/python tests/bench/bench_server.py --ablations           # also torch + pool, ONNX + one renderer,
                                                                       # the pool with llvmpipe's own threads

Measured in one run, on the embedded default terrain (820 m at 1 m) with the shipped ``ours``
checkpoint (and its shipped ONNX export), every server a real ``noe serve`` subprocess and
every client outside it (zenoh ``NoeClient`` or ``urllib``), as a user's would be:

1. rendering: ``TerrainRenderer`` at full resolution (``lod_pixels=0``) against its level of
   detail, which the server uses as collection does (time per render, how far the images differ);
   and the render pool's renders per second from 4 threads against one renderer in this process;
2. the configurations, all started before the first row: **today** (torch, one renderer: the
   policy threads render in the server process, one at a time; ``--render-workers 0
   --policy-workers 2``, torch), and **new** (ONNX, the render pool: one renderer process per
   core, the defaults). Rows are measured in ``--rounds`` interleaved rounds (today, new, today,
   new, ...), each row ``--seconds`` of closed-loop clients (each sends its next plan when the last
   one is answered), so that the machine's drifting load falls on both alike;
3. per row: 1 zenoh client, 4 zenoh clients, 4 HTTP clients, and once 4 zenoh clients with an
   expert plan always in flight (5 s budgets);
4. 16 zenoh clients for ``--long-seconds`` per configuration: plans, errors and lost requests
   (no reply at all).

With ``--guards`` it measures the guarded plans instead (issue 38): ``--baseline`` is a checkout of
``main`` (``git worktree add --detach /tmp/speed-base main``) served beside this one, both with the
defaults (ONNX, the render pool), in interleaved rounds of 1 client ``single`` + ``none`` (the raw
plan, the ceiling) and ``single`` + ``map``, 4 clients of the same, and 4 clients ``rollout`` +
``map``; after the timing every reply called feasible is checked here, apart from the servers,
with ``models.expert.verification`` (and a rollout must end at its goal). Targets: 4 clients
``single`` + ``map`` >= 110 plans/s and p50 <= 35 ms; 1 client p50 <= 17 ms; 4 clients ``rollout``
+ ``map`` p50 <= 60 ms; 0 replies called feasible that fail the check.

    .venv/bin/python tests/bench/bench_server.py --guards --baseline /tmp/speed-base --seconds 10 --rounds 3

Targets (issue 13): 4 clients p50 <= 50 ms and >= 1.6x today's plans/s; 16 clients for 60 s:
0 lost. Starts and goals are random pairs 50-100 m apart in the unseen part of the map, as in
evaluation. ``uptime``'s load average is printed beside every row: the machine is shared.
Each request is one plan (``mode: single, guard: none``); rollouts to the goal, with a guard, are
``tests/bench/bench_rollout.py``'s.
"""

from __future__ import annotations

import argparse
import collections
import json
import os
import sys
import threading
import time
import urllib.request
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))
os.environ.setdefault("MUJOCO_GL", "egl")

from serve_process import ROOT, ServeProcess  # noqa: E402


def pairs(emap, n: int, seed: int = 0) -> list:
    from server.messages import GoalPoint, PlanRequest, StartPose
    from terrains import TerrainSplit

    rng = np.random.default_rng(seed)
    unseen = TerrainSplit.of(emap, margin_m=20.0).unseen
    out = []
    while len(out) < n:
        start = unseen.sample(rng, 1)[0]
        angle, dist = rng.uniform(-np.pi, np.pi), rng.uniform(50, 100)
        goal = start + dist * np.array([np.cos(angle), np.sin(angle)])
        if unseen.contains(*goal):
            out.append(PlanRequest("ours", StartPose(*map(float, start)), GoalPoint(*map(float, goal)),
                                   mode="single", guard="none"))  # one plan: what this benchmark measures
    return out


# -- 1. rendering -------------------------------------------------------------------------------


def render_poses(emap, n: int) -> list:
    from terrains import TerrainSplit
    from terrains.camera import quaternion_from_euler

    rng = np.random.default_rng(1)
    unseen = TerrainSplit.of(emap, margin_m=20.0).unseen
    return [(np.append(p, float(emap.elevation(*p)) + 10.0), quaternion_from_euler(0, 0, rng.uniform(-3, 3)))
            for p in unseen.sample(rng, n)]


def bench_render_modes(emap, camera, n: int) -> list[dict]:
    """Each render mode of the server: time per render, and its images against full resolution."""
    from server.render_detail import lod_pixels_for
    from terrains.rendering import TerrainRenderer

    poses = render_poses(emap, n)
    results, reference = [], None
    for mode in ("full", "training", "subpixel"):
        lod_pixels = lod_pixels_for(emap, mode)
        with TerrainRenderer(emap, camera, lod_pixels=lod_pixels) as renderer:
            renderer.render(*poses[0])
            times, shots = [], []
            for p, q in poses:
                t0 = time.perf_counter()
                shots.append(renderer.render(p, q))
                times.append(time.perf_counter() - t0)
        reference = reference or shots
        both = list(zip(shots, reference, strict=True))
        results.append({
            "mode": mode, "lod_pixels": lod_pixels, "ms": 1e3 * float(np.median(times)),
            "rgb_mad": float(np.mean([np.abs(a.rgb_forward.astype(np.int16) - b.rgb_forward).mean() for a, b in both])),
            "tilted_mad": float(np.mean([np.abs(a.rgb_tilted.astype(np.int16) - b.rgb_tilted).mean() for a, b in both])),
            "depth_rel": float(np.median([np.median(np.abs(a.depth_m - b.depth_m) / b.depth_m) for a, b in both])),
        })
    return results


def bench_render_pool(emap, camera, n: int, threads: int = 2) -> dict:
    """Renders per second from ``threads`` threads (today's server has 2 policy threads): one
    renderer in this process (behind its lock) against the pool, interleaved twice; and whether
    their images are equal."""
    import concurrent.futures as cf

    from server.render_detail import sub_pixel_lod_pixels
    from terrains.render_pool import RenderPool, SerialRenderer

    lod = sub_pixel_lod_pixels(emap)
    poses = render_poses(emap, n)
    serial, pool = SerialRenderer(emap, camera, lod_pixels=lod), RenderPool(emap, camera, lod_pixels=lod)
    rates: dict[str, list[float]] = {"serial": [], "pool": []}
    equal = True
    try:
        with cf.ThreadPoolExecutor(threads) as executor:
            executor.map(lambda pose: serial.render(*pose), poses[:threads])  # each thread builds its renderer
            for _ in range(2):
                shots = {}
                for name, renderer in (("serial", serial), ("pool", pool)):
                    t0 = time.perf_counter()
                    shots[name] = list(executor.map(lambda pose, r=renderer: r.render(*pose), poses))
                    rates[name].append(len(poses) / (time.perf_counter() - t0))
                equal &= all(np.array_equal(a.rgb_forward, b.rgb_forward) and np.array_equal(a.depth_m, b.depth_m)
                             and np.array_equal(a.rgb_tilted, b.rgb_tilted)
                             for a, b in zip(shots["pool"], shots["serial"], strict=True))
    finally:
        pool.close()
    return {"threads": threads, "workers": pool.workers, "serial_per_s": float(np.median(rates["serial"])),
            "pool_per_s": float(np.median(rates["pool"])), "equal": equal}


# -- 2.-4. serving --------------------------------------------------------------------------------


def closed_loop(call, requests: list, clients: int, seconds: float) -> dict:
    """``clients`` threads, each sending its next request as soon as the last is answered, for
    ``seconds``; latencies of the answered ones, errors, lost (no reply), and the wall time."""
    from server.client import ServerError

    latencies: list[float] = []
    replies: list = []
    errors: collections.Counter = collections.Counter()
    lock = threading.Lock()
    deadline = time.perf_counter() + seconds

    def client(index: int) -> None:
        i = index
        while time.perf_counter() < deadline:
            request = requests[i % len(requests)]
            i += clients
            t0 = time.perf_counter()
            try:
                reply = call(index, request)
            except ServerError as exc:
                kind = "lost" if "no reply" in str(exc) or "answered" in str(exc) else "error"
                with lock:
                    errors[kind] += 1
                    errors[f"{kind}: {str(exc)[:80]}"] += 1
                continue
            except OSError as exc:  # HTTP: refused, reset, or an error status (HTTPError)
                with lock:
                    errors["error" if hasattr(exc, "code") else "lost"] += 1
                    errors[f"http: {str(exc)[:80]}"] += 1
                continue
            with lock:
                latencies.append(time.perf_counter() - t0)
                replies.append(reply)

    t0 = time.perf_counter()
    threads = [threading.Thread(target=client, args=(i,)) for i in range(clients)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    return {"latencies": latencies, "replies": replies, "errors": errors, "wall_s": time.perf_counter() - t0}


def row(config: str, transport: str, clients: int, expert: bool, runs: list[dict], loads: list[float]) -> dict:
    lat = np.concatenate([r["latencies"] for r in runs]) * 1e3
    replies = [p for r in runs for p in r["replies"]]
    errors = sum((r["errors"] for r in runs), collections.Counter())
    return {
        "config": config, "transport": transport, "clients": clients, "expert": "yes" if expert else "no",
        "plans": len(lat), "plans_per_s": len(lat) / sum(r["wall_s"] for r in runs),
        "p50_ms": float(np.percentile(lat, 50)) if len(lat) else float("nan"),
        "p90_ms": float(np.percentile(lat, 90)) if len(lat) else float("nan"),
        "p99_ms": float(np.percentile(lat, 99)) if len(lat) else float("nan"),
        "render_ms": float(np.median([r.render_ms for r in replies])) if replies else float("nan"),
        "inference_ms": float(np.median([r.inference_ms for r in replies])) if replies else float("nan"),
        "errors": errors["error"], "lost": errors["lost"],
        "load": f"{min(loads):.1f}-{max(loads):.1f}",
        "why": "; ".join(f"{k} x{v}" for k, v in errors.items() if ":" in k)[:200],
    }


class Server:
    """One configuration: its ``noe serve``, 16 zenoh clients and an HTTP caller."""

    def __init__(self, name: str, args: list[str], prefix: str, root: Path = ROOT) -> None:
        from server.client import NoeClient

        self.name = name
        self.process = ServeProcess(args, prefix, root=root)
        self.clients = [NoeClient(self.process.endpoint, prefix=prefix) for _ in range(16)]

    def zenoh(self, index: int, request):
        return self.clients[index].plan(request)

    def http(self, _index: int, request):
        from server.messages import PlanReply

        call = urllib.request.Request(f"{self.process.url}/plan", data=request.to_json(), method="POST")
        with urllib.request.urlopen(call, timeout=60) as response:
            return PlanReply.from_json(response.read())

    def close(self) -> None:
        for client in self.clients:
            client.close()
        self.process.stop()


class ExpertLoad:
    """Keeps one expert request in flight on a server (another as soon as one ends) until stopped."""

    def __init__(self, server: Server, emap) -> None:
        from server.messages import GoalPoint, PlanRequest, StartPose

        sx, sy = emap.size_m
        self.request = PlanRequest("expert", StartPose(0.6 * sx, 0.6 * sy), GoalPoint(0.6 * sx + 70, 0.6 * sy + 40),
                                   timeout_s=5.0)
        self.client = server.clients[-1]
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._loop, daemon=True)

    def _loop(self) -> None:
        while not self.stop.is_set():
            self.client.plan(self.request)

    def __enter__(self) -> ExpertLoad:
        self.thread.start()
        time.sleep(0.5)
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop.set()
        self.thread.join(30)


def configurations(pt: Path, ablations: bool) -> dict[str, list[str]]:
    """The ``noe serve`` arguments of each configuration (``bc`` left out: only ``ours`` is asked)."""

    def policy(kind: str) -> list[str]:
        return ["--ours", str(pt), "--bc", "none.pt", "--policy-backend", kind]

    today = ["--render-workers", "0", "--policy-workers", "2"]
    configs = {"today: torch, 1 renderer": policy("torch") + today, "new: ONNX, render pool": policy("onnx")}
    if ablations:
        configs["torch, render pool"] = policy("torch")
        configs["ONNX, 1 renderer"] = policy("onnx") + today
        configs["ONNX, pool, llvmpipe threads"] = policy("onnx") + ["--render-threads", "auto"]
    return configs


def measure(servers: list[Server], emap, args: argparse.Namespace) -> list[dict]:
    requests = pairs(emap, 200)
    shapes = [("zenoh", 1, False), ("zenoh", 4, False), ("http", 4, False), ("zenoh", 4, True)]
    runs: dict[tuple, list[dict]] = collections.defaultdict(list)
    loads: dict[tuple, list[float]] = collections.defaultdict(list)
    for server in servers:  # warm: first plans pay for the policies' first calls
        closed_loop(server.zenoh, requests, 2, 2.0)
    for round_ in range(args.rounds):
        for transport, clients, expert in shapes:
            if expert and round_ != args.rounds - 1:
                continue  # once, in the last round
            for server in servers:
                key = (server.name, transport, clients, expert)
                loads[key].append(os.getloadavg()[0])
                call = server.zenoh if transport == "zenoh" else server.http
                if expert:
                    with ExpertLoad(server, emap):
                        runs[key].append(closed_loop(call, requests, clients, args.seconds))
                else:
                    runs[key].append(closed_loop(call, requests, clients, args.seconds))
                print(f"  round {round_ + 1}: {server.name}, {transport} x{clients}{' + expert' if expert else ''}: "
                      f"{len(runs[key][-1]['latencies']) / runs[key][-1]['wall_s']:.1f} plans/s", file=sys.stderr)
    for server in reversed(servers):  # the new configuration first: its figure is the target's
        key = (server.name, "zenoh", 16, False)
        loads[key].append(os.getloadavg()[0])
        runs[key].append(closed_loop(server.zenoh, requests, 16, args.long_seconds))
        loads[key].append(os.getloadavg()[0])
        print(f"  {server.name}, 16 clients for {args.long_seconds:g} s: {len(runs[key][0]['latencies'])} plans, "
              f"errors {dict(runs[key][0]['errors'])}", file=sys.stderr)
    return [row(*key, runs[key], loads[key]) for key in runs]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seconds", type=float, default=15.0, help="seconds per row and round")
    parser.add_argument("--rounds", type=int, default=3, help="interleaved rounds of the rows")
    parser.add_argument("--long-seconds", type=float, default=60.0, help="seconds of the 16-client rows")
    parser.add_argument("--renders", type=int, default=20, help="poses for the render comparisons")
    parser.add_argument("--ablations", action="store_true", help="also torch + pool, ONNX + one renderer, and the pool with llvmpipe's threads")
    parser.add_argument("--guards", action="store_true", help="guarded plans and rollouts against a baseline checkout")
    parser.add_argument("--baseline", type=Path, help="with --guards: a checkout of main to serve beside this one")
    args = parser.parse_args()
    if args.guards:
        guards_main(args)
        return
    from models.config import PRESETS
    from server.service import SHIPPED_CHECKPOINTS
    from terrains import default_terrain

    load_start = os.getloadavg()
    emap, camera = default_terrain(), PRESETS["lite"].camera
    render = bench_render_modes(emap, camera, args.renders)
    pool = bench_render_pool(emap, camera, 2 * args.renders)
    servers = []
    try:  # ONNX: the shipped export beside the checkpoint (models.policy.onnx_cache)
        for i, (name, serve_args) in enumerate(configurations(SHIPPED_CHECKPOINTS / "ours.pt", args.ablations).items()):
            servers.append(Server(name, serve_args, f"noebench{i}"))
        rows = measure(servers, emap, args)
    finally:
        for server in servers:
            server.close()
    exits = {s.name: s.process.exit_code for s in servers}
    report(render, pool, rows, exits, load_start, os.getloadavg(), args)


def report(render: list[dict], pool: dict, rows: list[dict], exits: dict, load_start, load_end,
           args: argparse.Namespace) -> None:
    print("## noe serve benchmark (`ours`, shipped lite checkpoint, 64x64 cameras, default terrain)\n")
    print(f"Machine: {os.cpu_count()} CPU cores, load average {load_start[0]:.1f} at start, {load_end[0]:.1f} at "
          f"end (other work shares the cores); rows of {args.seconds:g} s in {args.rounds} interleaved rounds.\n")
    print("| render mode | lod_pixels | ms per render (2 cameras) | vs full | RGB MAD fwd / tilted (of 255) "
          "| depth median rel. diff |")
    print("| --- | ---: | ---: | ---: | ---: | ---: |")
    for r in render:
        print(f"| {r['mode']} | {r['lod_pixels']:.2f} | {r['ms']:.1f} | {r['ms'] / render[0]['ms']:.2f} | "
              f"{r['rgb_mad']:.2f} / {r['tilted_mad']:.2f} | {r['depth_rel']:.4f} |")
    print(f"\nRenders from {pool['threads']} threads: one renderer in-process {pool['serial_per_s']:.1f}/s, "
          f"render pool of {pool['workers']} processes {pool['pool_per_s']:.1f}/s "
          f"({pool['pool_per_s'] / pool['serial_per_s']:.2f}x); images equal pixel for pixel: {pool['equal']}.\n")
    keys = ["config", "transport", "clients", "expert", "plans", "plans_per_s", "p50_ms", "p90_ms", "p99_ms",
            "render_ms", "inference_ms", "errors", "lost", "load"]
    print("| " + " | ".join(keys) + " |")
    print("| " + " | ".join("---" if k in ("config", "transport", "expert", "load") else "---:" for k in keys) + " |")
    for r in rows:
        print("| " + " | ".join(f"{r[k]:.1f}" if isinstance(r[k], float) else str(r[k]) for k in keys) + " |")
    by = {(r["config"].split(":")[0], r["transport"], r["clients"], r["expert"]): r for r in rows}
    today, new = by.get(("today", "zenoh", 4, "no")), by.get(("new", "zenoh", 4, "no"))
    long_new = by.get(("new", "zenoh", 16, "no"))
    if today and new and long_new:
        print(f"\nTargets: 4 zenoh clients p50 {new['p50_ms']:.1f} ms (target <= 50), "
              f"{new['plans_per_s'] / today['plans_per_s']:.2f}x today's plans/s (target >= 1.6; HTTP "
              f"{by[('new', 'http', 4, 'no')]['plans_per_s'] / by[('today', 'http', 4, 'no')]['plans_per_s']:.2f}x); "
              f"16 clients for {args.long_seconds:g} s: {long_new['plans']} plans, {long_new['lost']} lost, "
              f"{long_new['errors']} errors. Servers exited with {exits}.")
    for r in rows:
        if r["why"]:
            print(f"- {r['config']} {r['transport']} x{r['clients']}: {r['why']}")
    print("\n```json\n" + json.dumps({"render": render, "pool": pool, "rows": rows}, indent=1, default=str) + "\n```")


# -- issue 38: guarded plans ----------------------------------------------------------------------

GUARD_SHAPES = [(1, "single", "none"), (1, "single", "map"), (4, "single", "none"), (4, "single", "map"),
                (4, "rollout", "map")]
"""(clients, mode, guard) of each row of ``--guards``."""


def guards_main(args: argparse.Namespace) -> None:
    from msgspec import structs

    from server.service import SHIPPED_CHECKPOINTS
    from terrains import default_terrain

    load_start = os.getloadavg()
    emap = default_terrain()
    base = pairs(emap, 200)
    requests = {(mode, guard): [structs.replace(r, mode=mode, guard=guard) for r in base]
                for _, mode, guard in GUARD_SHAPES}
    serve = ["--ours", str(SHIPPED_CHECKPOINTS / "ours.pt"), "--bc", "none.pt"]
    roots = ([("main", args.baseline.resolve())] if args.baseline else []) + [("this", ROOT)]
    servers: list[Server] = []
    try:
        for i, (name, root) in enumerate(roots):
            servers.append(Server(name, serve, f"noeguard{i}", root=root))
        rows = guard_rows(servers, requests, args)
    finally:
        for server in servers:
            server.close()
    checked = outside_check(rows, emap)
    guard_report(rows, checked, {s.name: s.process.exit_code for s in servers}, load_start, os.getloadavg(), args)


def guard_rows(servers: list[Server], requests: dict, args: argparse.Namespace) -> list[dict]:
    """Every (server, shape) row, measured in interleaved rounds; each keeps its replies."""
    runs: dict[tuple, list[dict]] = collections.defaultdict(list)
    loads: dict[tuple, list[float]] = collections.defaultdict(list)
    for server in servers:  # warm: first plans pay for the policies' first calls
        for _, mode, guard in GUARD_SHAPES:
            closed_loop(server.zenoh, requests[(mode, guard)], 2, 1.0)
    for round_ in range(args.rounds):
        for clients, mode, guard in GUARD_SHAPES:
            for server in servers:
                key = (server.name, clients, mode, guard)
                loads[key].append(os.getloadavg()[0])
                cpu = process_cpu_s(server.process.process.pid)
                runs[key].append(closed_loop(server.zenoh, requests[(mode, guard)], clients, args.seconds))
                last = runs[key][-1]
                last["cpu_s"] = tuple(b - a for a, b in zip(cpu, process_cpu_s(server.process.process.pid),
                                                           strict=True))
                print(f"  round {round_ + 1}: {server.name}, {clients} x {mode} + {guard}: "
                      f"{len(last['latencies']) / last['wall_s']:.1f} requests/s", file=sys.stderr)
    out = []
    for key, parts in runs.items():
        lat = np.concatenate([r["latencies"] for r in parts]) * 1e3
        replies = [p for r in parts for p in r["replies"]]
        wall = sum(r["wall_s"] for r in parts)
        errors = sum((r["errors"] for r in parts), collections.Counter())
        plans = max(sum(r.plans or 0 for r in replies), 1)
        out.append({
            "config": key[0], "clients": key[1], "mode": key[2], "guard": key[3], "requests": len(lat),
            "requests_per_s": len(lat) / wall, "plans_per_s": plans / wall,
            "server_cpu_ms": 1e3 * sum(r["cpu_s"][0] for r in parts) / plans,
            "render_cpu_ms": 1e3 * sum(r["cpu_s"][1] for r in parts) / plans,
            "p50_ms": float(np.percentile(lat, 50)) if len(lat) else float("nan"),
            "p90_ms": float(np.percentile(lat, 90)) if len(lat) else float("nan"),
            "errors": errors["error"], "lost": errors["lost"],
            "load": f"{min(loads[key]):.1f}-{max(loads[key]):.1f}", "replies": replies,
            "why": "; ".join(f"{k} x{v}" for k, v in errors.items() if ":" in k)[:200],
        })
    return out


def process_cpu_s(pid: int) -> tuple[float, float]:
    """CPU seconds (user + system) so far of process ``pid`` itself and of its children (the renderers)."""
    tick = os.sysconf("SC_CLK_TCK")

    def own(p: int) -> float:
        try:
            fields = Path(f"/proc/{p}/stat").read_text().rsplit(")", 1)[1].split()
        except OSError:  # ended meanwhile
            return 0.0
        return (int(fields[11]) + int(fields[12])) / tick

    children = [int(c) for task in Path(f"/proc/{pid}/task").iterdir()
                for c in (task / "children").read_text().split()]
    return own(pid), sum(own(c) for c in children)


def outside_check(rows: list[dict], emap) -> dict[str, tuple[int, int]]:
    """Per configuration: (replies called feasible, of them failing the independent check here)."""
    from models.config import PRESETS
    from models.expert.verification import verify_path
    from terrains import ElevationLayers

    expert = PRESETS["lite"].expert  # the shipped checkpoints' preset, the servers' vehicle
    layers = ElevationLayers.build(emap, expert.min_clearance_m, expert.max_clearance_m, expert.clearance_mode)
    out: dict[str, tuple[int, int]] = {}
    for r in rows:
        feasible = [p for p in r.pop("replies") if p.feasible]
        failing = sum(not verify_path(np.asarray(p.waypoints), emap, expert, layers).safe
                      or (r["mode"] == "rollout" and not p.reached_goal) for p in feasible)
        called, bad = out.get(r["config"], (0, 0))
        out[r["config"]] = (called + len(feasible), bad + failing)
    return out


def guard_report(rows: list[dict], checked: dict, exits: dict, load_start, load_end,
                 args: argparse.Namespace) -> None:
    print("## Guarded plans: `noe serve` defaults, `ours`, default terrain, 50-100 m pairs\n")
    print(f"Machine: {os.cpu_count()} CPU cores, load average {load_start[0]:.1f} at start, {load_end[0]:.1f} at "
          f"end (other work shares the cores); rows of {args.seconds:g} s in {args.rounds} interleaved rounds.\n")
    keys = ["config", "clients", "mode", "guard", "requests", "requests_per_s", "plans_per_s", "p50_ms", "p90_ms",
            "server_cpu_ms", "render_cpu_ms", "errors", "lost", "load"]
    print("| " + " | ".join(keys) + " |")
    print("| " + " | ".join("---" if k in ("config", "mode", "guard", "load") else "---:" for k in keys) + " |")
    for r in rows:
        print("| " + " | ".join(f"{r[k]:.1f}" if isinstance(r[k], float) else str(r[k]) for k in keys) + " |")
    by = {(r["config"], r["clients"], r["mode"], r["guard"]): r for r in rows}

    def vs(config: str, clients: int, mode: str, guard: str, key: str) -> str:
        mine, main = by[("this", clients, mode, guard)][key], by.get((config, clients, mode, guard))
        return f"{mine:.1f}" + (f" (main {main[key]:.1f}, {mine / main[key]:.2f}x)" if main else "")

    print("\n`server_cpu_ms` and `render_cpu_ms`: CPU time per plan of the `noe serve` process and of its renderer "
          "processes, user + system (less swayed by the load than wall-clock figures).")
    print("\nTargets, this checkout (main in the same run):")
    print(f"- 4 clients, single + map: {vs('main', 4, 'single', 'map', 'plans_per_s')} plans/s (target >= 110; raw "
          f"{by[('this', 4, 'single', 'none')]['plans_per_s']:.1f}), p50 {vs('main', 4, 'single', 'map', 'p50_ms')} ms "
          "(target <= 35)")
    print(f"- 1 client, single + map: p50 {vs('main', 1, 'single', 'map', 'p50_ms')} ms (target <= 17; raw "
          f"{by[('this', 1, 'single', 'none')]['p50_ms']:.1f})")
    print(f"- 4 clients, rollout + map: p50 {vs('main', 4, 'rollout', 'map', 'p50_ms')} ms (target <= 60)")
    for config in dict.fromkeys(r["config"] for r in rows):
        raw, guarded = by[(config, 4, "single", "none")], by[(config, 4, "single", "map")]
        print(f"- {config}: 4 clients single + map at {guarded['plans_per_s'] / raw['plans_per_s']:.2f}x the raw plans/s "
              f"(target 110 / 139 = 0.79x), 1 client p50 at {by[(config, 1, 'single', 'map')]['p50_ms'] / by[(config, 1, 'single', 'none')]['p50_ms']:.2f}x "
              f"raw (target 17 / 14 = 1.21x); server CPU per plan {guarded['server_cpu_ms']:.1f} ms guarded, "
              f"{raw['server_cpu_ms']:.1f} ms raw")
    for config, (called, bad) in checked.items():
        print(f"- {config}: {bad} of {called} replies called feasible fail the outside check (target 0)")
    print(f"- servers exited with {exits}")
    for r in rows:
        if r["why"]:
            print(f"- {r['config']} {r['clients']} x {r['mode']} + {r['guard']}: {r['why']}")
    print("\n```json\n" + json.dumps(rows, indent=1, default=str) + "\n```")


if __name__ == "__main__":
    main()
