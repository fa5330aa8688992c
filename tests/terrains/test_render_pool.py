"""The render pool: the single renderer's images pixel for pixel, from many threads at once; a
renderer that dies fails only its job and is replaced; shutdown and a dead parent leave no process."""

from __future__ import annotations

import concurrent.futures as cf
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from terrains import ElevationMap, NoeError
from terrains.camera import CameraConfig, quaternion_from_euler
from terrains.render_pool import RenderError, RenderPool, RenderTimeout, SerialRenderer, make_renderer
from terrains.rendering import CameraImages, TerrainRenderer

CAMERA = CameraConfig(width=48, height=32, fov_deg=70.0, max_depth_m=400.0)
LOD_PIXELS = 2.5  # not the default: the pool must pass its level of detail on


def poses(emap: ElevationMap, n: int, seed: int = 0) -> list[tuple[np.ndarray, np.ndarray]]:
    rng = np.random.default_rng(seed)
    xy = rng.uniform(10.0, 110.0, (n, 2))
    return [(np.array([x, y, float(emap.elevation(x, y)) + rng.uniform(4.0, 20.0)]),
             quaternion_from_euler(rng.uniform(-0.2, 0.2), rng.uniform(-0.3, 0.1), rng.uniform(-np.pi, np.pi)))
            for x, y in xy]


def same(a: CameraImages, b: CameraImages) -> bool:
    return (np.array_equal(a.rgb_forward, b.rgb_forward) and np.array_equal(a.rgb_tilted, b.rgb_tilted)
            and np.array_equal(a.depth_m, b.depth_m))


