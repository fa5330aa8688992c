"""Configuration: frozen dataclasses, validated on construction; the presets are TOML files beside them.

Every dataset and checkpoint stores the :class:`NoeConfig` it was made with (``to_dict``), so a
run can be resumed or a model rebuilt from the file alone. The defaults of the dataclasses are the
paper's values; ``models/presets/paper.toml`` and ``lite.toml`` state where a preset differs, and
``--config FILE.toml`` / ``--set section.field=value`` change a run the same way
(:mod:`models.config_overrides`).

Choices the paper leaves open (also docs/method.md):

- ``spacing_m`` (the paper's d = 10) is in metres of arc length. With N_T = 10 labels a plan then
  reaches 100 m ahead, which matches the paper's 50–100 m evaluation pairs.
- ``horizon_steps`` (H = 750) counts raw expert steps of ``step_m`` = 0.15 m: 112.5 m ahead.
- Labels are the N_T positions *after* the current one (arc length s + k d, k = 1..N_T), padded
  with the path's last point; the current position would be a constant zero in the yaw frame.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field, fields, replace
from importlib import resources
from typing import Any, Literal, get_args

import tomllib

from terrains.camera import CameraConfig
from terrains.errors import NoeError, alternatives
from terrains.layers import ClearanceMode

from .config_overrides import updated

Method = Literal["ours", "bc"]
METHODS: tuple[Method, ...] = get_args(Method)
PresetName = Literal["lite", "paper"]
PRESET_NAMES: tuple[PresetName, ...] = get_args(PresetName)
Precision = Literal["float32", "bfloat16"]
PRECISIONS: tuple[Precision, ...] = get_args(Precision)
"""The values of ``TrainConfig.precision``."""
Algorithm = Literal["rrtstar", "rrtconnect"]
ALGORITHMS: tuple[Algorithm, ...] = get_args(Algorithm)
Encoder = Literal["resnet50", "narrow_resnet"]


def _positive(obj: object, *names: str) -> None:
    for name in names:
        value = getattr(obj, name)
        if not value > 0:
            raise NoeError(f"{type(obj).__name__}.{name} must be positive, got {value!r}")


@dataclass(frozen=True)
class ExpertConfig:
    """The OMPL expert (paper Section 4.2), for one vehicle (``models.vehicle.expert_config_for``)."""

    vehicle: str = "paper"
    """Name of the vehicle profile (``models.vehicle``) the limits below are those of."""
    vehicle_scale: float = 1.0
    """How many times smaller than that vehicle this world is: 1 for the vehicle itself; a policy
    trained for a real aircraft learns in its world scaled down to the paper's turn radius, where
    every length below is the profile's divided by this (``models.vehicle.training_config_for``)."""
    turn_radius_m: float = 3.0
    """Minimum turn radius of the Dubins airplane."""
    max_climb_rad: float = 0.6
    """Maximum flight-path angle (the paper's "0.6 rad/s" read as an angle)."""
    max_descent_rad: float | None = None
    """Maximum descent angle; None: the same as ``max_climb_rad``."""
    cruise_speed_mps: float = 5.0
    """Constant speed the path is sampled at."""
    range_m: float = 300.0
    """RRT* range (maximum edge length)."""
    validity_resolution: float = 0.01
    """Motion-check resolution as a fraction of the space's extent."""
    min_clearance_m: float = 5.0
    """Lower elevation layer above the terrain."""
    max_clearance_m: float = 15.0
    """Upper elevation layer above the terrain."""
    clearance_mode: ClearanceMode = "euclidean"
    """How the layers are built (see ``terrains.layers``)."""
    alpha: float = 1.0
    """Weight of path length in the NOE cost."""
    beta: float = 0.1
    """Weight of the sum of z over time stamps in the NOE cost."""
    gamma: float = 15.0
    """Weight of each metre of path an observer sees (only when a plan names observers)."""
    time_step_s: float = 0.03
    """Time between samples of the output path (0.15 m at 5 m/s)."""
    time_budget_s: float = 45.0
    """Planning time per request."""
    goal_tolerance_m: float = 2.0
    """Distance at which the goal counts as reached (Owen path length, so yaw counts too)."""
    max_check_step_m: float = 1.0
    """Motion checks at most this far apart, whatever ``validity_resolution`` gives: a fraction of a
    whole map's extent is too coarse for a 10 m band over hills."""
    search_margin_m: float | None = 60.0
    """RRT* samples only inside the start/goal bounding box grown by this much (clipped to the
    map); None samples the whole map. Uniform samples over a large map rarely land near a short
    request, so a window makes RRT* converge many times faster while still allowing wide detours."""
    algorithm: Algorithm = "rrtstar"
    """OMPL planner: RRT* (the paper's, anytime) or RRT-Connect (first solution only; the baseline)."""

    def __post_init__(self) -> None:
        _positive(self, "vehicle_scale", "turn_radius_m", "max_climb_rad", "cruise_speed_mps", "range_m",
                  "validity_resolution", "time_step_s", "time_budget_s", "goal_tolerance_m",
                  "max_check_step_m")
        if self.max_descent_rad is not None:
            _positive(self, "max_descent_rad")
        if not self.gamma >= 0:
            raise NoeError(f"ExpertConfig.gamma must be non-negative, got {self.gamma!r}")
        if self.search_margin_m is not None and not self.search_margin_m >= 0:
            raise NoeError(f"search_margin_m must be None or non-negative, got {self.search_margin_m!r}")
        if self.algorithm not in ALGORITHMS:
            raise NoeError(f"unknown expert algorithm {self.algorithm!r}: "
                           f"use {alternatives([repr(o) for o in ALGORITHMS])}")
        if not 0 <= self.min_clearance_m < self.max_clearance_m:
            raise NoeError(f"need 0 <= min_clearance_m < max_clearance_m, got "
                           f"{self.min_clearance_m} and {self.max_clearance_m}")

    @property
    def step_m(self) -> float:
        """Arc length between output samples."""
        return self.cruise_speed_mps * self.time_step_s

    @property
    def descent_limit_rad(self) -> float:
        """Steepest descent angle allowed."""
        return self.max_climb_rad if self.max_descent_rad is None else self.max_descent_rad

    @property
    def owen_climb_rad(self) -> float:
        """The one flight-path angle of OMPL's Owen space (symmetric): the smaller of the two limits."""
        return min(self.max_climb_rad, self.descent_limit_rad)


