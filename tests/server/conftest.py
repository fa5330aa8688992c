"""Server fixtures: untrained but real ``lite`` checkpoints, a service on the small terrain, and a
zenoh server on a free loopback port per test module."""

from __future__ import annotations

from pathlib import Path

import pytest

from models.config import PRESETS
from models.policy.checkpoint import save_untrained_checkpoint
from terrains import ElevationMap, terrain_id


@pytest.fixture(scope="session")
def checkpoints(tmp_path_factory: pytest.TempPathFactory, small_terrain: ElevationMap) -> dict[str, Path]:
    import torch

    root = tmp_path_factory.mktemp("checkpoints")
    torch.manual_seed(0)  # the same untrained weights every run, so the tests fly the same paths
    return {m: save_untrained_checkpoint(root / f"{m}.pt", PRESETS["lite"], m, terrain_id(small_terrain))
            for m in ("bc", "ours")}


@pytest.fixture(scope="module")
def service(small_terrain: ElevationMap, checkpoints: dict[str, Path]):
    from server.service import PlanningService
    from server.session import ServiceOptions

    # the per-client query rate has its own tests (test_query_rate.py); here one client sends the fuzz's
    # hundreds of cases, and the features under test are not the rate
    options = ServiceOptions(policy_workers=2, queries_per_client_s=1e6)
    with PlanningService(small_terrain, policies=checkpoints, options=options) as svc:
        yield svc


@pytest.fixture(scope="module")
def zenoh_server(service, listening):
    from server.session import ZenohSettings
    from server.zenoh_transport import ZenohServer

    server, server.endpoint = listening(lambda e: ZenohServer(service, ZenohSettings(listen=(e,), prefix="noetest")))
    yield server
    server.close()


@pytest.fixture()
def client(zenoh_server):
    from server.client import NoeClient

    with NoeClient(zenoh_server.endpoint, prefix="noetest") as c:
        yield c
