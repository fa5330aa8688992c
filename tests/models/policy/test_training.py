"""Training: the split, optimisation lowers the loss, checkpoints round-trip, resume, refusals."""

from __future__ import annotations

import csv
from dataclasses import replace

import numpy as np
import pytest
import torch

from models.config import NoeConfig, preset
from models.data.dataset import NoeDataset
from models.policy.checkpoint import load_checkpoint, save_checkpoint, save_untrained_checkpoint
from models.policy.losses import LossTerrain
from models.policy.network import build_policy
from models.policy.training import (
    fit,
    loss_files,
    lr_factor,
    make_optimizer,
    split_indices,
    train_step,
    training_config,
    validate,
)
from terrains import ElevationMap, terrain_id
from terrains.camera import CameraConfig
from terrains.errors import NoeError


def tiny_config(epochs: int = 2) -> NoeConfig:
    """lite at 32x32 pixels and half its widths, 3 m label spacing (paths stay on the 120 m test
    map), batches of 4, no depth stage (tested on its own): an epoch of the tiny data takes a second."""
    config = preset("lite", camera=CameraConfig(width=32, height=32))
    return replace(config, data=replace(config.data, spacing_m=3.0),
                   policy=replace(config.policy, widths=(8, 16, 32, 64), mlp_hidden=64),
                   train=replace(config.train, epochs=epochs, batch_size=4, depth_epochs=0))


class TinyDataset(torch.utils.data.Dataset):
    """In memory, the items and attributes of ``models.data.dataset.NoeDataset``: 6 trajectories of 2
    samples, the labels rising towards ``dz_des`` over the terrain, the images a function of them."""

    def __init__(self, emap: ElevationMap, config: NoeConfig, seed: int = 0) -> None:
        rng = np.random.default_rng(seed)
        self.terrains, self.config = [emap], config
        self.terrain_id, self.dataset_id = terrain_id(emap), f"tiny-{seed}"
        self.sample_trajectories = np.repeat(np.arange(6), 2)
        H, W, N, d = config.camera.height, config.camera.width, config.data.n_waypoints, config.data.spacing_m
        self.items = []
        for _ in range(len(self.sample_trajectories)):
            position = np.array([*rng.uniform(20, 60, 2), rng.uniform(30, 50)])
            yaw, turn = rng.uniform(-np.pi, np.pi), rng.uniform(-0.3, 0.3)
            k = np.arange(1, N + 1)
            label = np.stack([k * d, turn * k * d, -0.2 * k * d], axis=1)
            shade = 0.5 + turn
            self.items.append({
                "rgb_forward": torch.full((3, H, W), shade) + 0.05 * torch.rand(3, H, W),
                "rgb_tilted": torch.full((3, H, W), 1 - shade) + 0.05 * torch.rand(3, H, W),
                "log_depth": torch.full((1, H, W), np.log(40 + 40 * turn) / 10),
                "attitude": torch.zeros(2), "heading": torch.tensor([1.0, turn, 0.0]),
                "label": torch.tensor(label, dtype=torch.float32),
                "position": torch.tensor(position, dtype=torch.float32),
                "yaw": torch.tensor(yaw, dtype=torch.float32),
            })

    def __len__(self) -> int:
        return len(self.items)

    def __getitem__(self, i: int) -> dict[str, torch.Tensor]:
        return self.items[i]


@pytest.fixture(scope="module")
def tiny_data(small_terrain) -> TinyDataset:
    return TinyDataset(small_terrain, tiny_config())


def test_split_keeps_trajectories_whole_and_is_seeded():
    groups = np.repeat(np.arange(10), 3)
    train, val = split_indices(groups, 0.2, seed=3)
    assert sorted(train + val) == list(range(30))
    assert len(set(groups[val])) == 2 and not set(groups[val]) & set(groups[train])
    assert split_indices(groups, 0.2, seed=3) == (train, val)
    assert split_indices(groups, 0.2, seed=4) != (train, val)
    with pytest.raises(NoeError, match="at least 2"):
        split_indices(np.zeros(5), 0.2, seed=0)


