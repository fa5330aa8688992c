"""The NOE cost of the paper's Eq. 1, ``alpha * length + beta * sum_t z(t)``, as an OMPL objective,
with an optional exposure term ``+ gamma * exposed length`` when observers are given.

Which time stamps the sum runs over, and from which datum z is measured, the paper leaves open.
Our choice:

- The sum runs over the output path's constant-speed time stamps, one every ``step_m`` = 0.15 m
  (5 m/s x 0.03 s), so along a segment of length ``L`` it equals ``integral z ds / step_m``.
  Along an Owen (Dubins airplane) segment z changes linearly with arc length, so the integral is
  ``L * (z_a + z_b) / 2``: one ``distance`` call per motion, no interpolation (tested).
- z is measured from the terrain's lowest point (``z_datum`` = ``ElevationMap.z_min``), not from
  the map's absolute datum. A metre of path at height h above the datum costs ``1 + 0.67 h`` (the
  paper's weights, 0.15 m stamps), so flying 1 m lower is worth ``0.67 / (1 + 0.67 h)`` more length:
  about 4 % at h = 25 m, the NOE trade the paper wants. With absolute z that trade would depend on
  how high the map sits: the same hills at 1000 m above sea level would make it 0.1 %. From the
  lowest point the cost does not change when a map is shifted vertically, and z - z_datum >= 0
  everywhere the vehicle may fly, so costs stay positive as RRT* assumes.

- The exposure term (not in the paper) charges ``gamma`` per metre of path that an observer sees,
  judged against the exposure floor (:mod:`models.expert.exposure_cost`). Without observers it is absent
  and the cost is the paper's.

docs/CONVENTIONS.md ("Traps"): a Python ``StateCostIntegralObjective`` subclass is never called by these bindings, so
the whole cost, exposure included, lives in ``motionCost`` of an ``OptimizationObjective`` subclass.
"""

from __future__ import annotations

import numpy as np
from ompl import base as ob

from terrains.polyline import segment_lengths

from ..config import ExpertConfig
from .exposure_cost import ExposureFloor


def noe_path_cost(positions: np.ndarray, config: ExpertConfig, z_datum: float,
                  exposure: ExposureFloor | None = None) -> float:
    """The NOE cost of a polyline, by its segments (z linear along each); scores any planner's output."""
    p = np.asarray(positions, dtype=np.float64).reshape(-1, 3)
    if len(p) < 2:
        return 0.0
    lengths = segment_lengths(p)
    mid_z = 0.5 * (p[1:, 2] + p[:-1, 2]) - z_datum
    cost = config.alpha * lengths.sum() + config.beta * (lengths * mid_z).sum() / config.step_m
    if exposure is not None:
        cost += config.gamma * exposure.exposed_length(p)
    return float(cost)


class NoeObjective(ob.OptimizationObjective):
    """``alpha * length + beta * sum z (+ gamma * exposed length)``, computed per motion."""

    def __init__(self, si: ob.SpaceInformation, config: ExpertConfig, z_datum: float,
                 exposure: ExposureFloor | None = None) -> None:
        super().__init__(si)
        self._space = si.getStateSpace()
        self._alpha = config.alpha
        self._beta_per_step = config.beta / config.step_m
        self._z_datum = float(z_datum)
        self._gamma = config.gamma
        self._exposure = exposure

    def motionCost(self, s1: ob.State, s2: ob.State) -> ob.Cost:  # noqa: N802 (OMPL's name)
        """One segment of :func:`noe_path_cost`; kept lean, RRT* calls it ~50 000 times a second."""
        length = self._space.distance(s1, s2)
        mean_z = 0.5 * (s1[2] + s2[2]) - self._z_datum
        cost = length * (self._alpha + self._beta_per_step * mean_z)
        if self._exposure is not None and length > 0:
            cost += self._gamma * length * self._exposure.exposed_fraction(s1[0], s1[1], s1[2], s2[0], s2[1], s2[2],
                                                                          length)
        return ob.Cost(cost)

    def stateCost(self, s: ob.State) -> ob.Cost:  # noqa: N802 (OMPL's name)
        """The cost lives on motions; a state alone costs nothing."""
        return self.identityCost()
