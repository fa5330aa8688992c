"""Request resolution: a plan or flight request checked against the terrain and turned into world
coordinates, ready for a planner.

Two steps of bounds: the schema's per-field bounds (:func:`server.messages.check_bounds`, already
run on decoded requests, run again here for requests built in Python), then what depends on the
terrain: points on the map (:meth:`Resolver.ground_at`), altitudes above the ground and under the
ceiling (:meth:`Resolver.altitude`), observers on the map. New request fields get their schema
bound in ``server/messages.py`` and, if they are places, go through these two methods.
"""

from __future__ import annotations

import re
from collections.abc import Collection, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from models.config import ExpertConfig
from terrains import ElevationLayers, ElevationMap, Observer, check_observers
from terrains.errors import NoeError
from terrains.geo import point_xyz

from .errors import RequestError
from .messages import GoalPoint, GuardName, MessageError, Mode, StartPose, check_bounds

CEILING_LAYERS = 10.0
"""A start or goal may be at most this many upper elevation layers (10 x 15 m) above the map's
highest point: far above anything nap-of-the-earth, and low enough that every number in a plan
stays an ordinary float."""
POLICY_TIMEOUT_S = 10.0
"""Default budget of a policy answer: a 300 m rollout takes about a second, one plan tens of ms."""
REQUEST_ID = re.compile(r"[A-Za-z0-9_-]{1,64}")
"""A client-chosen request id names a zenoh key: letters, digits, ``-`` and ``_`` only."""


@dataclass(frozen=True)
class ResolvedPlan:
    """A request turned into world coordinates, ready for a planner."""

    planner: str
    start: np.ndarray
    """(3,) world start, z resolved."""
    goal: np.ndarray
    """(3,) world goal, z resolved."""
    start_yaw: float | None
    timeout_s: float
    include_images: bool
    seed: int
    observers: tuple[Observer, ...] = ()
    """Who the path hides from: the reply's exposure is measured against them, the expert plans with them."""
    mode: Mode = "rollout"
    """Policies: ``rollout`` or ``single``."""
    guard: GuardName = "map"
    """Policies: ``map``, ``onboard`` or ``none``."""
    request_id: str | None = None
    """The client's id, if it chose one."""
    vehicle: str = "paper"
    """The vehicle profile planned for (``server.vehicles``)."""


class Resolver:
    """Checks requests against one terrain and one vehicle's elevation layers over it."""

    def __init__(self, emap: ElevationMap, expert_config: ExpertConfig, layers: ElevationLayers) -> None:
        self.emap = emap
        self.expert_config = expert_config
        self.layers = layers

    def resolve(self, request: Any, planners: Collection[str], missing: Mapping[str, str]) -> ResolvedPlan:
        """World start and goal of a plan or flight request; bad values are a :class:`RequestError`.
        ``planners`` are those that can answer now, ``missing`` why the others cannot."""
        try:
            check_bounds(request)
        except MessageError as exc:
            raise RequestError(str(exc)) from None
        if request.planner not in planners:
            why = missing.get(request.planner, "not configured")
            raise RequestError(f"planner {request.planner!r} is not available: {why}", 503)
        start = self._point("start", request.start)
        goal = self._point("goal", request.goal)
        distance = float(np.hypot(*(goal[:2] - start[:2])))
        if distance < self.expert_config.goal_tolerance_m:
            raise RequestError(f"start and goal are {distance:.2f} m apart: nothing to plan")
        default = self.expert_config.time_budget_s if request.planner == "expert" else POLICY_TIMEOUT_S
        timeout = default if request.timeout_s is None else request.timeout_s
        request_id = getattr(request, "request_id", None)
        if request_id is not None and not REQUEST_ID.fullmatch(request_id):
            raise RequestError(f"request_id must be 1-64 letters, digits, '-' or '_', got {request_id[:70]!r}")
        return ResolvedPlan(request.planner, start, goal, getattr(request.start, "yaw", None), float(timeout),
                            bool(getattr(request, "include_images", False)), int(getattr(request, "seed", 0)),
                            self._observers(getattr(request, "observers", None)),
                            getattr(request, "mode", None) or "rollout", getattr(request, "guard", "map"), request_id,
                            self.expert_config.vehicle)

    def _observers(self, specs: list[Any] | None) -> tuple[Observer, ...]:
        """The request's observers, each on the map with a valid height and range, not too many."""
        try:
            places = [point_xyz(self.emap, f"observers[{i}]", o) for i, o in enumerate(specs or ())]
            return check_observers(self.emap, [Observer(x, y, o.height_m, o.range_m)
                                               for (x, y, _), o in zip(places, specs or (), strict=True)])
        except NoeError as exc:
            raise RequestError(f"observers: {exc}") from None

    @property
    def ceiling_m(self) -> float:
        """Highest altitude a request may name: ``CEILING_LAYERS`` upper layers over the highest point."""
        return float(self.emap.z_max) + CEILING_LAYERS * self.expert_config.max_clearance_m

    def ground_at(self, name: str, x: float, y: float) -> float:
        """Terrain height under ``(x, y)``, which must lie on the map (else a :class:`RequestError`)."""
        sx, sy = self.emap.size_m
        if not self.emap.contains(x, y):
            raise RequestError(f"{name} ({x:g}, {y:g}) is outside the map (0..{sx:g} m east, 0..{sy:g} m north)")
        return float(self.emap.elevation(x, y))

    def altitude(self, name: str, x: float, y: float, z: float | None) -> float:
        """``z`` checked to lie above the ground and under :attr:`ceiling_m`; ``None``: the middle
        of the elevation layers."""
        ground = self.ground_at(name, x, y)
        if z is None:
            return float(self.layers.middle(x, y))
        if z <= ground:
            raise RequestError(f"{name}.z = {z:g} m is under the terrain ({ground:.2f} m at ({x:g}, {y:g}))")
        if z > self.ceiling_m:
            raise RequestError(f"{name}.z = {z:g} m is above the ceiling of {self.ceiling_m:.2f} m (the map's "
                               f"highest point + {CEILING_LAYERS:g} x the {self.expert_config.max_clearance_m:g} m "
                               "upper layer)")
        return float(z)

    def _point(self, name: str, point: StartPose | GoalPoint) -> np.ndarray:
        """Map x, y, z of a point given as ``x, y[, z]`` or, on a geo-referenced terrain, ``lat, lon[, alt_m]``."""
        try:
            x, y, z = point_xyz(self.emap, name, point)
        except NoeError as exc:
            raise RequestError(str(exc)) from None
        return np.array([x, y, self.altitude(name, x, y, z)])
