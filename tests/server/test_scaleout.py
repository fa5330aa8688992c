"""Two real ``noe serve`` processes behind one zenoh router share the load of ``noe/plan``:
each request is answered once, both answer a share, and a server that leaves drops out of the pool."""

from __future__ import annotations

import collections
import concurrent.futures as cf
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from server.client import NoeClient
from server.messages import GoalPoint, PlanRequest, StartPose
from terrains import ElevationMap, save_terrain

PREFIX = "noescale"
REQUEST = PlanRequest("ours", StartPose(30.0, 30.0), GoalPoint(80.0, 70.0))


@pytest.fixture
def two_servers(router: str, small_terrain: ElevationMap, checkpoints: dict[str, Path],
                tmp_path: Path) -> Iterator[list[subprocess.Popen]]:
    terrain = save_terrain(small_terrain, tmp_path / "t.npz")
    command = [sys.executable, "-m", "noe", "serve", "--terrain", str(terrain), "--mode", "client",
               "--connect", router, "--prefix", PREFIX, "--http-port", "0", "--policy-workers", "1",
               "--bc", str(checkpoints["bc"]), "--ours", str(checkpoints["ours"])]
    servers = [subprocess.Popen(command, stdout=(tmp_path / f"s{i}.log").open("wb"), stderr=subprocess.STDOUT)
               for i in range(2)]
    yield servers
    for proc in servers:
        if proc.poll() is None:
            proc.send_signal(signal.SIGTERM)
            try:
                proc.wait(timeout=20)
            except subprocess.TimeoutExpired:
                proc.kill()


def wait_for(condition, what: str, servers: list[subprocess.Popen], limit_s: float = 120.0) -> None:
    deadline = time.monotonic() + limit_s
    while not condition():
        assert time.monotonic() < deadline, f"timed out waiting for {what}"
        assert all(p.poll() is None for p in servers), "a server exited"
        time.sleep(0.3)


def test_two_servers_share_the_plans_and_answer_each_once(router: str, two_servers: list[subprocess.Popen]) -> None:
    with NoeClient(router, prefix=PREFIX) as client:
        wait_for(lambda: len(client.servers()) == 2 and len(client.pool.live()) == 2, "two servers", two_servers)
        ids = {health.server_id for health in client.servers()}
        assert len(ids) == 2 and ids == set(client.pool.live())

        with cf.ThreadPoolExecutor(4) as pool:
            replies = list(pool.map(lambda _: client.plan(REQUEST), range(16)))
        shares = collections.Counter(reply.server_id for reply in replies)
        assert set(shares) == ids, shares
        assert min(shares.values()) >= 4, f"the load is spread: {shares}"

        # any zenoh client on the shared key, with zenoh's default target, gets exactly one answer
        import zenoh

        raw = client._session.get(f"{PREFIX}/plan", payload=REQUEST.to_json(), timeout=60,
                                  consolidation=zenoh.ConsolidationMode.NONE)
        assert len([r for r in raw if r.ok is not None]) == 1

        leaving = two_servers[0]
        leaving.send_signal(signal.SIGTERM)
        assert leaving.wait(timeout=30) == 0
        wait_for(lambda: len(client.pool.live()) == 1, "the pool to drop the stopped server", two_servers[1:])
        survivors = {client.plan(REQUEST).server_id for _ in range(4)}
        assert survivors == set(client.pool.live())
