"""Flying a learned policy safely: the receding-horizon rollout, the guard, and flyable paths.

- ``rollout`` — :class:`Rollout`: plan, guard, make flyable, commit part, verify, re-plan, until
  the goal; the one routine behind server plans, server flights and ``noe evaluate --receding-horizon``;
- ``guard`` — the ``none``, ``onboard`` (map-free: the policy's predicted terrain and costs) and
  ``map`` (the expert's band) guards (:func:`make_guard` by name), and :class:`Repairs`, what they
  changed; ``predicted_terrain`` — what the onboard guard knows of the ground on one flight, and
  ``calibration`` — the measured errors of those predictions, which set its margin;
- ``flyable`` — Owen (Dubins airplane) curves through guarded waypoints, sampled like the expert's;
- ``fixed_wing`` — the vehicle a flight simulates: bank-limited turns, climb limits, an L1 autopilot, wind;
- ``gatekeeper`` — the verified loiter a committed stretch must end in;
- ``closed_loop`` — a flight: the model flying what the gatekeeper commits, plan after plan;
- ``scaled`` — a policy for a vehicle that is its training world scaled by k: each step planned in
  that world's frame, multiplied back, flown and checked at true size.

Importing this package does not import torch.
"""

from .calibration import OnboardCalibration as OnboardCalibration
from .calibration import calibration_beside as calibration_beside
from .flyable import FlyablePath as FlyablePath
from .flyable import flyable_path as flyable_path
from .guard import GUARDS as GUARDS
from .guard import Guard as Guard
from .guard import GuardName as GuardName
from .guard import MapGuard as MapGuard
from .guard import OnboardGuard as OnboardGuard
from .guard import Repairs as Repairs
from .guard import make_guard as make_guard
from .predicted_terrain import PredictedTerrain as PredictedTerrain
from .rollout import PlanAt as PlanAt
from .rollout import Rollout as Rollout
from .rollout import RolloutConfig as RolloutConfig
from .rollout import RolloutResult as RolloutResult
from .rollout import RolloutStep as RolloutStep
