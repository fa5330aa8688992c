"""Samples, labels and the collected dataset: the paper's formulas, resume, end to end."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch

import noe
from models.config import DataConfig, NoeConfig, preset
from models.data.collect import collect, draw_pair
from models.data.dataset import NoeDataset
from models.data.samples import sample_from_path, sample_indices, samples_of_path
from terrains import ElevationMap, NoeError, TerrainSplit, generate_terrain, save_terrain
from terrains.camera import CameraConfig, quaternion_from_euler, world_to_yaw_frame, yaw_frame_to_world
from terrains.polyline import arc_length

DATA = DataConfig()
"""The paper's d = 10 m, H = 750, N_T = 10, h_const = 100."""
STEP = 0.15


def straight_path(length_m: float, yaw: float, climb: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """A hand-made expert path: 0.15 m steps from (5, 7, 20) along ``yaw``, climbing ``climb`` m per m."""
    s = np.arange(0.0, length_m + 1e-9, STEP)
    positions = np.stack([5 + s * np.cos(yaw), 7 + s * np.sin(yaw), 20 + climb * s], axis=-1)
    pitch = np.arctan(climb)
    quats = np.tile(quaternion_from_euler(0.0, pitch, yaw), (len(s), 1))
    return positions, quats


def test_samples_sit_every_d_metres():
    positions, _ = straight_path(100.0, 0.3)
    indices = sample_indices(positions, DATA.spacing_m)
    s = arc_length(positions)
    assert s[-1] == pytest.approx(99.9)  # 666 steps of 0.15 m
    np.testing.assert_allclose(s[indices], np.arange(0.0, 99.9, 10.0), atol=STEP)
    assert np.all(s[indices] >= np.arange(0.0, 99.9, 10.0) - 1e-9)


def test_dense_samples_keep_the_labels_d_apart_and_contain_the_sparse_ones():
    positions, quats = straight_path(200.0, 0.3)
    sparse = samples_of_path(positions, quats, DATA)
    dense = samples_of_path(positions, quats, replace(DATA, sample_step_m=2.5))
    assert len(dense) == 80 and len(sparse) == 20  # starts at 0, 2.5, ..., 197.5 m of 199.95 m
    assert [s.index for s in dense[::4]] == [s.index for s in sparse]  # every fourth is a paper sample
    for s in dense[:40]:  # 100 m or more from the end, the labels are 10 m apart straight ahead
        np.testing.assert_allclose(np.diff(s.label[:, 0]), 10.0, atol=1e-6)
    with pytest.raises(NoeError, match="sample_step_m"):
        DataConfig(sample_step_m=0.0)


def test_heading_and_labels_follow_the_paper_on_a_hand_made_path():
    yaw = np.pi / 2  # flying north: the yaw frame's x is world +y
    positions, quats = straight_path(150.0, yaw, climb=0.05)
    t = 100  # 15 m along
    sample = sample_from_path(positions, quats, t, DATA)
    # h_t = (p[t + H] - p[t]) / h_const with H = 750 raw steps = 112.5 m, in the yaw frame.
    expected_world = positions[t + 750] - positions[t]
    np.testing.assert_allclose(sample.heading, world_to_yaw_frame(expected_world, np.zeros(3), yaw) / 100.0, atol=1e-9)
    np.testing.assert_allclose(sample.heading, [1.125, 0.0, 0.05 * 1.125], atol=1e-6)
    # Labels: the N_T = 10 positions at arc length s_t + k d, k = 1..10 (10, 20, ... 100 m of climbing path).
    ahead = 10.0 * np.arange(1, 11) / np.hypot(1.0, 0.05)
    np.testing.assert_allclose(sample.label[:, 0], ahead, atol=1e-6)
    np.testing.assert_allclose(sample.label[:, 1], 0.0, atol=1e-6)
    np.testing.assert_allclose(sample.label[:, 2], 0.05 * ahead, atol=1e-6)
    np.testing.assert_allclose(yaw_frame_to_world(sample.label, sample.position, sample.yaw), sample.label_world)
    assert sample.yaw == pytest.approx(yaw)
    np.testing.assert_allclose(sample.attitude, [0.0, np.arctan(0.05)], atol=1e-9)


def test_near_the_end_heading_clamps_and_labels_repeat_the_last_point():
    positions, quats = straight_path(45.0, 0.0)
    t = len(positions) - 1 - 100  # 15 m before the end
    sample = sample_from_path(positions, quats, t, DATA)
    np.testing.assert_allclose(sample.heading * 100.0, positions[-1] - positions[t], atol=1e-9)
    np.testing.assert_allclose(sample.label_world[0], positions[t] + [10.0, 0, 0], atol=1e-6)
    for k in range(1, 10):  # 20 m and more ahead is past the end: the last point, repeated
        np.testing.assert_allclose(sample.label_world[k], positions[-1], atol=1e-9)


def test_labels_follow_a_turning_path():
    first, _ = straight_path(30.0, 0.0)
    corner = first[-1]
    second = corner + np.stack([np.zeros(200), np.arange(1, 201) * STEP, np.zeros(200)], axis=-1)
    positions = np.vstack([first, second])
    quats = np.tile(quaternion_from_euler(0.0, 0.0, 0.0), (len(positions), 1))
    sample = sample_from_path(positions, quats, 0, DATA)
    np.testing.assert_allclose(sample.label_world[2], [5 + 30.0, 7 + 0.0, 20.0], atol=1e-6)
    np.testing.assert_allclose(sample.label_world[3], corner + [0, 10.0, 0], atol=1e-6)
    assert len(samples_of_path(positions, quats, DATA)) == len(sample_indices(positions, 10.0))


def test_yaw_frame_round_trip():
    rng = np.random.default_rng(3)
    points, position, yaw = rng.normal(size=(5, 4, 3)) * 50, rng.normal(size=3) * 100, 2.3
    np.testing.assert_allclose(yaw_frame_to_world(world_to_yaw_frame(points, position, yaw), position, yaw), points)


def test_bad_paths_are_refused():
    with pytest.raises(NoeError):
        sample_from_path(np.zeros((1, 3)), np.zeros((1, 4)), 0, DATA)
    positions, quats = straight_path(20.0, 0.0)
    with pytest.raises(NoeError, match="outside"):
        sample_from_path(positions, quats, len(positions), DATA)


def test_pairs_lie_in_the_training_quarter_and_repeat(small_terrain: ElevationMap):
    region = TerrainSplit.of(small_terrain).train
    for k in range(20):
        start, goal = draw_pair(region, k, 0, 50.0, 150.0)
        assert region.contains(*start) and region.contains(*goal)
        assert 50.0 <= np.linalg.norm(goal - start) <= 150.0
        np.testing.assert_array_equal(start, draw_pair(region, k, 0, 50.0, 150.0)[0])


# -- collection end to end ------------------------------------------------------------------

def tiny_config() -> NoeConfig:
    """Tiny images, a short expert budget, no edge margin (the test terrain's quarter is 60 m)."""
    lite = preset("lite")
    return replace(lite, camera=CameraConfig(width=16, height=12),
                   data=replace(lite.data, expert_time_s=0.5, edge_margin_m=0.0))


@pytest.fixture(scope="module")
def collected(small_terrain: ElevationMap, tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("dataset") / "data"
    summary = collect(small_terrain, tiny_config(), root, trajectories=2, seed=0)
    assert summary.feasible == 2 and summary.resumed == 0 and summary.samples_written > 0
    return root


def test_a_fixed_iteration_count_makes_collection_independent_of_the_time_budget(
        small_terrain: ElevationMap, tmp_path: Path):
    """With ``expert_iterations`` the expert stops after that many iterations, whatever time it had:
    a machine twice as busy (here: a budget twice as long) writes the same trajectories."""
    import h5py

    config = tiny_config()
    paths = []
    for budget in (20.0, 40.0):
        fixed = replace(config, data=replace(config.data, expert_iterations=300, expert_time_s=budget))
        root = tmp_path / f"budget{budget:g}"
        assert collect(small_terrain, fixed, root, trajectories=2, seed=0).feasible == 2
        paths.append([h5py.File(f, "r")["path"][()] for f in sorted(root.glob("traj_*.h5"))])
        for f in sorted(root.glob("traj_*.h5")):
            assert h5py.File(f, "r").attrs["expert_iterations"] == 300
    for a, b in zip(*paths, strict=True):
        np.testing.assert_array_equal(a, b)


def test_collected_samples_are_consistent(collected: Path, small_terrain: ElevationMap):
    dataset = NoeDataset(collected)
    config = tiny_config()
    assert dataset.config == config
    np.testing.assert_array_equal(dataset.terrain.elevations, small_terrain.elevations)
    assert len(dataset.files) == 2 and len(dataset) == len(dataset.sample_trajectories) > 2
    item = dataset[len(dataset) // 2]
    shapes = {"rgb_forward": (3, 12, 16), "rgb_tilted": (3, 12, 16), "log_depth": (1, 12, 16), "attitude": (2,),
              "heading": (3,), "label": (10, 3), "position": (3,), "yaw": ()}
    for key, shape in shapes.items():
        assert item[key].shape == shape and item[key].dtype == torch.float32, key
    assert 0.0 <= float(item["rgb_forward"].min()) and float(item["rgb_forward"].max()) <= 1.0
    assert float(item["log_depth"].max()) == pytest.approx(np.log(config.camera.max_depth_m) / 10, abs=1e-5)
    world = yaw_frame_to_world(item["label"].double().numpy(), item["position"].double().numpy(), float(item["yaw"]))
    np.testing.assert_allclose(world, item["label_world"].numpy(), atol=1e-3)
    ground = small_terrain.elevation(world[:, 0], world[:, 1])
    np.testing.assert_allclose(item["label_terrain_z"].numpy(), ground, atol=1e-3)
    assert np.all(world[:, 2] > ground + 4.0), "expert labels fly above the lower layer"
    assert np.all(item["label_collision_cost"].numpy() >= 0.0)
    loader = torch.utils.data.DataLoader(dataset, batch_size=4, num_workers=1, shuffle=True)
    batch = next(iter(loader))
    assert batch["rgb_tilted"].shape == (4, 3, 12, 16)


def test_items_are_bit_identical_to_the_pipeline_before_the_processing_module(collected: Path):
    """The training study compares runs across this change: items must not move by one bit."""
    import h5py

    from models.data.storage import DatasetReader

    dataset, reader = NoeDataset(collected), DatasetReader(collected)
    scale = dataset.config.data.log_depth_scale
    for index in (0, len(dataset) // 2, len(dataset) - 1):
        k, row = dataset.locate(index)
        with h5py.File(dataset.files[k], "r") as f:
            raw = {key: f[key][row] for key in f if key != "path"}
        before = {  # NoeDataset.__getitem__ as it was
            "rgb_forward": torch.from_numpy(np.ascontiguousarray(raw["rgb_forward"].transpose(2, 0, 1))).float() / 255.0,
            "rgb_tilted": torch.from_numpy(np.ascontiguousarray(raw["rgb_tilted"].transpose(2, 0, 1))).float() / 255.0,
            "log_depth": torch.from_numpy((np.log(np.maximum(raw["depth_m"], 1e-3)) / scale).astype(np.float32))[None],
            **{key: torch.from_numpy(np.asarray(raw[key], dtype=np.float32)) for key in
               ("position", "yaw", "attitude", "heading", "label", "label_world", "label_terrain_z",
                "label_collision_cost")},
            "quaternion": torch.from_numpy(np.asarray(raw["quaternion_wxyz"], dtype=np.float32)),
        }
        item, arrays = dataset[index], reader.sample(index)
        assert set(item) == set(before) | {"terrain_index"} and set(arrays) == set(before)
        for key, want in before.items():
            assert item[key].dtype == want.dtype and torch.equal(item[key], want), key
            assert np.ascontiguousarray(arrays[key]).tobytes() == want.numpy().tobytes(), key


def test_a_dataset_grows_by_another_count_and_older_metas_load(small_terrain: ElevationMap, tmp_path: Path):
    """A larger ``data.trajectories`` adds paths to a dataset (and its meta says so); another sampling
    is refused; a meta written before a lever was removed loads while the lever was off, and is
    refused in one line where it was used."""
    config = tiny_config()
    one = replace(config, data=replace(config.data, trajectories=1))
    root = tmp_path / "data"
    assert collect(small_terrain, one, root, trajectories=1, seed=0).feasible == 1
    two = replace(config, data=replace(config.data, trajectories=2))
    summary = collect(small_terrain, two, root, trajectories=2, seed=0)
    assert (summary.resumed, summary.feasible) == (1, 2)
    assert NoeDataset(root).config == two
    denser = replace(two, data=replace(two.data, sample_step_m=2.5))
    with pytest.raises(NoeError, match="another configuration"):
        collect(small_terrain, denser, root, trajectories=2, seed=0)
    meta_path = root / "meta.json"
    meta = json.loads(meta_path.read_text())
    meta["config"]["data"]["depth_view_heights_m"] = None  # a dataset of the last version that had the lever
    meta_path.write_text(json.dumps(meta))
    assert NoeDataset(root).config == two
    meta["config"]["data"]["depth_view_heights_m"] = [-2.0, 4.0]
    meta_path.write_text(json.dumps(meta))
    with pytest.raises(NoeError, match=r"data.depth_view_heights_m = \[-2.0, 4.0\] is a lever noe no longer has"):
        NoeDataset(root)


def test_a_trajectory_is_read_once_kept_and_no_file_stays_open(collected: Path, tmp_path: Path):
    """Training reads each file whole once (per-sample HDF5 reads were two thirds of a step): after
    one pass the samples come from memory, equal to the files', and no handle on them is left."""
    import shutil

    copy = tmp_path / "data"
    shutil.copytree(collected, copy)
    dataset, fresh = NoeDataset(copy), NoeDataset(collected)
    first = [dataset[i] for i in range(len(dataset))]
    open_files = {os.path.realpath(f"/proc/self/fd/{fd}") for fd in os.listdir("/proc/self/fd")}
    assert not any(name.startswith(str(copy.resolve())) for name in open_files)
    for file in copy.glob("traj_*.h5"):
        file.unlink()
    first[0]["position"] += 1.0  # an item is the caller's: changing it leaves the kept arrays alone
    for i in range(len(dataset)):
        again, want = dataset[i], fresh[i]
        assert all(torch.equal(again[key], want[key]) for key in want), i


def test_resume_keeps_finished_trajectories(collected: Path, small_terrain: ElevationMap):
    files = sorted(collected.glob("traj_*.h5"))
    before = {p: (p.stat().st_mtime_ns, p.read_bytes()) for p in files}
    (collected / "traj_00099.h5.tmp").write_bytes(b"half a file from a killed run")
    summary = collect(small_terrain, tiny_config(), collected, trajectories=3, seed=0)
    assert summary.feasible == 3 and summary.resumed >= 2
    for p, (mtime, content) in before.items():
        assert p.stat().st_mtime_ns == mtime and p.read_bytes() == content
    assert not list(collected.glob("*.tmp"))
    assert len(NoeDataset(collected).files) == 3
    with pytest.raises(NoeError, match="configuration"):
        collect(small_terrain, preset("lite"), collected, trajectories=3)
    other_training = replace(tiny_config(), train=replace(tiny_config().train, dz_des_m=2.0))
    assert collect(small_terrain, other_training, collected, trajectories=3).resumed == 3  # training is not data


@pytest.mark.slow
def test_a_killed_collection_resumes_without_corrupt_files(tmp_path: Path):
    """SIGKILL a real ``noe collect --workers 2`` after its first trajectory: its worker processes go
    too, every file left reads, and a rerun finishes."""
    import psutil

    # 240 m: the training quarter is 120 m, room for pairs 50 m apart inside the 30 m edge margin.
    terrain = save_terrain(generate_terrain(seed=5, size_m=240.0, relief_m=30.0, resolution_m=2.0), tmp_path / "t.npz")
    out = tmp_path / "data"
    command = [sys.executable, "-m", "noe", "collect", "--terrain", str(terrain), "--out", str(out),
               "--set", "data.trajectories=4", "--set", "data.expert_time_s=0.5", "--workers", "2"]
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[3])}
    proc = subprocess.Popen(command, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env)
    try:
        deadline = time.monotonic() + 120
        while not list(out.glob("traj_*.h5")) and time.monotonic() < deadline and proc.poll() is None:
            time.sleep(0.05)
        workers = psutil.Process(proc.pid).children(recursive=True)
        proc.send_signal(signal.SIGKILL)
    finally:
        proc.wait()
    assert workers, "the local cluster's worker processes"
    _, alive = psutil.wait_procs(workers, timeout=30)
    assert not alive, f"worker processes outlived a killed collection: {alive}"
    kept = sorted(out.glob("traj_*.h5"))
    assert 1 <= len(kept) < 4, "killed after the first trajectory, before the last"
    assert len(NoeDataset(out)) > 0  # every file that exists reads
    done = subprocess.run(command, capture_output=True, text=True, env=env, timeout=300)
    assert done.returncode == 0, done.stderr
    assert len(NoeDataset(out).files) == 4


def test_inspect_prints_counts_and_writes_a_contact_sheet(collected: Path, tmp_path: Path, capsys):
    sheet = tmp_path / "sheet.png"
    assert noe.main(["collect", "--inspect", str(collected), "--sheet", str(sheet)]) == 0
    counts = json.loads(capsys.readouterr().out)
    assert counts["trajectories"] >= 2 and counts["samples"] == len(NoeDataset(collected))
    assert sheet.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


@pytest.mark.parametrize("args, message", [
    (["--inspect", "/nonexistent/data"], "not a noe dataset"),
    (["--terrain", "/nonexistent.tif", "--out", "x"], "nonexistent"),
    (["--out", "x"], "needs --terrain"),
    (["--terrain", "/nonexistent.tif", "--out", "x", "--set", "data.trajectories=0"], "trajectories must be positive"),
    (["--terrain", "/nonexistent.tif", "--out", "x", "--set", "data.trajectories=two"], "expects an integer"),
    (["--terrain", "/nonexistent.tif", "--out", "x", "--set", "data.nope=1"], "unknown configuration field data.nope"),
    (["--terrain", "/nonexistent.tif", "--out", "x", "--set", "train.epochs=1"], "sections camera, expert, data, not train"),
    (["--terrain", "/nonexistent.tif", "--out", "x", "--workers", "0"], "--workers must be at least 1"),
])
def test_bad_input_is_one_line_and_exit_2(args: list[str], message: str, capsys):
    assert noe.main(["collect", *args]) == 2
    err = capsys.readouterr().err
    assert err.strip().count("\n") == 0 and message in err


@pytest.mark.slow
def test_parallel_workers_write_the_same_pairs(small_terrain: ElevationMap, tmp_path: Path):
    """Two spawned worker processes, each planning and rendering, produce the pairs one process would."""
    summary = collect(small_terrain, tiny_config(), tmp_path / "data", trajectories=3, workers=2, seed=0)
    assert summary.feasible == 3
    dataset = NoeDataset(tmp_path / "data")
    assert [p.name for p in dataset.files] == ["traj_00000.h5", "traj_00001.h5", "traj_00002.h5"]
    assert np.isfinite(dataset[0]["log_depth"].numpy()).all()


def test_datasets_of_several_terrains_read_as_one(collected: Path, flat_terrain: ElevationMap, tmp_path: Path):
    """The samples of both, each naming its terrain, trajectories numbered across them (one collected
    by a configuration that asks for other path counts); datasets of another camera are refused
    (training on them: ``tests/models/policy/test_training.py``)."""
    from models.data.dataset import MultiTerrainDataset

    hills = NoeDataset(collected)
    flat = tmp_path / "flat"
    counts = replace(tiny_config().data, steep_trajectories=600, steep_relief_m=50.0)
    assert collect(flat_terrain, replace(tiny_config(), data=counts), flat, trajectories=2, seed=0).feasible == 2
    both = MultiTerrainDataset([collected, flat])
    assert len(both) == len(hills) + len(NoeDataset(flat))
    assert [float(t.elevations.max()) for t in both.terrains] == [float(hills.terrain.elevations.max()), 10.0]
    assert int(both[0]["terrain_index"]) == 0 and int(both[len(both) - 1]["terrain_index"]) == 1
    assert hills[0]["terrain_index"] == 0
    torch.testing.assert_close(both[len(hills)]["rgb_forward"], NoeDataset(flat)[0]["rgb_forward"])
    assert sorted(set(both.sample_trajectories)) == list(range(len(hills.files) + 2))
    assert both.terrain_id == f"{hills.terrain_id}+{NoeDataset(flat).terrain_id}"
    other = tmp_path / "wide"
    wide = replace(tiny_config(), camera=CameraConfig(width=20, height=12))
    assert collect(flat_terrain, wide, other, trajectories=1, seed=0).feasible == 1
    with pytest.raises(NoeError, match="another camera, expert or sampling"):
        MultiTerrainDataset([collected, other])
