"""Shared fixtures: small real terrains, so each test runs in seconds on 2 cores."""

from __future__ import annotations

import importlib.util
import os
import sys
from collections.abc import Callable, Iterator
from pathlib import Path
from types import ModuleType
from typing import Any

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np
import pytest

import models.policy.network  # noqa: F401  (first: keeps triton out before any test makes a MuJoCo EGL context)
from server.session import ZenohSettings, free_loopback_port
from terrains import ElevationMap, NoeError


def hills(size_m: float = 120.0, resolution_m: float = 1.0) -> ElevationMap:
    """A small analytic terrain: three Gaussian hills and a ridge over a gentle slope."""
    n = int(round(size_m / resolution_m)) + 1
    x = np.arange(n) * resolution_m
    X, Y = np.meshgrid(x, x)
    z = 0.02 * X
    for cx, cy, h, s in ((0.3, 0.4, 25.0, 0.12), (0.7, 0.7, 30.0, 0.10), (0.6, 0.2, 18.0, 0.08)):
        z = z + h * np.exp(-((X - cx * size_m) ** 2 + (Y - cy * size_m) ** 2) / (2 * (s * size_m) ** 2))
    return ElevationMap(z.astype(np.float32), resolution_m)


@pytest.fixture(scope="session")
def small_terrain() -> ElevationMap:
    """120 m x 120 m of hills at 1 m: big enough for a weaving path, small enough to be fast."""
    return hills()


@pytest.fixture(scope="session")
def flat_terrain() -> ElevationMap:
    """100 m x 100 m of flat ground at z = 10 m, where the optimal path is known."""
    return ElevationMap(np.full((101, 101), 10.0, dtype=np.float32), 1.0)


@pytest.fixture(scope="session")
def free_port() -> Callable[[], int]:
    """Call it for a free loopback port (:func:`server.session.free_loopback_port`)."""
    return free_loopback_port


@pytest.fixture
def torchless_env(tmp_path_factory: pytest.TempPathFactory) -> dict[str, str]:
    """The environment of a subprocess in which ``import torch`` fails as on an install without it:
    a ``torch`` package that raises, first on ``PYTHONPATH``, then this checkout (spawned children too)."""
    block = tmp_path_factory.mktemp("no-torch")
    (block / "torch").mkdir()
    (block / "torch" / "__init__.py").write_text('raise ImportError("torch is not installed here")\n')
    repo = Path(__file__).resolve().parents[1]
    return {**os.environ, "PYTHONPATH": os.pathsep.join([str(block), str(repo)]), "MUJOCO_GL": "egl"}


def listening_on_free_port(open_at: Callable[[str], Any], tries: int = 3) -> tuple[Any, str]:
    """``(open_at(endpoint), endpoint)`` for an in-process zenoh listener on a free loopback port. A
    port free when drawn can be taken before zenoh binds it ("Address already in use", seen in CI
    twice): it is drawn again, ``tries`` times in all."""
    endpoint = f"tcp/127.0.0.1:{free_loopback_port()}"
    try:
        return open_at(endpoint), endpoint
    except NoeError as exc:
        if tries <= 1 or "Address already in use" not in str(exc):
            raise
    return listening_on_free_port(open_at, tries - 1)


def load_bench_module(name: str) -> ModuleType:
    """The script ``tests/bench/<name>.py`` imported as a module (the bench folder is no package)."""
    spec = importlib.util.spec_from_file_location(name, Path(__file__).resolve().parent / "bench" / f"{name}.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module  # its dataclasses look their module up
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope="session")
def bench_module() -> Callable[[str], ModuleType]:
    """Call it with a bench script's name (:func:`load_bench_module`)."""
    return load_bench_module


@pytest.fixture(scope="session")
def listening() -> Callable[[Callable[[str], Any]], tuple[Any, str]]:
    """Call it with ``open_at(endpoint)`` (:func:`listening_on_free_port`)."""
    return listening_on_free_port


@pytest.fixture
def router() -> Iterator[str]:
    """A zenoh router on a free loopback port (the compose file's ``router`` service); its endpoint."""
    session, endpoint = listening_on_free_port(lambda e: ZenohSettings(mode="router", listen=(e,)).open())
    yield endpoint
    session.close()