@pytest.mark.parametrize("method", ["ours", "bc"])
def test_a_few_steps_lower_the_loss(tiny_data, method):
    config = tiny_config()
    torch.manual_seed(0)
    model = build_policy(config)
    optimizer, scheduler = make_optimizer(model, replace(config.train, lr=3e-3), (0, 1000))
    terrain = LossTerrain.of(tiny_data.terrains)
    batch = torch.utils.data.default_collate([tiny_data[i] for i in range(8)])
    before = validate(model, [batch], terrain, method, config.train)["total"]
    for _ in range(8):
        train_step(model, batch, optimizer, scheduler, terrain, method, config.train)
    after = validate(model, [batch], terrain, method, config.train)
    assert after["total"] < 0.5 * before
    assert set(after) >= {"bc", "depth", "collision", "altitude", "total"}


def test_bfloat16_runs_the_convolutions_only_and_lowers_the_loss_like_float32(tiny_data):
    config = tiny_config()
    bf16 = replace(config.train, precision="bfloat16", lr=3e-3)
    terrain = LossTerrain.of(tiny_data.terrains)
    batch = torch.utils.data.default_collate([tiny_data[i] for i in range(8)])
    torch.manual_seed(0)
    model = build_policy(config)
    with torch.autocast("cpu", dtype=torch.bfloat16):
        out = model(batch["rgb_forward"], batch["rgb_tilted"], batch["attitude"], batch["heading"])
        encoded = model.planner_encoder(torch.cat([batch["rgb_forward"], batch["rgb_tilted"], out.log_depth], 1))
    assert encoded[-1].dtype == torch.bfloat16  # the convolutions in bfloat16 ...
    assert all(t.dtype == torch.float32 for t in out)  # ... metres and log depth in float32
    before = validate(model, [batch], terrain, "ours", config.train)
    low = validate(model, [batch], terrain, "ours", bf16)
    assert low["total"] == pytest.approx(before["total"], rel=0.02) and low["total"] != before["total"]
    optimizer, scheduler = make_optimizer(model, bf16, (0, 1000))
    for _ in range(8):
        train_step(model, batch, optimizer, scheduler, terrain, "ours", bf16)
    assert all(p.dtype == torch.float32 for p in model.parameters())
    assert validate(model, [batch], terrain, "ours", config.train)["total"] < 0.5 * before["total"]
    with pytest.raises(NoeError, match="unknown precision"):
        replace(config.train, precision="float16")


def test_flyability_trains_within_the_data_vehicles_limits(tiny_data, tmp_path):
    """k_flyability > 0 lowers L_flyability where the other terms raise it (for a vehicle of a
    0.05 rad climb limit, which the descent L_elevation asks of the tiny data breaks);
    at k = 0 it is only logged, and ``fit`` reads the limits from the data's expert
    (``NoeConfig.expert``): that vehicle raises the logged term and leaves the training as it was."""
    config = tiny_config(epochs=1)
    vehicle = replace(config.expert, max_climb_rad=0.05, turn_radius_m=30.0)
    terrain = LossTerrain.of(tiny_data.terrains, vehicle=vehicle)
    batch = torch.utils.data.default_collate([tiny_data[i] for i in range(8)])
    after = {}
    for k in (0.0, 100.0):
        train = replace(config.train, lr=3e-3, loss_weights=replace(config.train.loss_weights, flyability=k))
        torch.manual_seed(0)
        model = build_policy(config)
        optimizer, scheduler = make_optimizer(model, train, (0, 1000))
        before = validate(model, [batch], terrain, "ours", train)["flyability"]
        for _ in range(8):
            train_step(model, batch, optimizer, scheduler, terrain, "ours", train)
        after[k] = validate(model, [batch], terrain, "ours", train)["flyability"]
    assert after[0.0] > before > after[100.0] and after[100.0] < 0.5 * after[0.0]  # L_elevation asks the descent
    plain = fit(tiny_data, config, method="ours", out=tmp_path / "plain.pt", progress=False)["history"][-1]
    strict = fit(tiny_data, replace(config, expert=vehicle), method="ours", out=tmp_path / "strict.pt",
                 progress=False)["history"][-1]
    assert strict["val_flyability"] > plain["val_flyability"] >= 0
    assert all(strict[k] == plain[k] for k in plain if "flyability" not in k)


