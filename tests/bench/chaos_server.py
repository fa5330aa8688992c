"""Chaos benchmark: worker processes killed with SIGKILL, idle and under load; what it costs.

    .venv/bin/python tests/bench/chaos_server.py                 # about 2 minutes on 2 cores
    .venv/bin/python tests/bench/chaos_server.py --seconds 5     # quicker

A planning server on the embedded default terrain with the shipped checkpoints and the defaults
(one expert worker, one renderer process per core), with its zenoh transport, runs in this
process, so that the pools' own handles say when they are whole again; the clients are zenoh
``NoeClient`` sessions on threads. Load: 4 closed-loop clients, 3 sending ``ours`` plans (one plan,
unguarded, random pairs 50-100 m apart in the unseen part) and 1 sending expert plans (2 s
budgets). Scenarios, one after the other:

1. **baseline**: the load, no fault;
2. **renderer, idle**: one renderer process killed with no request in flight, then one plan;
3. **expert, idle**: the expert worker killed between requests, then one expert plan;
4. **renderer, under load**: one renderer killed while the load runs;
5. **expert, under load**: the expert worker killed under its job while the load runs.

Per scenario: requests answered, errors (a 4xx/5xx reply, by message), internal errors, lost (no
reply at all), p50 of the policy plans, and the time from the kill until the pool has all its
processes ready again. Targets (issue 37): 0 lost, 0 internal errors, 0 errors, every pool whole
within 5 s. ``uptime``'s load average is printed at the start and end: the machine is shared.
"""

from __future__ import annotations

import argparse
import collections
import os
import signal
import sys
import threading
import time
import uuid
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))
os.environ.setdefault("MUJOCO_GL", "egl")

from bench_server import pairs  # noqa: E402

EXPERT_BUDGET_S = 2.0


@dataclass
class Tally:
    """What the clients got in one scenario."""

    ok: int = 0
    errors: collections.Counter = field(default_factory=collections.Counter)
    internal: int = 0
    lost: int = 0
    wrong: int = 0
    """Replies to another request than the one sent (their ``request_id`` or planner differs)."""
    policy_s: list[float] = field(default_factory=list)
    expert_s: list[float] = field(default_factory=list)
    lock: threading.Lock = field(default_factory=threading.Lock)

    def record(self, planner: str, outcome: str, seconds: float) -> None:
        with self.lock:
            if outcome == "ok":
                self.ok += 1
                (self.expert_s if planner == "expert" else self.policy_s).append(seconds)
            elif outcome == "wrong":
                self.wrong += 1
            elif outcome.startswith("no planning server answered") or "no reply within" in outcome:
                self.lost += 1
            elif "internal error" in outcome:
                self.internal += 1
            else:
                self.errors[outcome[:90]] += 1


def ask(client, request, tally: Tally) -> str:
    """Send ``request`` under a fresh id, record what came back, and return the outcome."""
    import msgspec

    from server.client import ServerError

    request = msgspec.structs.replace(request, request_id=uuid.uuid4().hex)
    t0 = time.perf_counter()
    try:
        reply = client.plan(request)
        outcome = "ok" if (reply.request_id, reply.planner) == (request.request_id, request.planner) else "wrong"
    except ServerError as exc:
        outcome = str(exc)
    tally.record(request.planner, outcome, time.perf_counter() - t0)
    return outcome


def expert_request(rng: np.random.Generator, emap):
    from server.messages import GoalPoint, PlanRequest, StartPose

    sx, sy = emap.size_m
    start = rng.uniform(0.2, 0.4, 2) * (sx, sy)
    goal = start + rng.uniform(60.0, 120.0, 2)
    return PlanRequest("expert", StartPose(*map(float, start)), GoalPoint(*map(float, goal)),
                       timeout_s=EXPERT_BUDGET_S, seed=int(rng.integers(1 << 30)))


class Load:
    """4 closed-loop clients until :meth:`stop`: 3 policy, 1 expert."""

    def __init__(self, endpoint: str, prefix: str, emap, tally: Tally, seed: int) -> None:
        from server.client import NoeClient

        self._stop = threading.Event()
        self._clients = [NoeClient(endpoint, prefix=prefix) for _ in range(4)]
        policy = pairs(emap, 400, seed=seed)
        rng = np.random.default_rng(seed)

        def run(i: int) -> None:
            k = i
            while not self._stop.is_set():
                request = expert_request(rng, emap) if i == 3 else policy[k % len(policy)]
                if ask(self._clients[i], request, tally) != "ok":
                    self._stop.wait(0.2)  # no server reached (a router restarting): no busy loop
                k += 3

        self._threads = [threading.Thread(target=run, args=(i,), daemon=True) for i in range(4)]
        for thread in self._threads:
            thread.start()

    def stop(self) -> None:
        self._stop.set()
        for thread in self._threads:
            thread.join(60)
        for client in self._clients:
            client.close()


