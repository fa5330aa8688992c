"""The configuration: the preset files, ``--set`` / ``--config`` typed by the dataclasses, and older files."""

from __future__ import annotations

import argparse
from dataclasses import replace
from importlib import resources
from pathlib import Path
from typing import get_args

import pytest

from models.config import (
    PRESETS,
    REMOVED_FIELDS,
    NoeConfig,
    PresetName,
    check_policy_camera,
    defaults,
    load_preset,
    preset,
)
from models.config_overrides import Text, add_config_arguments, overrides, set_table, updated
from terrains.camera import CameraConfig
from terrains.errors import NoeError

ALL = ("camera", "expert", "data", "policy", "train")
SHIPPED = Path(__file__).resolve().parents[2] / "models" / "checkpoints"


def cli(*argv: str, sections: tuple[str, ...] = ALL, base: NoeConfig | None = None) -> NoeConfig:
    """``argv``'s ``--config`` and ``--set`` over ``base`` (the lite preset), as a command applies them."""
    parser = argparse.ArgumentParser()
    add_config_arguments(parser, sections)
    return updated(base or preset("lite"), overrides(parser.parse_args(list(argv)), sections, "test"))


def test_every_preset_file_is_package_data_and_loads_into_the_dataclasses():
    folder = resources.files("models").joinpath("presets")
    assert sorted(p.name for p in folder.iterdir() if p.name.endswith(".toml")) == sorted(
        f"{name}.toml" for name in get_args(PresetName))
    for name in get_args(PresetName):
        config = load_preset(name)
        assert config == PRESETS[name] == preset(name) and config.preset == name
        assert NoeConfig.from_dict(config.to_dict()) == config
        check_policy_camera(config.camera)
    lite, paper = PRESETS["lite"], PRESETS["paper"]
    assert (lite.policy.encoder, lite.policy.widths, lite.train.clearance_radius_m) == ("narrow_resnet",
                                                                                        (16, 32, 64, 128), 3.0)
    assert (lite.data.expert_iterations, lite.data.steep_trajectories, lite.camera.width) == (2000, 600, 64)
    assert replace(paper, camera=CameraConfig()) == defaults("paper")  # the paper: the defaults at 224 x 224
    assert paper.camera.width == paper.camera.height == 224


@pytest.mark.parametrize(("assignment", "where", "value"), [
    ("data.trajectories=300", ("data", "trajectories"), 300),  # int
    ("train.dz_des_m=3", ("train", "dz_des_m"), 3.0),  # float, from an integer
    ("train.lr=2.5e-4", ("train", "lr"), 2.5e-4),
    ("train.stop_gradient_xy=false", ("train", "stop_gradient_xy"), False),  # bool
    ("train.precision=bfloat16", ("train", "precision"), "bfloat16"),  # Literal, unquoted
    ("expert.algorithm='rrtconnect'", ("expert", "algorithm"), "rrtconnect"),  # Literal, quoted
    ("policy.widths=8,16,32,64", ("policy", "widths"), (8, 16, 32, 64)),  # tuple
    ("policy.blocks=[2, 2, 1, 1]", ("policy", "blocks"), (2, 2, 1, 1)),
    ("data.expert_iterations=none", ("data", "expert_iterations"), None),  # Optional cleared ...
    ("expert.search_margin_m=80", ("expert", "search_margin_m"), 80.0),  # ... and set
    ("train.loss_weights.terrain=300", ("train", "loss_weights", "terrain"), 300.0),  # a nested section
])
def test_set_types_each_value_by_its_field(assignment, where, value):
    config = cli("--set", assignment)
    got = config
    for name in where:
        got = getattr(got, name)
    assert got == value and type(got) is type(value)
    section = where[0]
    assert all(getattr(config, s) == getattr(preset("lite"), s) for s in ALL if s != section)


@pytest.mark.parametrize(("assignment", "message"), [
    ("data.trajectories=2.5", "data.trajectories expects an integer, got 2.5"),
    ("data.trajectories=many", "data.trajectories expects an integer, got 'many'"),
    ("train.stop_gradient_xy=yes", "train.stop_gradient_xy expects true or false, got 'yes'"),
    ("train.dz_des_m=nan", "train.dz_des_m expects a finite number, got nan"),
    ("train.precision=float16", "train.precision expects one of 'float32', 'bfloat16', got 'float16'"),
    ("policy.widths=8,16,32", "policy.widths expects 4 comma-separated values, each an integer"),
    ("data.sample_step_m=fast", "data.sample_step_m expects a finite number or none, got 'fast'"),
    ("train.loss_weights=3", "train.loss_weights is a section"),
    ("train.epoch=3", "unknown configuration field train.epoch: TrainConfig has epochs, batch_size"),
    ("train.loss_weights.k=3", "unknown configuration field train.loss_weights.k"),
    ("wings.span=3", "noe test takes the configuration sections camera, expert, data, policy, train, not wings"),
    ("train.epochs", "--set wants SECTION.FIELD=VALUE, got 'train.epochs'"),
    ("epochs=3", "--set wants SECTION.FIELD=VALUE"),
    ("train.epochs=0", "TrainConfig.epochs must be positive, got 0"),  # the dataclass's own validation
    ("expert.min_clearance_m=20", "need 0 <= min_clearance_m < max_clearance_m"),
])
def test_a_bad_set_is_one_line_naming_the_field(assignment, message):
    with pytest.raises(NoeError) as caught:
        cli("--set", assignment)
    assert message in str(caught.value) and "\n" not in str(caught.value)