class Interrupted(TinyDataset):
    """The same data, but the run is killed (Ctrl-C) after ``reads`` samples."""

    def __init__(self, data: TinyDataset, reads: int) -> None:
        self.__dict__.update(data.__dict__)
        self.reads = reads

    def __getitem__(self, i: int) -> dict[str, torch.Tensor]:
        self.reads -= 1
        if self.reads < 0:
            raise KeyboardInterrupt
        return self.items[i]


def test_fit_writes_checkpoint_csv_and_plot_and_resumes_exactly(tiny_data, tmp_path):
    config = tiny_config(epochs=2)
    straight = fit(tiny_data, config, method="ours", out=tmp_path / "straight.pt", progress=False)
    out = tmp_path / "ours.pt"
    with pytest.raises(KeyboardInterrupt):  # killed in epoch 2: 12 reads an epoch, 2 of them validation
        fit(Interrupted(tiny_data, reads=15), config, method="ours", out=out, progress=False)
    loaded = load_checkpoint(out, preset="lite", method="ours")
    assert loaded["epoch"] == 1 and loaded["config"] == config and out.stat().st_size < 20e6
    assert (loaded["terrain_id"], loaded["dataset_id"]) == (tiny_data.terrain_id, "tiny-0")
    build_policy(loaded["config"]).load_state_dict(loaded["model"])  # rebuilds from the file alone

    resumed = fit(tiny_data, config, method="ours", out=out, resume=True, progress=False)
    assert [row["epoch"] for row in resumed["history"]] == [1, 2]
    for key, value in straight["model"].items():  # deterministic on the CPU, resume included
        assert torch.equal(value, resumed["model"][key]), key
    csv_path, png_path = loss_files(out)
    rows = list(csv.DictReader(open(csv_path)))
    assert [int(r["epoch"]) for r in rows] == [1, 2]
    assert {"train_total", "val_total", "train_elevation", "val_depth", "lr"} <= set(rows[0])
    assert png_path.stat().st_size > 1000


def test_a_run_stopped_at_an_epoch_resumes_to_the_uninterrupted_result(tiny_data, tmp_path):
    """``until_epoch`` is how ``noe reproduce`` trains the shared depth stage alone, on every core."""
    config = tiny_config(epochs=1)
    config = replace(config, train=replace(config.train, depth_epochs=1))
    straight = fit(tiny_data, config, method="bc", out=tmp_path / "straight.pt", progress=False)
    out = tmp_path / "bc.pt"
    partial = fit(tiny_data, config, method="bc", out=out, progress=False, until_epoch=1)
    assert partial["epoch"] == 1 and load_checkpoint(out)["history"][0]["depth_stage"] == 1.0
    resumed = fit(tiny_data, config, method="bc", out=out, resume=True, progress=False)
    assert resumed["epoch"] == 2
    for key, value in straight["model"].items():
        assert torch.equal(value, resumed["model"][key]), key