def whole_after(kill_at: float, is_whole, pool, timeout_s: float = 120.0) -> tuple[float | None, float | None]:
    """Seconds from ``kill_at`` until ``is_whole()``, and until ``pool`` has its spares again; None
    where not within ``timeout_s``."""
    whole = spares = None
    while time.monotonic() - kill_at < timeout_s and (whole is None or spares is None):
        if whole is None and is_whole():
            whole = time.monotonic() - kill_at
        if whole is not None and spares is None and len(pool.spare_pids) == pool.spares:
            spares = time.monotonic() - kill_at
        time.sleep(0.01)
    return whole, spares


def wait_until(predicate, timeout_s: float = 60.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not predicate():
        if time.monotonic() > deadline:
            raise SystemExit("gave up waiting (the pool never got busy)")
        time.sleep(0.005)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--seconds", type=float, default=15.0, help="load per scenario under load")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()

    from server.client import NoeClient
    from server.service import SHIPPED_CHECKPOINTS, PlanningService
    from server.session import ZenohSettings, free_loopback_port
    from server.zenoh_transport import ZenohServer
    from terrains import default_terrain

    load_start = os.getloadavg()
    emap = default_terrain()
    policies = {name: SHIPPED_CHECKPOINTS / f"{name}.pt" for name in ("bc", "ours")}
    endpoint, prefix = f"tcp/127.0.0.1:{free_loopback_port()}", "noechaos"
    rows = []
    with PlanningService(emap, policies=policies, prefix=prefix) as service:
        service.warm_up()
        server = ZenohServer(service, ZenohSettings(listen=(endpoint,), prefix=prefix))
        expert, (renderer,) = service.expert, service.runner.renderers.values()
        wait_until(lambda: len(expert.pids) == expert.workers and len(expert.spare_pids) == expert.spares, 300.0)
        wait_until(lambda: len(renderer.spare_pids) == renderer.spares, 300.0)

        def renderers_whole(killed: int) -> bool:
            return len(renderer.pids) == renderer.workers and killed not in renderer.pids

        def expert_whole(killed: int) -> bool:
            return len(expert.pids) == expert.workers and killed not in expert.pids

        try:
            with NoeClient(endpoint, prefix=prefix) as probe:
                spare_ready: list[bool] = []

                def under_load(name: str, kill) -> None:
                    tally = Tally()
                    load = Load(endpoint, prefix, emap, tally, args.seed)
                    time.sleep(args.seconds / 3)
                    whole = kill() if kill else (None, None)
                    time.sleep(2 * args.seconds / 3)
                    load.stop()
                    rows.append((name, tally, whole))

                def idle(name: str, kill, then) -> None:
                    tally = Tally()
                    whole = kill()
                    ask(probe, then, tally)
                    rows.append((name, tally, whole))

                def kill_renderer(busy: bool):
                    if busy:
                        wait_until(lambda: renderer.busy >= 1)
                    pid = renderer.pids[0]
                    spare_ready.append(bool(renderer.spare_pids))
                    os.kill(pid, signal.SIGKILL)
                    return whole_after(time.monotonic(), lambda: renderers_whole(pid), renderer)

                def kill_expert(busy: bool):
                    if busy:
                        wait_until(lambda: expert.busy == 1)
                    (pid,) = expert.pids
                    spare_ready.append(bool(expert.spare_pids))
                    os.kill(pid, signal.SIGKILL)
                    return whole_after(time.monotonic(), lambda: expert_whole(pid), expert)

                rng = np.random.default_rng(args.seed)
                under_load("baseline: no fault", None)
                idle("renderer killed, idle", lambda: kill_renderer(False), pairs(emap, 1, seed=args.seed + 1)[0])
                idle("expert worker killed, idle", lambda: kill_expert(False), expert_request(rng, emap))
                under_load("renderer killed, 4 clients", lambda: kill_renderer(True))
                under_load("expert worker killed under its job, 4 clients", lambda: kill_expert(True))
        finally:
            server.close()
    load_end = os.getloadavg()
    report(rows, load_start, load_end, args.seconds)
    print(f"\na spare was ready at each kill, in order: {', '.join('yes' if r else 'no' for r in spare_ready)}")


def report(rows, load_start, load_end, seconds: float) -> None:
    print(f"## noe chaos ({os.cpu_count()} cores, load average {load_start[0]:.1f} at start, "
          f"{load_end[0]:.1f} at end; {seconds:g} s per loaded scenario)\n")
    print("| scenario | answered | errors | internal errors | lost | wrong | policy p50 ms | pool whole after s "
          "| spare ready again after s |")
    print("| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |")
    for name, tally, (whole, spare) in rows:
        p50 = f"{1e3 * float(np.median(tally.policy_s)):.0f}" if tally.policy_s else "-"
        whole_s, spare_s = ("-" if "killed" not in name else ("never" if t is None else f"{t:.2f}")
                            for t in (whole, spare))
        print(f"| {name} | {tally.ok} | {sum(tally.errors.values())} | {tally.internal} | {tally.lost} | "
              f"{tally.wrong} | {p50} | {whole_s} | {spare_s} |")
    for name, tally, _ in rows:
        for message, count in tally.errors.most_common(5):
            print(f"- {name}: {count} x {message}")


if __name__ == "__main__":
    main()