def test_a_command_refuses_the_sections_it_does_not_take():
    with pytest.raises(NoeError, match="noe test takes the configuration sections policy, train, not data"):
        cli("--set", "data.trajectories=3", sections=("policy", "train"))


def test_config_files_then_set_later_ones_winning(tmp_path):
    first, second = tmp_path / "a.toml", tmp_path / "b.toml"
    first.write_text("[train]\ndz_des_m = 3.0\nepochs = 5\n\n[train.loss_weights]\nterrain = 100\n"
                     "[data]\ntrajectories = 300\n")
    second.write_text("[train]\nepochs = 7\n")
    config = cli("--config", str(first), "--config", str(second), "--set", "train.dz_des_m=2")
    assert (config.train.dz_des_m, config.train.epochs, config.data.trajectories) == (2.0, 7, 300)
    assert config.train.loss_weights == replace(preset("lite").train.loss_weights, terrain=100.0)
    assert config.train.depth_epochs == preset("lite").train.depth_epochs  # the rest stays the preset's
    assert cli("--set", "train.epochs=4", "--set", "train.epochs=9").train.epochs == 9
    broken, typo = tmp_path / "broken.toml", tmp_path / "typo.toml"
    broken.write_text("[train\nepochs = 3\n")
    typo.write_text("[train]\nepochs = '3'\n")  # TOML types are kept: a string is not an integer
    for path, message in ((broken, "is not valid TOML"), (typo, "train.epochs expects an integer, got '3'"),
                          (tmp_path / "none.toml", "cannot read configuration")):
        with pytest.raises(NoeError, match=message):
            cli("--config", str(path))


def test_set_values_are_read_when_they_land():
    assert set_table("train.loss_weights.terrain=300") == {"train": {"loss_weights": {"terrain": Text("300")}}}
    assert isinstance(set_table("a.b= 3 ")["a"]["b"], Text) and set_table("a.b= 3 ")["a"]["b"] == "3"
    assert cli("--set", "expert.clearance_mode=vertical").expert.clearance_mode == "vertical"


@pytest.mark.parametrize("method", ["bc", "ours"])
def test_the_shipped_checkpoints_configs_load_with_their_removed_fields_off(method):
    """The shipped files carry fields of levers since removed, each at the value that did nothing;
    they load as the preset they were trained at, and one with a lever in use is refused in a line."""
    import torch

    raw = torch.load(SHIPPED / f"{method}.pt", weights_only=True)["config"]
    carried = {(s, f) for s, names in REMOVED_FIELDS.items() for f in names if f in raw[s]}
    assert ("train", "elevation_below_weight") in carried and ("train", "colour_jitter") in carried
    config = NoeConfig.from_dict(raw)
    assert (config.policy, config.camera) == (preset("lite").policy, preset("lite").camera)
    assert config.train.clearance_radius_m == (3.0 if method == "ours" else 0.0)
    assert config.data.trajectories == raw["data"]["trajectories"]
    for section, removed in REMOVED_FIELDS.items():
        for name, neutral in removed.items():
            used = {**raw, section: {**raw[section], name: [1, 2] if neutral is None else "on"}}
            with pytest.raises(NoeError, match=rf"{section}.{name} = .* is a lever noe no longer has.* c09eb9c"):
                NoeConfig.from_dict(used)
            assert NoeConfig.from_dict({**raw, section: {**raw[section], name: neutral}}) == config


def test_older_and_broken_configurations():
    raw = preset("lite").to_dict()
    del raw["train"]["precision"]  # a file written before the field: its default
    assert NoeConfig.from_dict(raw).train.precision == "float32"
    del raw["policy"]
    with pytest.raises(NoeError, match="incomplete or from another version: no policy"):
        NoeConfig.from_dict(raw)
    with pytest.raises(NoeError, match="unknown configuration field train.wings"):
        NoeConfig.from_dict({**preset("lite").to_dict(), "train": {"wings": 2}})
    with pytest.raises(NoeError, match="unknown preset 'huge'"):
        NoeConfig.from_dict({**preset("lite").to_dict(), "preset": "huge"})


def test_the_policy_camera_is_checked_before_work():
    check_policy_camera(CameraConfig(width=96, height=64))
    with pytest.raises(NoeError, match="camera.width and camera.height must be multiples of 32.*got 100 x 64"):
        check_policy_camera(CameraConfig(width=100, height=64))

