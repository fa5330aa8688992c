"""Chaos benchmark, hostile clients and a router restart: what 4 honest clients still get.

    .venv/bin/python tests/bench/chaos_hostile.py                  # about 10 minutes on 2 cores
    .venv/bin/python tests/bench/chaos_hostile.py --seconds 10     # quicker
    .venv/bin/python tests/bench/chaos_hostile.py --only router slowloris

Each pattern gets a server of its own in this process (``PlanningService`` on the embedded
default terrain with the shipped checkpoints and the defaults, its zenoh transport and its HTTP
adapter): a hostile client's work can outlive its phase (a 600 s job, a flight of an hour), and
must not reach the next pattern. On it, ``--seconds`` of the honest load alone (the baseline of
the same server) and then ``--seconds`` beside one hostile client. The honest load is
``chaos_server.Load``: 4 closed-loop zenoh clients, 3 sending ``ours`` plans, 1 expert plans with
2 s budgets. A probe asks health every 0.2 s over zenoh and over HTTP throughout. The hostile
client, one zenoh session (one client for the per-client limits) or one host over HTTP, runs in a
process of its own, as a hostile program would (in the server's, its threads would take the
server's interpreter lock from the honest plans: that measures the benchmark, not the server):

- **slow flights**: flights at the floors (0.5 m/s, 1 pose a second, a tenth of real time), as
  many as it is let fly, asking again whenever refused;
- **600 s expert jobs**: 6 threads asking expert plans with the largest budget, 600 s;
- **query flood**: 16 threads asking back to back: ``ours`` plans, health, and malformed plans;
- **plan flood**: 16 threads asking ``ours`` plans back to back, 16 in hand at once (what the
  policy threads' per-client cap, ``plans_per_client``, is for);
- **slowloris**: 200 HTTP connections that each send a request head a byte every 0.2 s
  (``bench_http_slowloris.slowloris``); the honest clients are then ``bench_http_slowloris``'s
  4 HTTP clients (health then an ``ours`` plan, a connection each), alone and beside it.

Then **router**: the server and the 4 clients reach each other only through a zenoh router
(``docker/zenoh_router.py``, the local router image's program, the compose file's command),
which is killed with SIGKILL under the load and started again on its port 3 s later: how long
until the clients plan again, whether health said ``router_connected: false`` meanwhile, and
whether any reply answered another request.

Targets (issue 37): honest p50 within 1.5x of the baseline, 0 honest requests lost, health
within 1 s throughout; after the router's restart planning within 10 s, and 0 wrong replies.
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import os
import signal
import subprocess
import sys
import threading
import time
import urllib.request
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))
os.environ.setdefault("MUJOCO_GL", "egl")

import bench_http_slowloris as slowloris_bench  # noqa: E402
from bench_server import pairs  # noqa: E402
from chaos_server import Load, Tally  # noqa: E402

PATTERNS = ("slow flights", "600 s expert jobs", "query flood", "plan flood", "slowloris", "router")
ROUTER_DOWN_S = 3.0


class HealthProbe:
    """Health every 0.2 s over zenoh and HTTP until :meth:`stop`: the slowest answer of each, and failures."""

    def __init__(self, endpoint: str, prefix: str, http_url: str | None) -> None:
        from server.client import NoeClient

        self.slowest = {"zenoh": 0.0, "http": 0.0}
        self.failed = {"zenoh": 0, "http": 0}
        self._stop = threading.Event()
        self._client = NoeClient(endpoint, prefix=prefix)
        asks = {"zenoh": lambda: self._client.health(timeout_s=5.0)}
        if http_url:
            asks["http"] = lambda: _get(f"{http_url}/healthz")
        self._threads = [threading.Thread(target=self._poll, args=(name, ask), daemon=True)
                         for name, ask in asks.items()]
        for thread in self._threads:
            thread.start()

    def _poll(self, name: str, ask) -> None:
        while not self._stop.wait(0.2):
            t0 = time.perf_counter()
            try:
                ask()
            except Exception:  # noqa: BLE001 (counted: a health that did not answer)
                self.failed[name] += 1
            self.slowest[name] = max(self.slowest[name], time.perf_counter() - t0)

    def stop(self) -> None:
        self._stop.set()
        for thread in self._threads:
            thread.join(10)
        self._client.close()


def _get(url: str) -> bytes:
    with urllib.request.urlopen(url, timeout=5.0) as response:
        return response.read()


# -- the hostile clients: each runs until ``stop`` is set, counting what it was answered ----------


def slow_flights(endpoint: str, prefix: str, emap, stop: threading.Event, got: dict) -> None:
    from server.client import NoeClient, ServerError
    from server.messages import FlightRequest, GoalPoint, StartPose

    rng = np.random.default_rng(7)
    with NoeClient(endpoint, prefix=prefix) as client:
        while not stop.is_set():
            start = rng.uniform(0.2, 0.6, 2) * emap.size_m
            goal = start + rng.uniform(60.0, 100.0, 2)  # ~110 m: 2,200 s of wall clock at the floors
            request = FlightRequest("ours", StartPose(*map(float, start)), GoalPoint(*map(float, goal)),
                                    speed_mps=0.5, rate_hz=1.0, time_scale=0.1)
            try:
                client.fly(request)
                got["flying"] = got.get("flying", 0) + 1
            except ServerError as exc:
                got[str(exc)[:60]] = got.get(str(exc)[:60], 0) + 1
                stop.wait(0.1)


def long_expert_jobs(endpoint: str, prefix: str, emap, stop: threading.Event, got: dict) -> None:
    import msgspec
    from chaos_server import expert_request

    from server.client import NoeClient, ServerError

    client = NoeClient(endpoint, prefix=prefix)

    def ask(seed: int) -> None:
        rng = np.random.default_rng(seed)
        while not stop.is_set():
            request = expert_request(rng, emap)
            try:
                client.plan(msgspec.structs.replace(request, timeout_s=600.0))
                got["answered"] = got.get("answered", 0) + 1
            except ServerError as exc:
                got[str(exc)[:60]] = got.get(str(exc)[:60], 0) + 1
                stop.wait(0.2)

    threads = [threading.Thread(target=ask, args=(seed,), daemon=True) for seed in range(6)]
    for thread in threads:
        thread.start()
    stop.wait()  # the jobs it holds end with the server


def query_flood(endpoint: str, prefix: str, emap, stop: threading.Event, got: dict, plans_only: bool = False) -> None:
    from server.client import NoeClient, ServerError
    from server.session import ZenohSettings

    client = NoeClient(endpoint, prefix=prefix)
    raw = ZenohSettings(mode="client", connect=(endpoint,)).open()
    plans = pairs(emap, 64, seed=11)
    lock = threading.Lock()

    def malformed() -> str:
        replies = list(raw.get(f"{prefix}/plan", payload=b'{"planner": "ours", "start": {"x": 1e400', timeout=5.0))
        return "refused (malformed)" if replies and replies[0].ok is None else "malformed: no error reply"

    def flood(i: int) -> None:
        k = i
        while not stop.is_set():
            try:
                if plans_only or i % 3 == 0:
                    client.plan(plans[k % len(plans)])
                    outcome = "plans answered"
                elif i % 3 == 1:
                    client.health(timeout_s=5.0)
                    outcome = "health answered"
                else:
                    outcome = malformed()
            except ServerError as exc:
                outcome = str(exc)[:60]
            with lock:
                got[outcome] = got.get(outcome, 0) + 1
            k += 16

    threads = [threading.Thread(target=flood, args=(i,), daemon=True) for i in range(16)]
    for thread in threads:
        thread.start()
    stop.wait()
    for thread in threads:
        thread.join(20)
    client.close()
    raw.close()


def plan_flood(endpoint: str, prefix: str, emap, stop: threading.Event, got: dict) -> None:
    query_flood(endpoint, prefix, emap, stop, got, plans_only=True)


HOSTILE = {"slow flights": slow_flights, "600 s expert jobs": long_expert_jobs, "query flood": query_flood,
           "plan flood": plan_flood}


def hostile_process(name: str, endpoint: str, prefix: str, ready, stop, results) -> None:
    """The hostile client ``name`` in a process of its own (spawned): what it got and the CPU seconds
    it used meanwhile (on one machine, taken from the server's cores), on ``results``."""
    from terrains import default_terrain

    emap = default_terrain()
    got: dict = {}
    ready.set()
    cpu0 = time.process_time()
    HOSTILE[name](endpoint, prefix, emap, stop, got)
    results.put((got, time.process_time() - cpu0))


class Hostile:
    """:func:`hostile_process` started, and its tally and CPU seconds once :meth:`stop` ends it."""

    def __init__(self, name: str, endpoint: str, prefix: str) -> None:
        context = mp.get_context("spawn")
        ready, self._stop, self._results = context.Event(), context.Event(), context.Queue()
        self._process = context.Process(target=hostile_process, daemon=True,
                                        args=(name, endpoint, prefix, ready, self._stop, self._results))
        self._process.start()
        if not ready.wait(120):
            raise SystemExit(f"the hostile client {name!r} did not start")

    def stop(self) -> tuple[dict, float]:
        self._stop.set()
        try:
            got = self._results.get(timeout=60)
        finally:
            self._process.join(10)
            if self._process.is_alive():
                self._process.kill()
        return got


# -- the patterns ---------------------------------------------------------------------------------


def serving(emap, policies, options=None):
    """A warmed-up service with its zenoh and HTTP transports: (service, zenoh server, http, endpoint, prefix)."""
    from server.http_transport import HttpServer
    from server.service import PlanningService
    from server.session import ZenohSettings, free_loopback_port
    from server.zenoh_transport import ZenohServer

    service = PlanningService(emap, policies=policies, prefix="noehostile", options=options)
    service.warm_up()
    endpoint = f"tcp/127.0.0.1:{free_loopback_port()}"
    zenoh = ZenohServer(service, ZenohSettings(listen=(endpoint,), prefix="noehostile"))
    expert = service.expert
    while len(expert.pids) < expert.workers:
        time.sleep(0.1)
    return service, zenoh, HttpServer(service, "127.0.0.1", 0), endpoint, "noehostile"


def zenoh_pattern(name: str, emap, policies, seconds: float, seed: int) -> dict:
    """Honest load alone, then beside the hostile client ``name``, on a server of its own."""
    service, zenoh, http, endpoint, prefix = serving(emap, policies)
    try:
        phases = {}
        hostile = None
        for phase in ("alone", "beside"):
            if phase == "beside":
                hostile = Hostile(name, endpoint, prefix)
                time.sleep(2.0)  # let it take what it can first
            probe = HealthProbe(endpoint, prefix, http.url)
            tally = Tally()
            load = Load(endpoint, prefix, emap, tally, seed)
            time.sleep(seconds)
            load.stop()
            probe.stop()
            phases[phase] = tally
        assert hostile is not None
        got, cpu_s = hostile.stop()
        return {"alone": phases["alone"], "beside": phases["beside"], "health": probe, "hostile": got,
                "hostile_cpu_s": cpu_s}
    finally:
        http.close()
        zenoh.close()
        service.close()


def slowloris_pattern(emap, policies, seconds: float) -> dict:
    """``bench_http_slowloris``'s phases (4 HTTP clients alone, then beside 200 slow connections)."""
    service, zenoh, http, endpoint, prefix = serving(emap, policies, slowloris_bench.four_hosts())
    try:
        alone = slowloris_bench.phase(http.url, http.port, seconds, 0)
        probe = HealthProbe(endpoint, prefix, http.url)
        beside = slowloris_bench.phase(http.url, http.port, seconds, 200)
        probe.stop()
        return {"alone": alone, "beside": beside, "health": probe,
                "hostile": {"slow connections closed by the server": beside["slow_closed"]}}
    finally:
        http.close()
        zenoh.close()
        service.close()


def start_router(endpoint: str) -> subprocess.Popen:
    """docker/zenoh_router.py with the compose file's router command, on ``endpoint``."""
    command = [sys.executable, str(ROOT / "docker" / "zenoh_router.py"), "--listen", endpoint,
               "--no-multicast-scouting"]
    router = subprocess.Popen(command, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    check = [sys.executable, str(ROOT / "docker" / "zenoh_router.py"), "--check", endpoint]
    while subprocess.run(check, capture_output=True, timeout=30).returncode != 0:
        if router.poll() is not None:
            raise SystemExit(f"the router exited with {router.returncode}")
        time.sleep(0.1)
    return router


def router_pattern(emap, policies, seconds: float, seed: int) -> dict:
    """The 4 clients and the server through a router killed with SIGKILL and restarted."""
    from server.service import PlanningService
    from server.session import ZenohSettings, free_loopback_port
    from server.zenoh_transport import ZenohServer

    endpoint, prefix = f"tcp/127.0.0.1:{free_loopback_port()}", "noerouter"
    router = start_router(endpoint)
    service = PlanningService(emap, policies=policies, prefix=prefix)
    service.warm_up()
    zenoh = ZenohServer(service, ZenohSettings(mode="client", connect=(endpoint,), prefix=prefix))
    states: list[tuple[float, bool | None]] = []
    watching = threading.Event()

    def watch() -> None:
        while not watching.wait(0.2):
            states.append((time.monotonic(), service.health().router_connected))

    watcher = threading.Thread(target=watch, daemon=True)
    watcher.start()
    try:
        tally = Tally()
        load = Load(endpoint, prefix, emap, tally, seed)
        time.sleep(seconds / 2)
        before = tally.ok
        router.send_signal(signal.SIGKILL)
        router.wait()
        killed = time.monotonic()
        time.sleep(ROUTER_DOWN_S)
        router = start_router(endpoint)
        restarted = time.monotonic()
        at_restart = tally.ok
        while tally.ok == at_restart and time.monotonic() - restarted < 60.0:
            time.sleep(0.05)
        resumed = time.monotonic() - restarted if tally.ok > at_restart else None
        time.sleep(seconds / 2)
        load.stop()
        watching.set()
        watcher.join(5)
        down = [t for t, connected in states if connected is False]
        return {"tally": tally, "ok_before": before, "resumed_s": resumed,
                "said_no_router_s": (down[0] - killed) if down else None,
                "no_router_for_s": (down[-1] - down[0]) if down else 0.0,
                "back_s": next((t - restarted for t, c in states if t > restarted and c), None)}
    finally:
        zenoh.close()
        service.close()
        router.kill()
        router.wait()


# -- the table ------------------------------------------------------------------------------------


def p50_ms(values: list[float]) -> str:
    return f"{1e3 * float(np.median(values)):.0f}" if values else "-"


def ratio(a: list[float], b: list[float]) -> str:
    return f"{np.median(b) / np.median(a):.2f}x" if a and b else "-"


def report(rows: dict, load_start, load_end, seconds: float) -> None:
    print(f"## noe chaos, hostile clients ({os.cpu_count()} cores, load average {load_start[0]:.1f} at "
          f"start, {load_end[0]:.1f} at end; {seconds:g} s a phase)\n")
    print("| pattern | honest answered alone / beside | lost | errors | wrong | ours p50 ms alone / beside "
          "| ratio | expert p50 ms alone / beside | health max ms zenoh / HTTP, beside (failed) | the hostile client got |")
    print("| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | --- |")
    for name, row in rows.items():
        if name == "router":
            continue
        probe = row["health"]
        health = (f"{1e3 * probe.slowest['zenoh']:.0f} / {1e3 * probe.slowest['http']:.0f} "
                  f"({probe.failed['zenoh'] + probe.failed['http']})")
        hostile = ", ".join(f"{count} x {what}" for what, count in sorted(row["hostile"].items(), key=lambda x: -x[1]))
        if "hostile_cpu_s" in row:
            hostile += f"; its process used {row['hostile_cpu_s']:.1f} CPU s"
        if name == "slowloris":
            a, b = row["alone"], row["beside"]
            print(f"| slowloris (4 HTTP clients) | {a['requests']} / {b['requests']} | {b['lost']} | - | - | "
                  f"{a['plan_p50_ms']:.0f} / {b['plan_p50_ms']:.0f} | {b['plan_p50_ms'] / a['plan_p50_ms']:.2f}x "
                  f"| - | {health} | {hostile} |")
            continue
        a, b = row["alone"], row["beside"]
        errors = sum(b.errors.values()) + b.internal
        print(f"| {name} | {a.ok} / {b.ok} | {b.lost} | {errors} | {b.wrong} | {p50_ms(a.policy_s)} / "
              f"{p50_ms(b.policy_s)} | {ratio(a.policy_s, b.policy_s)} | {p50_ms(a.expert_s)} / {p50_ms(b.expert_s)} "
              f"| {health} | {hostile} |")
    for name, row in rows.items():
        if name not in ("router", "slowloris"):
            for message, count in row["beside"].errors.most_common(4):
                print(f"- {name}, honest: {count} x {message}")
    if "router" in rows:
        r = rows["router"]
        t = r["tally"]

        def s(x: float | None) -> str:
            return "never" if x is None else f"{x:.1f} s"

        print(f"\n| router killed (SIGKILL), restarted {ROUTER_DOWN_S:g} s later, 4 clients | answered | unanswered "
              "| errors | wrong | planning again after the restart | health said no router after the kill, for "
              "| router_connected again after the restart |")
        print("| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: |")
        print(f"| through docker/zenoh_router.py | {t.ok} | {t.lost} | {sum(t.errors.values()) + t.internal} | "
              f"{t.wrong} | {s(r['resumed_s'])} | {s(r['said_no_router_s'])}, {r['no_router_for_s']:.1f} s | "
              f"{s(r['back_s'])} |")
        for message, count in t.errors.most_common(4):
            print(f"- router, honest: {count} x {message}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--seconds", type=float, default=30.0, help="honest load per phase (default 30)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--only", nargs="+", choices=[p.split()[0] for p in PATTERNS], default=None,
                        help="run only these patterns (by their first word)")
    args = parser.parse_args()

    from server.service import SHIPPED_CHECKPOINTS
    from terrains import default_terrain

    load_start = os.getloadavg()
    emap = default_terrain()
    policies = {name: SHIPPED_CHECKPOINTS / f"{name}.pt" for name in ("bc", "ours")}
    rows: dict = {}
    for name in PATTERNS:
        if args.only and name.split()[0] not in args.only:
            continue
        if name in HOSTILE:
            rows[name] = zenoh_pattern(name, emap, policies, args.seconds, args.seed)
        elif name == "slowloris":
            rows[name] = slowloris_pattern(emap, policies, args.seconds)
        else:
            rows[name] = router_pattern(emap, policies, args.seconds, args.seed)
        print(f"{name}: done (load average {os.getloadavg()[0]:.1f})", file=sys.stderr, flush=True)
    report(rows, load_start, os.getloadavg(), args.seconds)


if __name__ == "__main__":
    main()