def alive(pid: int) -> bool:
    """Running, or still exiting: a zombie leader whose other threads are gone is not alive."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            state = f.read().split(")")[-1].split()[0]
        threads = len(os.listdir(f"/proc/{pid}/task"))
    except FileNotFoundError:
        return False
    return state != "Z" or threads > 1


def wait_until(condition, timeout_s: float = 30.0) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if condition():
            return True
        time.sleep(0.05)
    return False


@pytest.fixture(scope="module")
def reference(small_terrain: ElevationMap) -> list[CameraImages]:
    with TerrainRenderer(small_terrain, CAMERA, lod_pixels=LOD_PIXELS) as renderer:
        return [renderer.render(p, q) for p, q in poses(small_terrain, 12)]


@pytest.fixture(scope="module")
def pool(small_terrain: ElevationMap):
    with RenderPool(small_terrain, CAMERA, lod_pixels=LOD_PIXELS, workers=2) as p:
        yield p


def test_images_equal_the_single_renderer_pixel_for_pixel(pool: RenderPool, small_terrain: ElevationMap,
                                                         reference: list[CameraImages]) -> None:
    assert len(pool.pids) == 2 and os.getpid() not in pool.pids
    for (p, q), expected in zip(poses(small_terrain, 12), reference, strict=True):
        assert same(pool.render(p, q), expected)


def test_llvmpipe_threads_change_the_processes_not_the_pixels(pool: RenderPool, small_terrain: ElevationMap,
                                                              reference: list[CameraImages]) -> None:
    """By default a renderer draws in its own thread (``LP_NUM_THREADS=0``); with llvmpipe's own
    rasteriser threads the process has more threads and the images stay the same."""
    assert pool.render_threads == 0
    (p, q), expected = poses(small_terrain, 12)[0], reference[0]
    with RenderPool(small_terrain, CAMERA, lod_pixels=LOD_PIXELS, workers=1, render_threads=3) as threaded:
        assert same(threaded.render(p, q), expected)
        (pid,) = threaded.pids
        threads_of = len(os.listdir(f"/proc/{pid}/task"))
    own = len(os.listdir(f"/proc/{pool.pids[0]}/task"))
    assert threads_of >= own + 3, (threads_of, own)
    with pytest.raises(NoeError, match="render_threads must be None or a non-negative integer"):
        RenderPool(small_terrain, CAMERA, workers=1, render_threads=-1)


def test_many_threads_at_once_get_their_own_images(pool: RenderPool, small_terrain: ElevationMap,
                                                  reference: list[CameraImages]) -> None:
    jobs = poses(small_terrain, 12) * 4
    with cf.ThreadPoolExecutor(6) as threads:
        images = list(threads.map(lambda pose: pool.render(*pose), jobs))
    assert all(same(got, expected) for got, expected in zip(images, reference * 4, strict=True))


def test_a_bad_pose_is_the_callers_error_and_the_renderer_lives_on(pool: RenderPool) -> None:
    pids = pool.pids
    with pytest.raises(NoeError, match="camera pose must be finite") as info:
        pool.render(np.array([np.nan, 1.0, 2.0]), np.array([1.0, 0.0, 0.0, 0.0]))
    assert not isinstance(info.value, RenderError)
    assert pool.pids == pids


def test_serial_renderer_is_the_same_renderer(small_terrain: ElevationMap, reference: list[CameraImages]) -> None:
    renderer = make_renderer(small_terrain, CAMERA, lod_pixels=LOD_PIXELS, workers=0)
    assert isinstance(renderer, SerialRenderer)
    p, q = poses(small_terrain, 12)[0]
    assert same(renderer.render(p, q), reference[0])


def test_a_renderer_that_dies_mid_render_fails_that_job_and_the_spare_takes_its_place(small_terrain: ElevationMap,
                                                                        reference: list[CameraImages]) -> None:
    p, q = poses(small_terrain, 12)[0]
    with RenderPool(small_terrain, CAMERA, lod_pixels=LOD_PIXELS, workers=1) as pool:
        (pid,) = pool.pids
        assert wait_until(lambda: len(pool.spare_pids) == 1)
        (spare,) = pool.spare_pids
        os.kill(pid, signal.SIGSTOP)  # frozen: the job below is surely in its hands when it dies
        failure: list[BaseException] = []
        thread = threading.Thread(target=lambda: _catch(failure, pool.render, p, q))
        thread.start()
        time.sleep(0.5)
        os.kill(pid, signal.SIGKILL)
        thread.join(30)
        assert len(failure) == 1 and isinstance(failure[0], RenderError)
        assert f"renderer process {pid} died while rendering (killed by SIGKILL)" in str(failure[0])
        assert pool.pids == [spare]  # the spare took its place at once
        assert same(pool.render(p, q), reference[0])  # and serves the next job
        assert pool.restarts == 1
        assert wait_until(lambda: len(pool.spare_pids) == 1 and pool.spare_pids != [spare]), "no new spare"
        (second_spare,) = pool.spare_pids
        os.kill(spare, signal.SIGKILL)  # dead while idle: replaced without failing anybody
        assert wait_until(lambda: pool.pids == [second_spare])
        assert not alive(spare)
        assert same(pool.render(p, q), reference[0])
        assert pool.restarts == 2


def test_close_fails_waiting_jobs_and_leaves_no_process(small_terrain: ElevationMap) -> None:
    p, q = poses(small_terrain, 12)[0]
    pool = RenderPool(small_terrain, CAMERA, workers=2)
    assert wait_until(lambda: len(pool.spare_pids) == 1)
    pids, spares = pool.pids, pool.spare_pids
    for pid in pids:
        os.kill(pid, signal.SIGSTOP)
    failures: list[BaseException] = []
    threads = [threading.Thread(target=lambda: _catch(failures, pool.render, p, q)) for _ in range(3)]
    for t in threads:
        t.start()
    time.sleep(0.5)  # two jobs in a frozen renderer's hands, one waiting in line
    started = time.monotonic()
    pool.close()
    for t in threads:
        t.join(30)
    assert time.monotonic() - started < 15
    assert len(failures) == 3 and all("shut down" in str(f) for f in failures), failures
    assert not any(alive(pid) for pid in pids + spares)
    with pytest.raises(RenderError, match="shut down"):
        pool.render(p, q)


def test_renderers_and_spares_exit_when_their_parent_dies(tmp_path: Path) -> None:
    script = tmp_path / "parent.py"
    script.write_text(
        "import os, signal, time\n"
        "import numpy as np\n"
        "from terrains import ElevationMap\n"
        "from terrains.camera import CameraConfig\n"
        "from terrains.render_pool import RenderPool\n"
        "if __name__ == '__main__':\n"
        "    pool = RenderPool(ElevationMap(np.zeros((33, 33), np.float32), 1.0), CameraConfig(16, 16), workers=2)\n"
        "    while not pool.spare_pids:\n"
        "        time.sleep(0.05)\n"
        "    print(*pool.pids, *pool.spare_pids, flush=True)\n"
        "    os.kill(os.getpid(), signal.SIGKILL)\n")
    result = subprocess.run([sys.executable, str(script)], capture_output=True, text=True, timeout=300,
                            env={**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[2])})
    assert result.returncode == -signal.SIGKILL, result.stderr
    pids = [int(pid) for pid in result.stdout.split()]
    assert len(pids) == 3
    assert wait_until(lambda: not any(alive(pid) for pid in pids)), "renderer processes outlived their parent"


def _catch(into: list[BaseException], call, *args) -> None:
    try:
        call(*args)
    except BaseException as exc:  # noqa: BLE001 (the test inspects it)
        into.append(exc)


def test_a_job_waits_in_line_no_longer_than_its_timeout(small_terrain: ElevationMap) -> None:
    p, q = poses(small_terrain, 12)[0]
    with RenderPool(small_terrain, CAMERA, workers=1) as pool:
        (pid,) = pool.pids
        os.kill(pid, signal.SIGSTOP)  # its one renderer stays busy with the first job
        threading.Thread(target=lambda: _catch([], pool.render, p, q), daemon=True).start()
        time.sleep(0.5)
        started = time.monotonic()
        with pytest.raises(RenderTimeout, match="no renderer was free within the time left"):
            pool.render(p, q, timeout_s=0.5)
        assert 0.45 < time.monotonic() - started < 5