def test_depth_stage_trains_depth_alone_then_freezes_it_and_can_be_shared(tiny_data, tmp_path):
    config = tiny_config(epochs=1)
    config = replace(config, train=replace(config.train, depth_epochs=1))
    bc = fit(tiny_data, config, method="bc", out=tmp_path / "bc.pt", progress=False)
    torch.manual_seed(config.train.seed)
    init = build_policy(config).state_dict()
    first = bc["history"][0]
    assert first["depth_stage"] == 1.0 and "train_bc" not in first and bc["history"][1]["depth_stage"] == 0.0
    depth_keys = [k for k in init if k.startswith("depth.")]
    assert any(not torch.equal(init[k], bc["model"][k]) for k in depth_keys)  # the depth stage trained it
    ours = fit(tiny_data, config, method="ours", out=tmp_path / "ours.pt", progress=False)
    shared = fit(tiny_data, config, method="ours", out=tmp_path / "shared.pt", progress=False,
                 depth_from=tmp_path / "bc.pt")
    for key, value in ours["model"].items():  # frozen in the joint stage: same depth branch; same result shared
        assert torch.equal(value, shared["model"][key]), key
        if key.startswith("depth."):
            assert torch.equal(value, bc["model"][key]), key
    assert [row["epoch"] for row in shared["history"]] == [1, 2]
    # a planning branch of another layout trains the same depth stage, so it may take bc's
    planner = replace(config, policy=replace(config.policy, mlp_hidden=32))
    own = fit(tiny_data, planner, method="ours", out=tmp_path / "own.pt", progress=False, until_epoch=1)
    taken = fit(tiny_data, planner, method="ours", out=tmp_path / "taken.pt", progress=False,
                depth_from=tmp_path / "bc.pt")
    for key in depth_keys:
        assert torch.equal(own["model"][key], bc["model"][key]) and torch.equal(taken["model"][key], bc["model"][key]), key
    for other in (replace(config, train=replace(config.train, depth_epochs=2)),
                  replace(config, policy=replace(config.policy, widths=(8, 16, 32, 32)))):
        with pytest.raises(NoeError, match="another depth branch or depth stage"):
            fit(tiny_data, other, method="ours", out=tmp_path / "x.pt", progress=False, depth_from=tmp_path / "bc.pt")


def test_frozen_depth_is_computed_once_and_equals_the_live_branch(tiny_data):
    from models.policy.training import WithDepth, predict_depth

    config = tiny_config()
    model = build_policy(config)
    predicted = predict_depth(model, tiny_data, replace(config.train, batch_size=4), torch.device("cpu"))
    batch = torch.utils.data.default_collate([WithDepth(tiny_data, predicted)[i] for i in range(3)])
    model.eval()
    with torch.no_grad():
        live = model(batch["rgb_forward"], batch["rgb_tilted"], batch["attitude"], batch["heading"])
        cached = model(batch["rgb_forward"], batch["rgb_tilted"], batch["attitude"], batch["heading"],
                       log_depth=batch["pred_log_depth"])
    for a, b in zip(live, cached, strict=True):
        torch.testing.assert_close(a, b, rtol=1e-5, atol=1e-6)


def test_learning_rate_decays_over_each_stage():
    assert [lr_factor(s, (4, 8)) for s in (0, 2, 4, 8, 12)] == [1.0, 0.5, 1.0, 0.5, 0.0]
    assert lr_factor(2, (0, 4)) == 0.5 and lr_factor(9, (0, 4)) == 0.0


def test_resume_refuses_other_data_method_or_preset(tiny_data, small_terrain, flat_terrain, tmp_path):
    out = tmp_path / "bc.pt"
    fit(tiny_data, tiny_config(epochs=1), method="bc", out=out, progress=False)
    saved = out.read_bytes()
    with pytest.raises(NoeError, match="method 'bc', not 'ours'"):
        fit(tiny_data, tiny_config(epochs=2), method="ours", out=out, resume=True, progress=False)
    other = TinyDataset(small_terrain, tiny_config(), seed=1)
    with pytest.raises(NoeError, match="dataset_id"):
        fit(other, tiny_config(epochs=2), method="bc", out=out, resume=True, progress=False)
    elsewhere = TinyDataset(flat_terrain, tiny_config())
    elsewhere.dataset_id = tiny_data.dataset_id  # the same data id, another terrain
    with pytest.raises(NoeError, match="terrain_id"):
        fit(elsewhere, tiny_config(epochs=2), method="bc", out=out, resume=True, progress=False)
    config = tiny_config(epochs=2)
    wider = replace(config, policy=replace(config.policy, mlp_hidden=32))
    sharper = replace(config, camera=replace(config.camera, fov_deg=60.0))
    for changed in (wider, sharper):
        with pytest.raises(NoeError, match="another network or camera"):
            fit(tiny_data, changed, method="bc", out=out, resume=True, progress=False)
    assert out.read_bytes() == saved  # refusals leave the checkpoint as it was
    with pytest.raises(NoeError, match="preset 'lite', not 'paper'"):
        load_checkpoint(out, preset="paper")