@dataclass(frozen=True)
class DataConfig:
    """How expert paths become training samples (paper Section 3.1)."""

    trajectories: int = 1200
    """Expert paths to collect on the training quarter."""
    min_pair_distance_m: float = 50.0
    """Start and goal are at least this far apart."""
    max_pair_distance_m: float = 150.0
    """... and at most this far (keeps paths near the heading horizon)."""
    spacing_m: float = 10.0
    """d: arc length between samples along a path, in metres."""
    horizon_steps: int = 750
    """H: raw path steps ahead for the heading vector (112.5 m at 0.15 m a step)."""
    n_waypoints: int = 10
    """N_T: label positions per sample."""
    heading_scale: float = 100.0
    """h_const: heading vectors are divided by this."""
    log_depth_scale: float = 10.0
    """Log depth images are divided by this."""
    expert_time_s: float = 10.0
    """Expert budget per trajectory during collection (with ``expert_iterations``: only a cap)."""
    edge_margin_m: float = 30.0
    """Starts and goals keep this far from the map's edge, so the cameras see terrain, not its end."""
    expert_iterations: int | None = None
    """RRT* iterations per trajectory. A fixed count makes the dataset the same on an idle and a
    busy machine (a time budget buys fewer iterations under load); ``expert_time_s`` then only
    caps a search the load slows down badly. None: the time budget alone."""
    sample_step_m: float | None = None
    """Arc length between the start positions of samples along a path; the labels stay
    ``spacing_m`` apart whatever this is, so denser samples give more views of the same paths for
    the same expert time. None: ``spacing_m`` (the paper's one sample every d)."""
    steep_trajectories: int = 0
    """Expert paths collected besides on a second, steep generated terrain and trained on with the
    first's: a policy that has seen only gentle slopes misjudges the hillsides of a real mountain
    DEM. 0: the one terrain (the paper's)."""
    steep_relief_m: float = 140.0
    """Relief of that terrain, chosen for slopes like a real mountain DEM's at the default grid."""

    def __post_init__(self) -> None:
        _positive(self, "trajectories", "min_pair_distance_m", "spacing_m", "horizon_steps",
                  "n_waypoints", "heading_scale", "log_depth_scale", "expert_time_s")
        if not self.edge_margin_m >= 0:
            raise NoeError(f"DataConfig.edge_margin_m must be non-negative, got {self.edge_margin_m!r}")
        if self.steep_trajectories < 0 or not self.steep_relief_m > 0:
            raise NoeError(f"need steep_trajectories >= 0 and steep_relief_m > 0, got {self.steep_trajectories!r} "
                           f"and {self.steep_relief_m!r}")
        for name in ("expert_iterations", "sample_step_m"):
            value = getattr(self, name)
            if value is not None and not value > 0:
                raise NoeError(f"DataConfig.{name} must be None or positive, got {value!r}")

    @property
    def sample_every_m(self) -> float:
        """Arc length between sample start positions."""
        return self.spacing_m if self.sample_step_m is None else self.sample_step_m


