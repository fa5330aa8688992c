"""Configuration: frozen dataclasses, validated on construction, with the ``lite`` and ``paper`` presets.

Every dataset and checkpoint stores the :class:`NoeConfig` it was made with (``asdict``), so a
run can be resumed or a model rebuilt from the file alone.

Choices the paper leaves open (also in README, "Method"):

- ``spacing_m`` (the paper's d = 10) is in metres of arc length. With N_T = 10 labels a plan then
  reaches 100 m ahead, which matches the paper's 50–100 m evaluation pairs and its ~51 m paths.
- ``horizon_steps`` (H = 750) counts raw expert steps of ``step_m`` = 0.15 m: 112.5 m ahead.
- Labels are the N_T positions *after* the current one (arc length s + k d, k = 1..N_T), padded
  with the path's last point; the current position would be a constant zero in the yaw frame.
- The ``lite`` network is a narrow ResNet (widths 16-128, one BasicBlock a stage): 0.84 M
  parameters, 10 MB checkpoints with Adam's state (budget 20 MB); at 64x64 on 2 CPU cores an
  epoch of 27 k samples takes about 70 s in the depth stage and 43 s in the joint training.
- ``dz_des`` = 6 m in ``paper`` (just above the expert's 5 m lower layer); ``lite`` aims at 2.5 m
  above the highest ground within 3 m (``clearance_radius_m``): on average 3.4 m above the ground
  under a waypoint on the default terrain, 4.4 m on the steep one and on the Jacksboro DEM.
- ``lite`` is the recipe of the training study (issue 18, README "Results", ``docs/results/``):
  1,200 trajectories (the paper's count) of a fixed 2000 RRT* iterations each (a collection
  independent of the machine's load) and 600 more on a steep generated terrain, a sample every
  5 m, a depth stage of 15 epochs shared by both methods and then frozen, 20 joint epochs, the
  stop-gradient on x, y in the terrain terms, L_terrain inside the segments, the clearance radius.
  The ``paper`` preset keeps the paper's recipe.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field, fields, replace
from typing import Any, Literal, get_args

from terrains.camera import CameraConfig
from terrains.errors import NoeError

Method = Literal["ours", "bc"]
Precision = Literal["float32", "bfloat16"]
PRECISIONS: tuple[Precision, ...] = get_args(Precision)
"""The values of ``TrainConfig.precision`` (the CLIs' choices)."""


def _positive(obj: object, *names: str) -> None:
    for name in names:
        value = getattr(obj, name)
        if not value > 0:
            raise NoeError(f"{type(obj).__name__}.{name} must be positive, got {value!r}")


@dataclass(frozen=True)
class ExpertConfig:
    """The OMPL expert (paper Section 4.2)."""

    turn_radius_m: float = 3.0
    """Minimum turn radius of the Dubins airplane."""
    max_climb_rad: float = 0.6
    """Maximum flight-path angle (the paper's "0.6 rad/s" read as an angle)."""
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
    clearance_mode: Literal["euclidean", "vertical"] = "euclidean"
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
    """Motion checks at most this far apart, whatever ``validity_resolution`` gives: 0.01 of the
    space's extent is 12 m over a whole 820 m map and 3 m over a 100 m request's search window,
    too coarse for a 10 m band over hills."""
    search_margin_m: float | None = 60.0
    """RRT* samples only inside the start/goal bounding box grown by this much (clipped to the
    map); None samples the whole map. Uniform samples over an 820 m map rarely land near a 100 m
    request, so a window makes RRT* converge many times faster; 60 m still allows wide detours."""
    algorithm: Literal["rrtstar", "rrtconnect"] = "rrtstar"
    """OMPL planner: RRT* (the paper's, anytime) or RRT-Connect (first solution only; the baseline)."""

    def __post_init__(self) -> None:
        _positive(self, "turn_radius_m", "max_climb_rad", "cruise_speed_mps", "range_m",
                  "validity_resolution", "time_step_s", "time_budget_s", "goal_tolerance_m",
                  "max_check_step_m")
        if not self.gamma >= 0:
            raise NoeError(f"ExpertConfig.gamma must be non-negative, got {self.gamma!r}")
        if self.search_margin_m is not None and not self.search_margin_m >= 0:
            raise NoeError(f"search_margin_m must be None or non-negative, got {self.search_margin_m!r}")
        if self.algorithm not in ("rrtstar", "rrtconnect"):
            raise NoeError(f"unknown expert algorithm {self.algorithm!r}: use 'rrtstar' or 'rrtconnect'")
        if not 0 <= self.min_clearance_m < self.max_clearance_m:
            raise NoeError(f"need 0 <= min_clearance_m < max_clearance_m, got "
                           f"{self.min_clearance_m} and {self.max_clearance_m}")

    @property
    def step_m(self) -> float:
        """Arc length between output samples."""
        return self.cruise_speed_mps * self.time_step_s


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
    ``spacing_m`` apart whatever this is. None: ``spacing_m`` (the paper's one sample every d)."""
    steep_trajectories: int = 0
    """Expert paths collected besides on a second, steep generated terrain (``steep_relief_m`` of
    relief) and trained on with the first's: the default terrain's slopes average 17 degrees, a real
    DEM's 31, and a policy that has seen only the first misjudges the second's hillsides (issue 18).
    0: the one terrain (the paper's)."""
    steep_relief_m: float = 140.0
    """Relief of that terrain: 140 m gives a mean slope of 31 degrees at the default 1 m grid."""
    depth_view_heights_m: tuple[float, float] | None = None
    """(low, high): each sample is rendered once more, for the depth stage alone, at its height plus
    U(low, high) m, same attitude, at least ``models.data.collect.DEPTH_VIEW_MIN_CLEARANCE_M`` above
    the ground. The path's own views sit where the expert flies, 8.5 m above the terrain on average;
    a depth branch trained on them alone reads the ground as nearer from higher up (10.7 m at the
    evaluation starts), and the elevation head inherits it (issue 18). The planner still trains on
    the path's views, labelled from the pose they were taken at. None: the path's views alone."""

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
        heights = self.depth_view_heights_m
        if heights is not None and not (len(heights) == 2 and all(map(math.isfinite, heights))
                                        and heights[0] <= heights[1]):
            raise NoeError(f"DataConfig.depth_view_heights_m must be None or finite (low, high) with low <= high, "
                           f"got {heights!r}")

    @property
    def sample_every_m(self) -> float:
        """Arc length between sample start positions."""
        return self.spacing_m if self.sample_step_m is None else self.sample_step_m


@dataclass(frozen=True)
class LossWeights:
    """The k's of the paper's six-term loss (Section 4.4)."""

    bc: float = 0.5
    collision: float = 2.0
    altitude: float = 1.0
    depth: float = 1e6
    terrain: float = 1e3
    elevation: float = 1.0


@dataclass(frozen=True)
class TrainConfig:
    """Optimisation (paper Section 4.4)."""

    epochs: int = 130
    batch_size: int = 32
    lr: float = 1e-4
    """Initial learning rate, decayed linearly to zero."""
    weight_decay: float = 1e-5
    val_fraction: float = 0.2
    dz_des_m: float = 6.0
    """Desired height above terrain for the self-supervised z loss."""
    wta_epsilon: float = 0.05
    """Relaxed winner-takes-all: weight spread over the losing modes."""
    seed: int = 0
    loss_weights: LossWeights = field(default_factory=LossWeights)
    stop_gradient_xy: bool = False
    """L_elevation and L_terrain look the terrain up at detached x, y, so they refine z only and
    x, y are left to L_bc (the paper's split: BC for the planar motion, self-supervision for z).
    False lets the terrain's slope move x, y too."""
    terrain_moves_xy: bool = False
    """With ``stop_gradient_xy``: L_terrain keeps its gradient in x, y, so a waypoint under the terrain
    may step sideways out of it as well as up, while L_elevation still refines z only (the pull
    towards low ground, which shortens the paths, comes from L_elevation)."""
    depth_epochs: int = 0
    """Epochs of a depth stage before the joint training: L_depth alone on the depth branch, which
    is then frozen (the paper's alternative to a large k_depth). 0: everything jointly from the start."""
    terrain_samples_per_segment: int = 0
    """L_terrain also at this many points evenly inside each straight segment of the path (vehicle
    to first waypoint, and between waypoints), so that the path as flown clears the terrain and
    not only its vertices 10 m apart. 0: the waypoints alone (the paper's)."""
    elevation_below_weight: float = 1.0
    """L_elevation's weight on waypoints below ``dz_des`` relative to those above it (an expectile
    loss): 1 is the paper's squared error, which aims each waypoint at the *mean* of where the
    terrain may be; w > 1 aims at the w / (1 + w) expectile, so a waypoint the network is unsure of
    keeps more clearance and one it is sure of may still fly at ``dz_des``."""
    clearance_radius_m: float = 0.0
    """L_elevation and L_terrain measure a waypoint's height above the highest ground within this
    horizontal radius (the terrain dilated by a disc) instead of the ground under it, so the
    clearance aimed at grows with the slope (by r tan(slope) on a plane) and covers the few metres
    by which the terrain under a plan 50-100 m ahead is misplaced. L_altitude and the collision
    label keep the true ground. 0: the ground under the waypoint (the paper's)."""
    lr_schedule: Literal["linear", "cosine"] = "linear"
    """Decay of the learning rate to zero over each stage: linear (the paper's) or cosine."""
    colour_jitter: float = 0.0
    """Augmentation of the joint training (the depth stage sees the images as rendered): brightness
    and contrast of both images scaled by factors drawn uniformly from 1 +- this (the same for the
    pair: one camera, one light). 0: none."""
    pose_noise_rad: float = 0.0
    """Augmentation of the joint training: Gaussian noise of this standard deviation on the roll
    and pitch inputs and on the heading's bearing. 0: none."""
    depth_view_share: float = 0.0
    """Augmentation of the joint training on data with depth views (``DataConfig.depth_view_heights_m``):
    this share of the samples, drawn anew each step, reaches the planner from its depth view (the
    same place raised -2..4 m, its labels and heading moved with it), so the planner learns how high
    it is from what it sees instead of assuming the expert's height. 0: the path's views alone."""
    precision: Precision = "float32"
    """Arithmetic of the network's convolutions in training (``torch.autocast``): bfloat16 runs them
    on a CPU's AMX / AVX512-BF16 units or a GPU's tensor cores (on a CPU without them it is slower);
    weights, Adam, the MLP heads, the depth read-out and the losses stay float32, and inference and
    the ONNX export are float32 either way."""

    def __post_init__(self) -> None:
        _positive(self, "epochs", "batch_size", "lr", "elevation_below_weight")
        if not 0 < self.val_fraction < 1:
            raise NoeError(f"val_fraction must be in (0, 1), got {self.val_fraction}")
        if self.terrain_samples_per_segment < 0:
            raise NoeError(f"terrain_samples_per_segment must be non-negative, got {self.terrain_samples_per_segment}")
        if not self.clearance_radius_m >= 0:
            raise NoeError(f"clearance_radius_m must be non-negative, got {self.clearance_radius_m!r}")
        if self.depth_epochs < 0 or not 0 <= self.colour_jitter < 1 or self.pose_noise_rad < 0:
            raise NoeError(f"need depth_epochs >= 0, 0 <= colour_jitter < 1 and pose_noise_rad >= 0, got "
                           f"{self.depth_epochs}, {self.colour_jitter} and {self.pose_noise_rad}")
        if not 0 <= self.depth_view_share <= 1:
            raise NoeError(f"depth_view_share must be in [0, 1], got {self.depth_view_share!r}")
        if self.lr_schedule not in ("linear", "cosine"):
            raise NoeError(f"unknown lr_schedule {self.lr_schedule!r}: use 'linear' or 'cosine'")
        if self.precision not in PRECISIONS:
            raise NoeError(f"unknown precision {self.precision!r}: use 'float32' or 'bfloat16'")

    @property
    def total_epochs(self) -> int:
        """Depth stage and joint training together: what a finished checkpoint has done."""
        return self.depth_epochs + self.epochs


@dataclass(frozen=True)
class PolicyConfig:
    """The student network (paper Section 3.2)."""

    encoder: Literal["resnet50", "narrow_resnet"] = "resnet50"
    """``resnet50``: torchvision's; ``narrow_resnet``: BasicBlocks at ``widths``."""
    widths: tuple[int, int, int, int] = (64, 128, 256, 512)
    """Stage widths of the narrow encoders."""
    depth_widths: tuple[int, int, int, int] | None = None
    """Stage widths of the depth branch's narrow encoder, when they differ from ``widths``: depth
    underfits at the lite widths, and a wider depth branch costs only in the depth stage (the joint
    training reads a frozen branch's depth, computed once per sample)."""
    blocks: tuple[int, int, int, int] = (2, 2, 2, 2)
    """BasicBlocks per stage of the narrow encoder (ResNet18's layout by default)."""
    n_modes: int = 3
    """Candidate paths per plan."""
    attitude_dim: int = 2
    """Attitude input: (roll, pitch) in radians; yaw is absorbed by the yaw frame."""
    mlp_hidden: int = 256
    """Width of the attitude/heading embedding and the output MLP."""
    depth_ray_elevation: bool = False
    """The depth branch also reads, for every pixel, the sine of its ray's elevation (from the roll,
    pitch and the camera's mount): over flat ground at height h a pixel's range is h over minus that
    sine, so the branch need not find the horizon in the image, and the tilted camera, which rarely
    sees it, gets its attitude too. False: the images alone (the paper's)."""
    planner_pool_grid: int = 1
    """The planning branch's last feature map is averaged over a g x g grid of cells and flattened,
    so the MLP learns *where* in the image a feature is (a hill left or right of the path, near or
    far); 1 is the paper's global average pool. The map is the image / 32, so g must divide it."""

    @property
    def depth_branch_widths(self) -> tuple[int, int, int, int]:
        """The depth branch's encoder widths: ``depth_widths``, else ``widths``."""
        return self.widths if self.depth_widths is None else self.depth_widths

    def __post_init__(self) -> None:
        _positive(self, "n_modes", "attitude_dim", "mlp_hidden", "planner_pool_grid")
        depth_widths = self.depth_branch_widths
        if len(self.widths) != 4 or len(self.blocks) != 4 or len(depth_widths) != 4 \
                or min(*self.widths, *depth_widths, *self.blocks) < 1:
            raise NoeError(f"PolicyConfig needs 4 positive widths, depth widths and blocks, got {self.widths}, "
                           f"{self.depth_widths} and {self.blocks}")


@dataclass(frozen=True)
class NoeConfig:
    """Everything a run depends on; saved in every dataset and checkpoint."""

    preset: Literal["lite", "paper"]
    camera: CameraConfig
    expert: ExpertConfig
    data: DataConfig
    policy: PolicyConfig
    train: TrainConfig

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_dict(cls, raw: dict[str, Any]) -> NoeConfig:
        """Rebuild from ``to_dict`` output; unknown or missing keys are a clear error."""
        try:
            train = dict(raw["train"])
            train["loss_weights"] = LossWeights(**train.get("loss_weights", {}))
            policy = dict(raw["policy"])
            policy["widths"] = tuple(policy["widths"])
            policy["blocks"] = tuple(policy["blocks"])
            if policy.get("depth_widths") is not None:
                policy["depth_widths"] = tuple(policy["depth_widths"])
            data = dict(raw["data"])
            if data.get("depth_view_heights_m") is not None:
                data["depth_view_heights_m"] = tuple(data["depth_view_heights_m"])
            return cls(
                preset=raw["preset"],
                camera=CameraConfig(**raw["camera"]),
                expert=ExpertConfig(**raw["expert"]),
                data=DataConfig(**data),
                policy=PolicyConfig(**policy),
                train=TrainConfig(**train),
            )
        except (KeyError, TypeError) as exc:
            raise NoeError(f"configuration is incomplete or from another version: {exc}") from None


PRESETS: dict[str, NoeConfig] = {
    "paper": NoeConfig(
        preset="paper",
        camera=CameraConfig(width=224, height=224),
        expert=ExpertConfig(),
        data=DataConfig(),
        policy=PolicyConfig(),
        train=TrainConfig(),
    ),
    "lite": NoeConfig(
        preset="lite",
        camera=CameraConfig(width=64, height=64),
        expert=ExpertConfig(time_budget_s=10.0),
        data=DataConfig(trajectories=1200, expert_iterations=2000, expert_time_s=300.0, sample_step_m=5.0,
                        steep_trajectories=600),
        policy=PolicyConfig(encoder="narrow_resnet", widths=(16, 32, 64, 128), blocks=(1, 1, 1, 1), mlp_hidden=128),
        train=TrainConfig(epochs=20, lr=1e-3, depth_epochs=15, stop_gradient_xy=True, dz_des_m=2.5,
                          terrain_samples_per_segment=4, clearance_radius_m=3.0),
    ),
}


def preset(name: str, **overrides: Any) -> NoeConfig:
    """A preset by name, with top-level sections replaced (``preset("lite", train=...)``)."""
    if name not in PRESETS:
        raise NoeError(f"unknown preset {name!r}: choose one of {', '.join(PRESETS)}")
    unknown = set(overrides) - {f.name for f in fields(NoeConfig)}
    if unknown:
        raise NoeError(f"unknown configuration sections: {', '.join(sorted(unknown))}")
    return replace(PRESETS[name], **overrides)


def with_image_size(config: NoeConfig, size: int) -> NoeConfig:
    """``config`` with square camera images of ``size`` pixels (the lite preset's 64, the paper's 224):
    the policy's encoders reduce an image 32-fold, so ``size`` must be a multiple of 32, refused here
    rather than after a collection."""
    if size < 32 or size % 32:
        raise NoeError(f"image size must be a positive multiple of 32 (the encoders reduce it 32-fold), got {size}")
    return replace(config, camera=replace(config.camera, width=size, height=size))
