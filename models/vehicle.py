"""Vehicle profiles: the aircraft a plan is for — its turn radius, climb and descent limits, speed,
clearance band, planning horizon and camera mounting — and the expert configuration each implies.

Two built-ins, more from TOML files (``load_vehicle``, ``--vehicle NAME|FILE.toml``; docs/vehicles.md),
among them those shipped in ``models/vehicles/`` and loadable by name (``paper-x22``: the paper's
vehicle at the fixed-wing's turn radius, every length times 22.2, for the policies' scaled worlds):

- ``paper``: the seed paper's vehicle, scaled down with its terrain (3 m, 0.6 rad, 5 m/s, a 5-15 m
  band). Its expert configuration is exactly :class:`models.config.ExpertConfig`'s default, so every
  number measured before profiles existed stays the same.
- ``fixed-wing``: a small real fixed-wing at true scale; each figure's source is on its field below.

How a profile becomes the expert's configuration (:func:`expert_config_for`): the limits are copied
(turn radius, climb and descent, speed, band), and the expert's search lengths, tuned for the paper
vehicle, follow the vehicle. The motion-check step, the search margin around start and goal, the
goal tolerance and the output's sample spacing scale with the ratio k of the turn radii: the turn
radius is the length the Owen (Dubins airplane) curves are made of, so a vehicle that is the paper's
scaled by k gets the paper's search scaled by k, the same plans in its units, and the NOE cost's
altitude trade unchanged (``beta * sum z`` counts one sample per ``step_m``, so the cost per metre at
height k h is the paper's at h). The RRT* range scales with the band's thickness times the climb
angle instead (k for a scaled copy too): how far a motion toward a random sample stays between the
layers over the same ground shrinks with a band thinner for the vehicle's size and with a shallower
climb (a heuristic; docs/vehicles.md has the measurements). Budgets, weights, the algorithm and the
clearance mode are the base configuration's.

OMPL's ``OwenStateSpace`` has one flight-path angle, up and down alike. A profile whose climb and
descent limits differ is planned with the smaller (the Owen space, the flyable paths, the guards'
profiles), and the independent verification checks climbs against the climb limit and descents
against the descent limit.

A policy is trained for one vehicle, its world (:func:`training_world`, read from the configuration
its checkpoint stores). A vehicle whose every length is that world's times k, angles unchanged
(:func:`world_scale`), flies it in the world's own frame, over the terrain divided by k
(:func:`scaled_terrain`); any other vehicle it cannot fly.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass, fields, replace
from pathlib import Path
from typing import Any

import numpy as np
import tomllib

from terrains.camera import CameraConfig
from terrains.elevation_map import ElevationMap
from terrains.errors import NoeError, Refusal, alternatives

from .config import DataConfig, ExpertConfig, NoeConfig


class VehicleError(NoeError):
    """A profile that contradicts itself, a broken profile file, or an unknown profile name."""


@dataclass(frozen=True)
class VehicleProfile:
    """One aircraft's limits, as the expert, the verification, the guards and the flights use them."""

    name: str
    """What requests and replies call it."""
    turn_radius_m: float
    """Minimum turn radius at cruise speed."""
    max_climb_rad: float
    """Steepest flight-path angle upwards."""
    max_descent_rad: float
    """Steepest flight-path angle downwards (a positive number)."""
    cruise_speed_mps: float
    """The constant speed plans are flown and sampled at."""
    min_clearance_m: float
    """The lower layer: the least clearance above the terrain a plan keeps (Euclidean, ``terrains.layers``)."""
    max_clearance_m: float
    """The upper layer: the most clearance above the terrain a plan may take."""
    horizon_m: float
    """How far ahead one plan reaches (the policy's N_T waypoints d apart)."""
    camera_tilt_deg: float = CameraConfig.tilt_deg
    """Downward pitch of the second camera from the forward one (the policies were trained with 30)."""
    camera_fov_deg: float = CameraConfig.fov_deg
    """Vertical field of view of both cameras."""

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name.strip() or self.name != self.name.strip():
            raise VehicleError(f"VehicleProfile.name must be a non-empty name without outer spaces, got {self.name!r}")
        for f in fields(self):
            if f.name == "name":
                continue
            value = getattr(self, f.name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
                raise VehicleError(f"VehicleProfile.{f.name} must be a finite number, got {value!r}")
            object.__setattr__(self, f.name, float(value))
        for name in ("turn_radius_m", "cruise_speed_mps", "horizon_m"):
            if not getattr(self, name) > 0:
                raise VehicleError(f"VehicleProfile.{name} must be positive, got {getattr(self, name)!r}")
        for name in ("max_climb_rad", "max_descent_rad"):
            if not 0 < getattr(self, name) < math.pi / 2:  # at or past vertical is no flight-path angle
                raise VehicleError(f"VehicleProfile.{name} must be in (0, pi/2) rad, got {getattr(self, name)!r}")
        if not self.min_clearance_m >= 0:
            raise VehicleError(f"VehicleProfile.min_clearance_m must be non-negative, got {self.min_clearance_m!r}")
        if not self.max_clearance_m > self.min_clearance_m:
            raise VehicleError(f"VehicleProfile.max_clearance_m ({self.max_clearance_m!r}) must be above "
                               f"min_clearance_m ({self.min_clearance_m!r})")
        if not 0 <= self.camera_tilt_deg <= 90:
            raise VehicleError(f"VehicleProfile.camera_tilt_deg must be in [0, 90], got {self.camera_tilt_deg!r}")
        if not 0 < self.camera_fov_deg < 180:
            raise VehicleError(f"VehicleProfile.camera_fov_deg must be in (0, 180), got {self.camera_fov_deg!r}")

    @classmethod
    def from_mapping(cls, raw: dict[str, Any], where: str) -> VehicleProfile:
        """A profile from a TOML table; unknown or missing keys are one-line errors naming ``where``."""
        names = {f.name for f in fields(cls)}
        required = {f.name for f in fields(cls) if f.name not in _OPTIONAL}
        unknown = sorted(set(raw) - names)
        missing = sorted(required - set(raw))
        if unknown or missing:
            parts = ([f"unknown keys {', '.join(unknown)}"] if unknown else []) + \
                    ([f"missing keys {', '.join(missing)}"] if missing else [])
            raise VehicleError(f"vehicle profile {where}: {'; '.join(parts)} (keys: {', '.join(sorted(names))})")
        try:
            return cls(**raw)
        except VehicleError as exc:
            raise VehicleError(f"vehicle profile {where}: {exc}") from None


_OPTIONAL = ("camera_tilt_deg", "camera_fov_deg")

_PAPER_EXPERT = ExpertConfig()
_PAPER_DATA = DataConfig()

PAPER = VehicleProfile(
    name="paper",
    turn_radius_m=_PAPER_EXPERT.turn_radius_m,
    max_climb_rad=_PAPER_EXPERT.max_climb_rad,
    max_descent_rad=_PAPER_EXPERT.descent_limit_rad,
    cruise_speed_mps=_PAPER_EXPERT.cruise_speed_mps,
    min_clearance_m=_PAPER_EXPERT.min_clearance_m,
    max_clearance_m=_PAPER_EXPERT.max_clearance_m,
    horizon_m=_PAPER_DATA.n_waypoints * _PAPER_DATA.spacing_m,
)
"""The seed paper's vehicle: 3 m, 0.6 rad both ways, 5 m/s, 5-15 m, 100 m ahead (10 waypoints 10 m apart)."""

FIXED_WING = VehicleProfile(
    name="fixed-wing",
    turn_radius_m=66.67,
    max_climb_rad=0.15,
    max_descent_rad=0.15,
    cruise_speed_mps=15.0,
    min_clearance_m=50.0,
    max_clearance_m=120.0,
    horizon_m=2000.0,
)
"""A small real fixed-wing (a 2-3 m span survey aircraft), at true scale:

- turn radius 66.67 m: ethz-asl/terrain-navigation's default (66.7 m; its paths start and end in
  loiter circles of 66.67 m), which its authors flew on such an aircraft in the Alps;
- climb and descent 0.15 rad: terrain-navigation's maximum flight-path angle (its Dubins airplane is
  symmetric). PX4's fixed-wing defaults allow more (FW_T_CLMB_MAX and FW_T_SINK_MAX 5 m/s at
  FW_AIRSPD_TRIM 15 m/s: 0.34 rad), so 0.15 leaves the margin a planner should;
- cruise 15 m/s: PX4's FW_AIRSPD_TRIM default, the low end of the 15-20 m/s such aircraft cruise at
  (a firmware default, not one airframe's figure: set your own in a TOML profile);
- band 50-120 m: terrain-navigation's full-scale lower layer (d = 50 m, Euclidean) and the 120 m
  ceiling of the EU's open category (Regulation (EU) 2019/947), which terrain-navigation uses as its
  upper layer;
- horizon 2 km: our choice, 30 turn radii ahead, as the paper's 100 m is 33 of its 3 m radii, so a
  plan still has room for the same detours; the cameras are the paper's (the policies' training).
"""

BUILTIN: dict[str, VehicleProfile] = {p.name: p for p in (PAPER, FIXED_WING)}
"""The built-in profiles by name."""


SHIPPED_DIR = Path(__file__).resolve().parent / "vehicles"
"""Profile files shipped with noe, each loadable by its name (``paper-x22``: ``vehicles/paper-x22.toml``)."""


def shipped_vehicles() -> list[str]:
    """The names of the shipped profile files."""
    return sorted(path.stem for path in SHIPPED_DIR.glob("*.toml"))


def load_vehicle(name_or_path: str | Path) -> VehicleProfile:
    """A built-in profile by name, a shipped profile file by its name (:data:`SHIPPED_DIR`), or one
    from a TOML file (a path, or any name ending in ``.toml``)."""
    text = str(name_or_path)
    if text in BUILTIN:
        return BUILTIN[text]
    path = SHIPPED_DIR / f"{text}.toml" if text in shipped_vehicles() else Path(text)
    if not (text.endswith(".toml") or path.is_file()):
        known = [*BUILTIN, *shipped_vehicles(), "a profile .toml file"]
        raise VehicleError(f"unknown vehicle {text!r}: use one of {alternatives(known)}")
    try:
        raw = tomllib.loads(path.read_text())
    except OSError as exc:
        raise VehicleError(f"vehicle profile {path} cannot be read: {exc.strerror or exc}") from None
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise VehicleError(f"vehicle profile {path} is not valid TOML: {exc}") from None
    profile = VehicleProfile.from_mapping(raw, str(path))
    if profile.name in BUILTIN and profile != BUILTIN[profile.name]:
        raise VehicleError(f"vehicle profile {path}: name {profile.name!r} is a built-in profile's; give it another")
    return profile


def length_scale(profile: VehicleProfile, base: ExpertConfig) -> float:
    """How many times larger the profile's vehicle is than the one ``base`` was tuned for (turn radii)."""
    return profile.turn_radius_m / base.turn_radius_m


def expert_config_for(profile: VehicleProfile, base: ExpertConfig | None = None) -> ExpertConfig:
    """The expert configuration for ``profile``: its limits, and ``base``'s search lengths scaled to it
    (``base``: default the paper's; its budget, weights, algorithm and clearance mode kept)."""
    base = ExpertConfig() if base is None else base
    k = length_scale(profile, base)
    limits = replace(
        base,
        vehicle=profile.name,
        vehicle_scale=1.0,
        turn_radius_m=profile.turn_radius_m,
        max_climb_rad=profile.max_climb_rad,
        max_descent_rad=None if profile.max_descent_rad == profile.max_climb_rad else profile.max_descent_rad,
        cruise_speed_mps=profile.cruise_speed_mps,
        min_clearance_m=profile.min_clearance_m,
        max_clearance_m=profile.max_clearance_m,
    )
    band = (limits.max_clearance_m - limits.min_clearance_m) / (base.max_clearance_m - base.min_clearance_m)
    return replace(
        limits,
        range_m=base.range_m * band * (limits.owen_climb_rad / base.owen_climb_rad),
        max_check_step_m=base.max_check_step_m * k,
        search_margin_m=None if base.search_margin_m is None else base.search_margin_m * k,
        goal_tolerance_m=base.goal_tolerance_m * k,
        time_step_s=base.time_step_s * k * (base.cruise_speed_mps / profile.cruise_speed_mps),
    )


SCALE_TOLERANCE = 1e-6
"""Relative slack when a vehicle's lengths are compared with a world's times k (rounding in a TOML file)."""
LENGTHS = ("turn_radius_m", "min_clearance_m", "max_clearance_m", "horizon_m")
"""The profile's lengths: a scaled copy has each times the same k."""
ANGLES = ("max_climb_rad", "max_descent_rad", "camera_tilt_deg", "camera_fov_deg")
"""The profile's angles: a scaled copy keeps each. The cruise speed is free: any speed is the world's
with time scaled, and a policy plans positions, not times."""


def world_of(profile: VehicleProfile, base: ExpertConfig) -> tuple[VehicleProfile, float]:
    """``profile`` scaled down to ``base``'s turn radius, and k, how many times smaller it is: every
    length divided by k, the angles and the speed kept, named ``NAME/k``."""
    k = length_scale(profile, base)
    lengths = {name: getattr(profile, name) / k for name in LENGTHS}
    return replace(profile, name=profile.name if k == 1 else f"{profile.name}/{k:.4g}", **lengths), k


def training_config_for(profile: VehicleProfile, config: NoeConfig) -> NoeConfig:
    """``config`` (a preset tuned for the paper's vehicle) for policies that fly ``profile``.

    They learn in the profile's world scaled down to the preset's turn radius (:func:`world_of`), as
    the paper scales its own vehicle down with its terrain: there every length the preset tunes for
    that radius (the data's pair distances and sample steps, the losses' aimed height, clearance
    radius and barrier, the cameras' depth range) keeps its meaning, while the band, the climb limits
    and the horizon are the profile's. A checkpoint of it records the profile and k
    (``ExpertConfig.vehicle_scale``) and flies the profile through that world (:func:`world_scale`).
    For ``paper`` itself it is ``config`` unchanged."""
    world, k = world_of(profile, config.expert)
    expert = replace(expert_config_for(world, config.expert), vehicle=profile.name, vehicle_scale=k)
    data = replace(config.data, spacing_m=world.horizon_m / config.data.n_waypoints)
    camera = replace(config.camera, tilt_deg=profile.camera_tilt_deg, fov_deg=profile.camera_fov_deg)
    return replace(config, expert=expert, data=data, camera=camera)


def true_size_expert(expert: ExpertConfig, profiles: Iterable[VehicleProfile] = ()) -> ExpertConfig:
    """The expert configuration of the vehicle that ``expert`` (a policy's training world) names, at
    true size: ``expert`` itself for a vehicle's own world, else :func:`expert_config_for` the named
    profile (among ``profiles``, the built-ins and the shipped ones) over it."""
    if expert.vehicle_scale == 1:
        return expert
    named = {p.name: p for p in profiles}
    profile = named[expert.vehicle] if expert.vehicle in named else load_vehicle(expert.vehicle)
    return expert_config_for(profile, expert)


def training_world(config: NoeConfig) -> VehicleProfile:
    """The vehicle a policy was trained for, from the configuration its checkpoint stores: the expert's
    limits and band, the reach of its N_T waypoints d apart, its cameras (the shipped ones: ``paper``);
    a world scaled down from a profile (``ExpertConfig.vehicle_scale``) is named ``NAME/k``."""
    expert = config.expert
    name = expert.vehicle if expert.vehicle_scale == 1 else f"{expert.vehicle}/{expert.vehicle_scale:.4g}"
    return VehicleProfile(
        name=name, turn_radius_m=expert.turn_radius_m, max_climb_rad=expert.max_climb_rad,
        max_descent_rad=expert.descent_limit_rad, cruise_speed_mps=expert.cruise_speed_mps,
        min_clearance_m=expert.min_clearance_m, max_clearance_m=expert.max_clearance_m,
        horizon_m=config.data.n_waypoints * config.data.spacing_m,
        camera_tilt_deg=config.camera.tilt_deg, camera_fov_deg=config.camera.fov_deg)


def world_scale(world: VehicleProfile, vehicle: VehicleProfile) -> float | Refusal:
    """k where ``vehicle`` is ``world`` with every length times k and every angle the same; otherwise
    why a policy trained in ``world`` cannot fly it (what differs, in one line)."""
    k = vehicle.turn_radius_m / world.turn_radius_m
    wrong = [f"{name} {getattr(vehicle, name):g} against {getattr(world, name):g} x{k:.3g}" for name in LENGTHS[1:]
             if not math.isclose(getattr(vehicle, name), k * getattr(world, name), rel_tol=SCALE_TOLERANCE)]
    wrong += [f"{name} {getattr(vehicle, name):g} against {getattr(world, name):g}" for name in ANGLES
              if not math.isclose(getattr(vehicle, name), getattr(world, name), rel_tol=SCALE_TOLERANCE)]
    if wrong:
        return Refusal(f"vehicle {vehicle.name!r} is not the policy's world {world.name!r} scaled: turn radius "
                       f"x{k:.3g} but {', '.join(wrong)}")
    return k


def scaled_terrain(emap: ElevationMap, k: float) -> ElevationMap:
    """The terrain as a world k times smaller sees it: every length (grid spacing, heights) divided by
    k. A vehicle that is a policy's world scaled by k flies the policy on it; the geo-reference stays
    with the true map."""
    return ElevationMap(emap.elevations / np.float32(k), emap.resolution_m / k)