@dataclass(frozen=True)
class LossWeights:
    """The k's of the paper's six-term loss (Section 4.4), and of L_flyability."""

    bc: float = 0.5
    collision: float = 2.0
    altitude: float = 1.0
    depth: float = 1e6
    terrain: float = 1e3
    elevation: float = 1.0
    flyability: float = 0.0
    """Ours' waypoints kept within the vehicle's turn radius and climb and descent limits, per metre
    by which a segment breaks one (``models.policy.losses.l_flyability``); 0: the paper's six terms."""

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if not (math.isfinite(value) and value >= 0):
                raise NoeError(f"LossWeights.{f.name} must be a non-negative number, got {value!r}")


@dataclass(frozen=True)
class TrainConfig:
    """Optimisation (paper Section 4.4)."""

    epochs: int = 130
    """Joint training epochs (after the depth stage, if any)."""
    batch_size: int = 32
    """Samples per step and process."""
    lr: float = 1e-4
    """Initial learning rate, decayed linearly to zero over each stage."""
    weight_decay: float = 1e-5
    """Adam's weight decay."""
    val_fraction: float = 0.2
    """Share of the trajectories held out for validation."""
    dz_des_m: float = 6.0
    """Desired height above terrain for the self-supervised z loss."""
    wta_epsilon: float = 0.05
    """Relaxed winner-takes-all: weight spread over the losing modes."""
    seed: int = 0
    """Seed of the split, the initialisation and the shuffling."""
    loss_weights: LossWeights = field(default_factory=LossWeights)
    """The k's of the six terms."""
    stop_gradient_xy: bool = False
    """L_elevation and L_terrain look the terrain up at detached x, y, so they refine z only and
    x, y are left to L_bc (the paper's split: BC for the planar motion, self-supervision for z);
    without it the terrain's slope pulls waypoints sideways and back, and the paths come out short."""
    depth_epochs: int = 0
    """Epochs of a depth stage before the joint training: L_depth alone on the depth branch, which
    is then frozen (the paper's alternative to a large k_depth). 0: everything jointly from the start."""
    terrain_samples_per_segment: int = 0
    """L_terrain also at this many points evenly inside each straight segment of the path (vehicle
    to first waypoint, and between waypoints), so that the path as flown clears the terrain and
    not only its vertices d apart. 0: the waypoints alone (the paper's)."""
    clearance_radius_m: float = 0.0
    """L_elevation and L_terrain measure a waypoint's height above the highest ground within this
    horizontal radius (the terrain dilated by a disc) instead of the ground under it, so the
    clearance aimed at grows with the slope (by r tan(slope) on a plane) and covers the few metres
    by which a plan's terrain estimate far ahead is misplaced. L_altitude and the collision label
    keep the true ground. 0: the ground under the waypoint (the paper's)."""
    precision: Precision = "float32"
    """Arithmetic of the network's convolutions in training (``torch.autocast``): bfloat16 is faster on
    a CPU's AMX / AVX512-BF16 units and a GPU's tensor cores (on a CPU without them it is slower);
    weights, Adam, the MLP heads, the depth read-out and the losses stay float32, and inference and
    the ONNX export are float32 either way."""

    def __post_init__(self) -> None:
        _positive(self, "epochs", "batch_size", "lr")
        if not 0 < self.val_fraction < 1:
            raise NoeError(f"val_fraction must be in (0, 1), got {self.val_fraction}")
        if self.depth_epochs < 0 or self.terrain_samples_per_segment < 0:
            raise NoeError(f"need depth_epochs >= 0 and terrain_samples_per_segment >= 0, got {self.depth_epochs} "
                           f"and {self.terrain_samples_per_segment}")
        if not self.clearance_radius_m >= 0:
            raise NoeError(f"clearance_radius_m must be non-negative, got {self.clearance_radius_m!r}")
        if self.precision not in PRECISIONS:
            raise NoeError(f"unknown precision {self.precision!r}: "
                           f"use {alternatives([repr(o) for o in PRECISIONS])}")

    @property
    def total_epochs(self) -> int:
        """Depth stage and joint training together: what a finished checkpoint has done."""
        return self.depth_epochs + self.epochs