def test_corrupt_or_foreign_checkpoints_are_refused(tiny_data, tmp_path):
    config = tiny_config()
    out = save_untrained_checkpoint(tmp_path / "ours.pt", config, "ours", tiny_data.terrain_id)
    assert load_checkpoint(out)["config"] == config
    truncated = tmp_path / "truncated.pt"
    truncated.write_bytes(out.read_bytes()[: out.stat().st_size // 2])
    garbage = tmp_path / "garbage.pt"
    garbage.write_bytes(b"not a checkpoint at all")
    foreign = tmp_path / "foreign.pt"
    torch.save({"weights": torch.zeros(3)}, foreign)
    code = tmp_path / "code.pt"
    torch.save({"model": Interrupted}, code)  # a pickled class: loading it unrestricted would run code
    for path, message in ((truncated, "not a noe checkpoint: it is not a torch archive"),
                          (garbage, "not a noe checkpoint: it is not a torch archive"),
                          (code, "not a noe checkpoint: it holds Python objects besides tensors"),
                          (foreign, "not a noe policy"), (tmp_path / "missing.pt", "does not exist")):
        with pytest.raises(NoeError, match=message) as caught:
            load_checkpoint(path)
        assert "weights_only" not in str(caught.value) and "\n" not in str(caught.value)
    incomplete = load_checkpoint(out)
    del incomplete["optimizer"]
    with pytest.raises(NoeError, match="lacks optimizer"):
        save_checkpoint(tmp_path / "incomplete.pt", incomplete)


def test_a_shipped_checkpoint_drops_adams_state_and_refuses_resume(tiny_data, tmp_path, capsys):
    import noe

    out = tmp_path / "ours.pt"
    trained = fit(tiny_data, tiny_config(epochs=1), method="ours", out=out, progress=False)
    shipped = tmp_path / "shipped.pt"
    assert noe.main(["ship-checkpoint", "--checkpoint", str(out), "--out", str(shipped)]) == 0
    assert "wrote" in capsys.readouterr().err
    loaded = load_checkpoint(shipped, preset="lite", method="ours")
    assert "optimizer" not in loaded and "scheduler" not in loaded
    assert shipped.stat().st_size < 0.5 * out.stat().st_size  # Adam keeps two moments per parameter
    for key, value in trained["model"].items():
        assert torch.equal(value, loaded["model"][key]), key
    with pytest.raises(NoeError, match="shipped checkpoint"):
        fit(tiny_data, tiny_config(epochs=2), method="ours", out=shipped, resume=True, progress=False)


def test_training_config_takes_the_presets_network_and_the_datasets_camera():
    data_config = tiny_config()
    config = training_config(data_config)
    assert config.camera == data_config.camera and config.data == data_config.data
    assert (config.train, config.policy) == (preset("lite").train, preset("lite").policy)
    assert training_config(data_config, "paper").policy.encoder == "resnet50"


@pytest.fixture(scope="module")
def real_data(small_terrain, tmp_path_factory):
    """Two expert trajectories collected by ``models.data.collect`` at 32x32 pixels."""
    from models.data.collect import collect

    lite = preset("lite")
    config = replace(lite, camera=CameraConfig(width=32, height=32),
                     data=replace(lite.data, expert_time_s=0.5, edge_margin_m=0.0))
    data = tmp_path_factory.mktemp("real") / "data"
    assert collect(small_terrain, config, data, trajectories=2, seed=0).feasible == 2
    return data


def test_noe_train_on_a_tiny_real_dataset(real_data, tmp_path, capsys):
    import noe
    from models.policy.inference import PolicyPlanner

    out = tmp_path / "ours.pt"
    assert noe.main(["train", "--data", str(real_data), "--method", "ours", "--out", str(out), "--set", "train.epochs=1",
                     "--set", "train.depth_epochs=1", "--quiet"]) == 0
    assert load_checkpoint(out)["epoch"] == 2  # the depth stage, then one joint epoch
    assert "wrote" in capsys.readouterr().err
    planner = PolicyPlanner.load(out)
    assert planner.method == "ours" and planner.config.camera == CameraConfig(width=32, height=32)
    assert all(p.is_file() for p in loss_files(out))
    assert noe.main(["train", "--data", str(real_data), "--method", "bc", "--out", str(out), "--resume"]) == 2
    assert "method 'ours', not 'bc'" in capsys.readouterr().err
    assert noe.main(["train", "--data", str(real_data), "--method", "bc", "--out", str(out), "--threads", "0"]) == 2
    assert "--threads must be at least 1" in capsys.readouterr().err
    assert noe.main(["train", "--data", str(real_data), "--method", "bc", "--out", str(out), "--set", "train.epochs=0"]) == 2
    assert "TrainConfig.epochs must be positive, got 0" in capsys.readouterr().err


def test_noe_collect_and_train_at_another_image_size(tmp_path, capsys):
    """``noe collect`` with a ``--config`` file of 96 x 96 images and a ``--set`` over it, then
    ``noe train`` on the data: the policy takes the data's camera. A size the encoders cannot take
    is refused before any collection, a section training does not own in one line."""
    import noe
    from terrains import generate_terrain, save_terrain

    # 240 m: the training quarter is 120 m, room for pairs 50 m apart inside the 30 m edge margin.
    terrain = save_terrain(generate_terrain(seed=5, size_m=240.0, relief_m=30.0, resolution_m=2.0), tmp_path / "t.npz")
    assert noe.main(["collect", "--terrain", str(terrain), "--out", str(tmp_path / "odd"), "--set", "camera.width=80"]) == 2
    assert "must be multiples of 32" in capsys.readouterr().err
    assert not (tmp_path / "odd").exists()
    recipe = tmp_path / "v96.toml"
    recipe.write_text("[camera]\nwidth = 96\nheight = 96\n\n[data]\ntrajectories = 2\nexpert_time_s = 9.0\n")
    data, out = tmp_path / "v96", tmp_path / "bc.pt"
    assert noe.main(["collect", "--terrain", str(terrain), "--out", str(data), "--config", str(recipe),
                     "--set", "data.expert_time_s=0.5"]) == 0
    dataset = NoeDataset(data)
    assert (dataset.config.camera.width, dataset.config.camera.height) == (96, 96)
    assert (len(dataset.files), dataset.config.data.expert_time_s) == (2, 0.5)  # --set over --config
    assert dataset[0]["rgb_forward"].shape == (3, 96, 96)
    assert noe.main(["train", "--data", str(data), "--method", "bc", "--out", str(out), "--set", "train.epochs=1",
                     "--set", "train.depth_epochs=1", "--quiet"]) == 0
    ckpt = load_checkpoint(out)
    assert (ckpt["config"].camera.width, ckpt["config"].train.epochs, ckpt["epoch"]) == (96, 1, 2)
    build_policy(ckpt["config"]).load_state_dict(ckpt["model"])
    capsys.readouterr()
    assert noe.main(["train", "--data", str(data), "--method", "bc", "--out", str(tmp_path / "x.pt"),
                     "--set", "data.trajectories=4", "--quiet"]) == 2
    assert "noe train takes the configuration sections policy, train, not data" in capsys.readouterr().err


def test_noe_train_on_datasets_of_two_terrains(real_data, flat_terrain, tmp_path, capsys):
    """``noe train --data A B``: one run over both, the losses of each sample on its own terrain
    (``LossTerrain``); the checkpoint names both terrains. In bfloat16, which the checkpoint records."""
    import noe
    from models.data.collect import collect
    from models.data.dataset import MultiTerrainDataset

    flat = tmp_path / "flat"
    assert collect(flat_terrain, NoeDataset(real_data).config, flat, trajectories=2, seed=0).feasible == 2
    out = tmp_path / "ours.pt"
    assert noe.main(["train", "--data", str(real_data), str(flat), "--method", "ours", "--out", str(out),
                     "--set", "train.epochs=1", "--set", "train.depth_epochs=0", "--set", "train.precision=bfloat16",
                     "--quiet"]) == 0
    both = MultiTerrainDataset([real_data, flat])
    ckpt = load_checkpoint(out)
    assert ckpt["terrain_id"] == both.terrain_id and "+" in both.terrain_id
    assert ckpt["config"].train.precision == "bfloat16"
    assert all(v.dtype != torch.bfloat16 for v in ckpt["model"].values())
    err = capsys.readouterr().err
    assert f"on {len(both)} samples" in err and "in bfloat16" in err


def test_a_killed_noe_train_resumes_where_it_stopped(real_data, tmp_path):
    """``noe train`` on a collected dataset, SIGKILLed in its second epoch, then ``--resume``d: the
    result is the uninterrupted run's, bit for bit (the CPU run is deterministic, resume included)."""
    import os
    import signal
    import subprocess
    import sys
    import time

    import noe

    args = ["train", "--data", str(real_data), "--method", "ours", "--set", "train.depth_epochs=1", "--set", "train.epochs=2",
            "--threads", "1", "--quiet"]  # killed after the depth stage: the joint stage resumes from it
    straight = tmp_path / "straight.pt"
    assert noe.main([*args, "--out", str(straight)]) == 0
    out = tmp_path / "killed.pt"
    process = subprocess.Popen([sys.executable, "-m", "noe", *args, "--out", str(out)], stderr=subprocess.DEVNULL,
                               env={**os.environ, "OMP_NUM_THREADS": "1"})
    csv_path = loss_files(out)[0]
    try:
        deadline = time.monotonic() + 300
        while not (csv_path.is_file() and len(csv_path.read_text().splitlines()) >= 2):  # epoch 1 is saved
            assert process.poll() is None and time.monotonic() < deadline, "noe train ended before epoch 1"
            time.sleep(0.01)
        process.send_signal(signal.SIGKILL)
        process.wait(30)
    finally:
        if process.poll() is None:
            process.kill()
    assert load_checkpoint(out)["epoch"] < 3, "the kill came after training had finished"
    assert noe.main([*args, "--out", str(out), "--resume"]) == 0
    resumed, expected = load_checkpoint(out), load_checkpoint(straight)
    assert [row["epoch"] for row in resumed["history"]] == [1, 2, 3]
    for key, value in expected["model"].items():
        assert torch.equal(value, resumed["model"][key]), key
    assert not list(tmp_path.glob("*.tmp"))


@pytest.mark.slow
def test_torchrun_trains_with_distributed_data_parallel(real_data, tmp_path):
    import os
    import subprocess
    import sys

    out = tmp_path / "ddp.pt"
    torchrun = [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node=2"]
    result = subprocess.run([*torchrun, "-m", "noe", "train", "--data", str(real_data), "--method", "bc",
                             "--out", str(out), "--set", "train.epochs=1", "--set", "train.depth_epochs=1", "--quiet"], capture_output=True, text=True,
                            timeout=300, env={**os.environ, "OMP_NUM_THREADS": "1"})
    assert result.returncode == 0, result.stderr[-2000:]
    assert result.stderr.count("noe train: wrote") == 1  # only rank 0 reports and writes
    assert load_checkpoint(out)["epoch"] == 2  # a depth stage (its gradients averaged by hand) and a joint epoch


def test_the_loss_csv_is_replaced_whole_never_rewritten_in_place(tmp_path) -> None:
    """A reader (a plot, a tail -f) sees the old file or the new one: the new one is a new file renamed
    over the old, so the old file's inode is gone and no temporary file is left."""
    from models.policy.training import write_history

    out = tmp_path / "ours.pt"
    csv_path = loss_files(out)[0]
    write_history([{"epoch": 1, "train_total": 2.0, "val_total": 3.0}], out)
    before = csv_path.stat().st_ino
    held = csv_path.open()  # an open reader keeps the old file's inode alive, so it cannot be reused
    write_history([{"epoch": 1, "train_total": 2.0, "val_total": 3.0}, {"epoch": 2, "train_total": 1.0,
                                                                       "val_total": 1.5}], out)
    assert held.read().count("\n") == 2  # the reader's file is still the whole old one
    held.close()
    assert csv_path.stat().st_ino != before
    assert [row["epoch"] for row in csv.DictReader(csv_path.open())] == ["1", "2"]
    assert not list(tmp_path.glob("*.tmp"))
