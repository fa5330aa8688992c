"""The vehicles a request may name: each one's limits and layers over this server's terrain, and the
scaled worlds in which the policies fly a vehicle larger (or smaller) than the one they learned on.

- The server's expert configuration is the world of the vehicle it names (``ExpertConfig.vehicle``,
  ``paper`` unless configured otherwise); every other known profile (the built-ins and those
  ``noe serve --vehicle FILE.toml`` loaded) gets ``models.vehicle.expert_config_for`` over it, built on
  its first request and kept: its layers take about a second on a large map.
- A policy flies a vehicle only when the vehicle is the policy's training world scaled by k
  (``models.vehicle.world_scale``: every length times k, the angles the same). With k = 1 it flies on
  this terrain; otherwise the whole rollout (render, plan, guard, flyable curves, commits) runs in that
  world's own frame, on this terrain divided by k with renderers of its own
  (:class:`ScaledPolicies`), and the path comes back multiplied by k, to be checked at true scale
  against the vehicle's own limits (``models.flight.scaled``). A flight plans each step so and flies
  it at true size. Any other vehicle is refused with what differs; the expert still plans for it.
"""

from __future__ import annotations

import threading
from collections.abc import Callable, Iterable
from dataclasses import dataclass

from models.config import ExpertConfig
from models.vehicle import BUILTIN, VehicleProfile, expert_config_for, scaled_terrain, world_scale
from terrains import ElevationLayers, ElevationMap
from terrains.errors import NoeError, Refusal, alternatives

from .errors import RequestError
from .policy_runner import PolicyRunner
from .resolve import Resolver

MAX_SCALED_WORLDS = 2
"""Scaled worlds served at once: each holds its own copy of the terrain and its own renderer processes."""


@dataclass(frozen=True)
class VehicleWorld:
    """One vehicle over this server's terrain: its profile, its expert's limits, its layers."""

    profile: VehicleProfile
    expert: ExpertConfig
    layers: ElevationLayers
    resolver: Resolver
    """Checks a request for this vehicle (its band, its goal tolerance, its ceiling)."""

    @property
    def name(self) -> str:
        return self.profile.name


class Vehicles:
    """The known profiles and, built as they are first asked for, their worlds over one terrain."""

    def __init__(self, emap: ElevationMap, base: ExpertConfig, base_layers: ElevationLayers,
                 loaded: Iterable[VehicleProfile] = ()) -> None:
        """``base``: the server's expert configuration, the world of the vehicle it names; ``loaded``:
        profiles beyond the built-ins."""
        profiles = dict(BUILTIN)
        for profile in loaded:
            if profiles.get(profile.name, profile) != profile:
                raise NoeError(f"two vehicle profiles are named {profile.name!r}: give them different names")
            profiles[profile.name] = profile
        if base.vehicle not in profiles:
            raise NoeError(f"the expert configuration is for vehicle {base.vehicle!r}: load its profile "
                           "(noe serve --vehicle FILE.toml)")
        self.emap = emap
        self.base = base
        self.profiles = profiles
        """Every profile a request may name, by name."""
        self._worlds = {base.vehicle: VehicleWorld(profiles[base.vehicle], base, base_layers,
                                                   Resolver(emap, base, base_layers))}
        self._lock = threading.Lock()

    @property
    def names(self) -> list[str]:
        return list(self.profiles)

    @property
    def default(self) -> VehicleWorld:
        """The world of the server's own expert configuration."""
        return self._worlds[self.base.vehicle]

    def world(self, name: str) -> VehicleWorld:
        """The world of the vehicle ``name``; an unknown name is a 400 naming the known ones."""
        with self._lock:
            world = self._worlds.get(name)
            if world is None:
                world = self._worlds[name] = self._build(name)
            return world

    def _build(self, name: str) -> VehicleWorld:
        profile = self.profiles.get(name)
        if profile is None:
            raise RequestError(f"unknown vehicle {name!r}: use {alternatives(self.names)}")
        expert = expert_config_for(profile, self.base)
        layers = ElevationLayers.build(self.emap, expert.min_clearance_m, expert.max_clearance_m,
                                       expert.clearance_mode)
        return VehicleWorld(profile, expert, layers, Resolver(self.emap, expert, layers))


def policy_scale(planner: str, trained: VehicleProfile, vehicle: VehicleProfile) -> float:
    """k at which ``planner`` (trained in ``trained``) flies ``vehicle``; a vehicle that is not its
    world scaled is a 400 saying what differs."""
    k = world_scale(trained, vehicle)
    if isinstance(k, Refusal):
        raise RequestError(f"{planner} cannot fly vehicle {vehicle.name!r}: {k.reason}; the expert can")
    return k


class ScaledPolicies:
    """Policy runners on this terrain divided by k, one per (training world, k) asked for, at most
    :data:`MAX_SCALED_WORLDS` at once."""

    def __init__(self, emap: ElevationMap, make_runner: Callable[[ElevationMap, str], PolicyRunner]) -> None:
        """``make_runner(terrain, world)``: the policies trained in ``world``, with renderers over ``terrain``."""
        self.emap = emap
        self._make_runner = make_runner
        self._runners: dict[tuple[str, float], PolicyRunner] = {}
        self._lock = threading.Lock()

    def runner(self, world: str, k: float) -> PolicyRunner:
        """The runner of ``world`` scaled by ``k`` (started on its first request: seconds)."""
        key = (world, round(k, 9))
        with self._lock:
            runner = self._runners.get(key)
            if runner is None:
                if len(self._runners) >= MAX_SCALED_WORLDS:
                    scales = ", ".join(f"{name} x{s:g}" for name, s in self._runners)
                    raise RequestError(f"this server flies its policies through at most {MAX_SCALED_WORLDS} "
                                       f"scaled worlds at once ({scales})", 503)
                runner = self._runners[key] = self._make_runner(scaled_terrain(self.emap, k), world)
            return runner

    def close(self) -> None:
        with self._lock:
            for runner in self._runners.values():
                runner.close()
            self._runners.clear()