@dataclass(frozen=True)
class PolicyConfig:
    """The student network (paper Section 3.2)."""

    encoder: Encoder = "resnet50"
    """``resnet50``: torchvision's; ``narrow_resnet``: BasicBlocks at ``widths``, small enough for a CPU."""
    widths: tuple[int, int, int, int] = (64, 128, 256, 512)
    """Stage widths of the narrow encoders."""
    blocks: tuple[int, int, int, int] = (2, 2, 2, 2)
    """BasicBlocks per stage of the narrow encoder (ResNet18's layout by default)."""
    n_modes: int = 3
    """Candidate paths per plan."""
    attitude_dim: int = 2
    """Attitude input: (roll, pitch) in radians; yaw is absorbed by the yaw frame."""
    mlp_hidden: int = 256
    """Width of the attitude/heading embedding and the output MLP."""

    def __post_init__(self) -> None:
        _positive(self, "n_modes", "attitude_dim", "mlp_hidden")
        if len(self.widths) != 4 or len(self.blocks) != 4 or min(*self.widths, *self.blocks) < 1:
            raise NoeError(f"PolicyConfig needs 4 positive widths and blocks, got {self.widths} and {self.blocks}")


REMOVED_FIELDS: dict[str, dict[str, Any]] = {
    "data": {"depth_view_heights_m": None},
    "policy": {"depth_widths": None, "depth_ray_elevation": False, "planner_pool_grid": 1},
    "train": {"terrain_moves_xy": False, "elevation_below_weight": 1.0, "lr_schedule": "linear",
              "colour_jitter": 0.0, "pose_noise_rad": 0.0, "depth_view_share": 0.0},
}
"""Fields older datasets and checkpoints carry, with the value at which the code they steered did
nothing: such a file loads; one that used the field is refused (its code is gone)."""
LAST_COMMIT_WITH_REMOVED_FIELDS = "c09eb9c"
"""Where a file that used a removed field still loads."""


