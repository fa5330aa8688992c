"""The vehicles a request may name: each one's limits and layers over this server's terrain, the
policy pairs a server holds, and the scaled worlds in which a policy flies a vehicle larger (or
smaller) than the one it learned on.

- The server's expert configuration is the world of the vehicle it names (``ExpertConfig.vehicle``,
  ``paper`` unless configured otherwise); every other known profile (the built-ins and those
  ``noe serve --vehicle FILE.toml`` loaded) gets ``models.vehicle.expert_config_for`` over it, built on
  its first request and kept: its layers take about a second on a large map.
- A server holds one or more :class:`PolicyPair`: the primary one (``--bc``/``--ours``, by default the
  shipped paper pair), then each ``--policies`` folder, then, with the shipped paper pair, each
  ``models/checkpoints/<vehicle>/`` (a server given its own ``--bc``/``--ours`` serves only what it names).
  A request names ``bc`` or ``ours``; :func:`policy_choice` picks whose: the one trained for the
  request's vehicle first, else the first whose world scales to it.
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
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field

from models.config import ExpertConfig
from models.flight.scaled import unscaled
from models.policy.inference import PolicyPlanner
from models.vehicle import (
    BUILTIN,
    VehicleProfile,
    expert_config_for,
    scaled_terrain,
    training_world,
    world_scale,
)
from terrains import ElevationLayers, ElevationMap
from terrains.errors import NoeError, Refusal, alternatives

from .errors import RequestError
from .policy_runner import PolicyRunner
from .resolve import Resolver

MAX_SCALED_WORLDS = 2
"""Scaled worlds served at once beyond one for each pair other than the primary: each holds its own copy
of the terrain and its own renderer processes."""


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


@dataclass(frozen=True, eq=False)
class PolicyPair:
    """The policies of one folder (or ``--bc``/``--ours``), each with the world it was trained in."""

    policies: Mapping[str, PolicyPlanner]
    worlds: Mapping[str, VehicleProfile] = field(init=False)
    """Per policy, the vehicle it was trained for (``models.vehicle.training_world``)."""

    def __post_init__(self) -> None:
        object.__setattr__(self, "worlds", {name: training_world(p.config) for name, p in self.policies.items()})

    def trained_for(self, planner: str) -> str:
        """The profile ``planner`` learned to fly, at true size or scaled down (``ExpertConfig.vehicle``)."""
        return self.policies[planner].config.expert.vehicle


def policy_choice(planner: str, pairs: Sequence[PolicyPair], vehicle: VehicleProfile) -> tuple[PolicyPair, float]:
    """The pair whose ``planner`` flies ``vehicle``, and k: the first trained for it, else the first
    whose world scaled by k is the vehicle; where none is, a 400 saying, for each pair, what differs."""
    fits: list[tuple[PolicyPair, float]] = []
    refusals: list[str] = []
    for pair in pairs:
        if planner in pair.policies:
            k = world_scale(pair.worlds[planner], vehicle)
            if isinstance(k, Refusal):
                refusals.append(k.reason)
            else:
                fits.append((pair, k))
    own = [fit for fit in fits if fit[0].trained_for(planner) == vehicle.name]
    if own or fits:
        return (own or fits)[0]
    raise RequestError(f"{planner} cannot fly vehicle {vehicle.name!r}: {'; '.join(refusals)}; the expert can")


class ScaledPolicies:
    """Policy runners beside the primary pair's on this terrain: one per (pair, training world, k)
    asked for, on this terrain divided by k, at most ``most`` at once."""

    def __init__(self, emap: ElevationMap, make_runner: Callable[[ElevationMap, PolicyPair, str], PolicyRunner],
                 most: int = MAX_SCALED_WORLDS) -> None:
        """``make_runner(terrain, pair, world)``: ``pair``'s policies trained in ``world``, with renderers
        over ``terrain``."""
        self.emap = emap
        self._make_runner = make_runner
        self.most = most
        self._runners: dict[tuple[PolicyPair, str, float], PolicyRunner] = {}
        self._lock = threading.Lock()

    def runner(self, pair: PolicyPair, planner: str, k: float) -> PolicyRunner:
        """The runner of ``pair``'s ``planner`` in its world scaled by ``k`` (started on its first request:
        seconds)."""
        key = (pair, pair.worlds[planner].name, round(k, 9))
        with self._lock:
            runner = self._runners.get(key)
            if runner is None:
                if len(self._runners) >= self.most:
                    scales = ", ".join(f"{world} x{s:g}" for _, world, s in self._runners)
                    raise RequestError(f"this server flies its policies through at most {self.most} "
                                       f"scaled worlds at once ({scales})", 503)
                terrain = self.emap if unscaled(k) else scaled_terrain(self.emap, k)
                runner = self._runners[key] = self._make_runner(terrain, pair, key[1])
            return runner

    def close(self) -> None:
        with self._lock:
            for runner in self._runners.values():
                runner.close()
            self._runners.clear()