@dataclass(frozen=True)
class NoeConfig:
    """Everything a run depends on; saved in every dataset and checkpoint."""

    preset: PresetName
    camera: CameraConfig
    expert: ExpertConfig
    data: DataConfig
    policy: PolicyConfig
    train: TrainConfig

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_dict(cls, raw: dict[str, Any]) -> NoeConfig:
        """Rebuild from ``to_dict`` output (of this or an older version: a field it lacks takes its
        default); an unknown field, a missing section or a removed field in use is a clear error."""
        sections = [f.name for f in fields(cls) if f.name != "preset"]
        missing = [name for name in ("preset", *sections) if name not in raw]
        if missing:
            raise NoeError(f"configuration is incomplete or from another version: no {', '.join(missing)}")
        table = {name: _without_removed(name, raw[name]) for name in sections}
        return updated(defaults(raw["preset"]), table)


def _without_removed(section: str, values: Any) -> Any:
    """``values`` without the removed fields that hold their neutral value; refuses the others."""
    if not isinstance(values, dict):
        raise NoeError(f"configuration section {section} must be a table, got {values!r}")
    removed = REMOVED_FIELDS.get(section, {})
    for name, neutral in removed.items():
        if name in values and values[name] != neutral:
            raise NoeError(f"configuration {section}.{name} = {values[name]!r} is a lever noe no longer has (it "
                           f"gave no gain in the training study): only {neutral!r} loads; use noe at commit "
                           f"{LAST_COMMIT_WITH_REMOVED_FIELDS} for this file")
    return {name: value for name, value in values.items() if name not in removed}


def defaults(name: str = "paper") -> NoeConfig:
    """Every section at its dataclass defaults (the paper's values), named ``name``."""
    if name not in PRESET_NAMES:
        raise NoeError(f"unknown preset {name!r}: choose one of {', '.join(PRESET_NAMES)}")
    return NoeConfig(preset=name, camera=CameraConfig(), expert=ExpertConfig(),
                     data=DataConfig(), policy=PolicyConfig(), train=TrainConfig())


def load_preset(name: str) -> NoeConfig:
    """Preset ``name``: the defaults with ``models/presets/NAME.toml`` put in."""
    base = defaults(name)
    source = resources.files(__package__).joinpath("presets", f"{name}.toml")
    try:
        table = tomllib.loads(source.read_text(encoding="utf-8"))
    except (OSError, tomllib.TOMLDecodeError) as exc:
        raise NoeError(f"preset file {source} is unreadable: {exc}") from None
    return updated(base, table)


TABLE_1_EXPERT_TIME_S = 10.0
"""The expert's budget a pair that README's Table 1 was made with: ``noe evaluate``'s default."""

PRESETS: dict[str, NoeConfig] = {name: load_preset(name) for name in PRESET_NAMES}
"""The presets by name, read once at import."""


def preset(name: str, **overrides: Any) -> NoeConfig:
    """A preset by name, with top-level sections replaced (``preset("lite", train=...)``)."""
    if name not in PRESETS:
        raise NoeError(f"unknown preset {name!r}: choose one of {', '.join(PRESETS)}")
    unknown = set(overrides) - {f.name for f in fields(NoeConfig)}
    if unknown:
        raise NoeError(f"unknown configuration sections: {', '.join(sorted(unknown))}")
    return replace(PRESETS[name], **overrides)


def check_policy_camera(camera: CameraConfig) -> None:
    """Refuse, before any collection, images the policy cannot take: its encoders reduce an image
    32-fold, so both sides must be multiples of 32."""
    if camera.width % 32 or camera.height % 32:
        raise NoeError(f"camera.width and camera.height must be multiples of 32 (the policy's encoders reduce an "
                       f"image 32-fold), got {camera.width} x {camera.height}")
