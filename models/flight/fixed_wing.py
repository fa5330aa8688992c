"""A vehicle, not a point: a kinematic fixed-wing that follows a path in wind, with noisy pose estimates.

The model (air-relative kinematics of a coordinated-turn aircraft; Beard and McLain, *Small Unmanned
Aircraft*, chapter 9):

    x' = V cos(gamma) cos(psi) + w_east        psi'   = g tan(phi) / V
    y' = V cos(gamma) sin(psi) + w_north       phi'   = (phi_cmd - phi) / tau_phi,     |phi|   <= phi_max
    z' = V sin(gamma) + w_up                   gamma' = (gamma_cmd - gamma) / tau_gamma, -descent <= gamma <= climb

at a constant airspeed V (the profile's cruise speed). The bank limit is the one that makes the
profile's turn radius the tightest turn in still air, ``tan(phi_max) = V^2 / (g R)``; in wind the
ground track of that turn is wider downwind, which is why a backup loiter needs a wind margin.

Lateral guidance is L1 (Park, Deyst and How, 2004): aim at the point of the path ``L1`` ahead along it
and command the lateral acceleration ``2 Vg^2 / L1 sin(eta)``, where ``eta`` is the angle between the
ground velocity and the line to that point. A circle of radius R needs ``L1 <= 2 R``; ``L1 = 1.5 R``
keeps some bank in reserve. The vertical law commands a flight-path angle: the path's own slope plus a
proportional correction of the altitude error, clipped to the climb and descent limits.

Wind is a constant field plus turbulence of the Dryden kind: each component a first-order
Gauss-Markov process (the Dryden spectrum's low-order form, MIL-F-8785C) with length scale ``L`` and
standard deviation ``gust_mps`` (vertical half of it), seeded so a flight repeats exactly.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from terrains.errors import NoeError

from ..config import ExpertConfig

GRAVITY_MPS2 = 9.81
L1_PER_TURN_RADIUS = 1.5
"""L1 distance in turn radii: at most 2 to track the tightest circle, less to keep bank in reserve."""
RESPONSE_PER_TURN_TIME = 0.25
"""The attitude response's time constant per ``R / V`` (the time to fly one turn radius)."""
MAX_WIND_SHARE = 0.6
"""A wind (mean plus three gust sigmas) over this share of the airspeed is refused: the vehicle
could not make headway against it, nor keep a loiter anywhere near its circle."""


class WindError(NoeError):
    """Wind or pose-noise settings that cannot be flown (negative, not finite, past the airspeed)."""


@dataclass(frozen=True)
class Wind:
    """A constant wind plus seeded Dryden-like turbulence."""

    east_mps: float = 0.0
    """Mean wind towards the east."""
    north_mps: float = 0.0
    """Mean wind towards the north."""
    gust_mps: float = 0.0
    """Standard deviation of each horizontal turbulence component (the vertical one has half)."""
    seed: int = 0
    """Seed of the turbulence: the same seed, the same gusts."""
    length_scale_m: float = 200.0
    """Turbulence length scale: gusts change over about this much of flight."""

    def __post_init__(self) -> None:
        for name in ("east_mps", "north_mps", "gust_mps", "length_scale_m"):
            if not math.isfinite(getattr(self, name)):
                raise WindError(f"wind.{name} must be a finite number, got {getattr(self, name)!r}")
        if self.gust_mps < 0:
            raise WindError(f"wind.gust_mps must be non-negative, got {self.gust_mps!r}")
        if not self.length_scale_m > 0:
            raise WindError(f"wind.length_scale_m must be positive, got {self.length_scale_m!r}")

    @property
    def mean_speed_mps(self) -> float:
        return math.hypot(self.east_mps, self.north_mps)

    @property
    def worst_speed_mps(self) -> float:
        """The mean speed plus three gust sigmas: what a backup's margin is sized for."""
        return self.mean_speed_mps + 3.0 * self.gust_mps

    def check_against(self, airspeed_mps: float) -> None:
        """Refuse a wind the vehicle cannot fly in (one line naming the limit)."""
        if self.worst_speed_mps > MAX_WIND_SHARE * airspeed_mps:
            raise WindError(f"wind of {self.mean_speed_mps:.3g} m/s with {self.gust_mps:.3g} m/s gusts is past "
                            f"{MAX_WIND_SHARE:.0%} of the airspeed {airspeed_mps:.3g} m/s")


@dataclass(frozen=True)
class Airframe:
    """The kinematic limits and response of the fixed-wing model."""

    airspeed_mps: float
    """Constant airspeed (the profile's cruise speed)."""
    turn_radius_m: float
    """Tightest turn in still air; sets the bank limit."""
    max_climb_rad: float
    """Steepest climb (air-relative flight-path angle)."""
    max_descent_rad: float
    """Steepest descent, as a positive angle."""
    roll_time_constant_s: float = 0.5
    """First-order response of the bank angle to its command."""
    pitch_time_constant_s: float = 0.5
    """First-order response of the flight-path angle to its command."""
    altitude_gain_per_s: float = 0.5
    """Vertical law: climb rate commanded per metre of altitude error."""

    def __post_init__(self) -> None:
        for name in ("airspeed_mps", "turn_radius_m", "max_climb_rad", "max_descent_rad",
                     "roll_time_constant_s", "pitch_time_constant_s", "altitude_gain_per_s"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise NoeError(f"Airframe.{name} must be a positive finite number, got {value!r}")

    @classmethod
    def of(cls, expert: ExpertConfig) -> Airframe:
        """The airframe of the limits the expert and the guards plan with (the profile's climb and descent).

        Its response scales with the vehicle: a quarter of the time a turn radius takes to fly
        (``R / V``), within 0.1-1 s (0.15 s for the paper's scaled-down 3 m / 5 m/s vehicle, 1 s for a
        66 m / 16 m/s fixed-wing, about what small airframes' attitude loops achieve)."""
        tau = min(max(RESPONSE_PER_TURN_TIME * expert.turn_radius_m / expert.cruise_speed_mps, 0.1), 1.0)
        return cls(expert.cruise_speed_mps, expert.turn_radius_m, expert.max_climb_rad, expert.descent_limit_rad,
                   roll_time_constant_s=tau, pitch_time_constant_s=tau)

    @property
    def max_bank_rad(self) -> float:
        return math.atan(self.airspeed_mps**2 / (GRAVITY_MPS2 * self.turn_radius_m))

    @property
    def l1_m(self) -> float:
        return L1_PER_TURN_RADIUS * self.turn_radius_m


@dataclass
class AircraftState:
    """Where the vehicle is and how it flies; mutated in place by :meth:`FixedWing.step`."""

    position: np.ndarray
    """(3,) world position."""
    heading_rad: float
    """Air-relative heading psi, from +x counter-clockwise."""
    bank_rad: float = 0.0
    flight_path_rad: float = 0.0
    course_rad: float | None = None
    """Direction of the ground velocity (the heading plus the wind's crab); None before the first step."""

    @property
    def course(self) -> float:
        """Where the vehicle is going over the ground: what a plan from here must start along."""
        return self.heading_rad if self.course_rad is None else self.course_rad


class Turbulence:
    """The gust components as first-order Gauss-Markov processes in distance flown."""

    def __init__(self, wind: Wind) -> None:
        self.wind = wind
        self._rng = np.random.default_rng(wind.seed)
        self._sigma = np.array([1.0, 1.0, 0.5]) * wind.gust_mps
        self._gust = self._sigma * self._rng.standard_normal(3)

    def sample(self, dt: float, airspeed_mps: float) -> np.ndarray:
        """(3,) the wind now (east, north, up), advancing the gusts by ``dt`` seconds of flight."""
        if self.wind.gust_mps > 0:
            a = math.exp(-airspeed_mps * dt / self.wind.length_scale_m)
            self._gust = a * self._gust + math.sqrt(1.0 - a * a) * self._sigma * self._rng.standard_normal(3)
        return np.array([self.wind.east_mps, self.wind.north_mps, 0.0]) + self._gust


class PathTracker:
    """Nearest point, cross-track error and L1 aim point on a dense path, searched near the last match."""

    def __init__(self, path: np.ndarray) -> None:
        self.path = np.asarray(path, dtype=np.float64)
        steps = np.linalg.norm(np.diff(self.path, axis=0), axis=1)
        self.arc = np.concatenate([[0.0], np.cumsum(steps)])
        self._index = 0

    @property
    def length_m(self) -> float:
        return float(self.arc[-1])

    def locate(self, position: np.ndarray, window_m: float) -> tuple[float, float]:
        """(arc length of the nearest point, horizontal distance to it), looking up to ``window_m`` ahead."""
        end = int(np.searchsorted(self.arc, self.arc[self._index] + window_m, side="right"))
        lo, hi = max(self._index - 1, 0), min(max(end, self._index + 2), len(self.path))
        a, b = self.path[lo:hi - 1, :2], self.path[lo + 1:hi, :2]
        if len(a) == 0:
            return self.length_m, float(np.hypot(*(position[:2] - self.path[-1, :2])))
        ab = b - a
        denom = np.maximum(np.einsum("ij,ij->i", ab, ab), 1e-12)
        f = np.clip(np.einsum("ij,ij->i", position[:2] - a, ab) / denom, 0.0, 1.0)
        nearest = a + f[:, None] * ab
        distance = np.hypot(*(nearest - position[:2]).T)
        k = int(np.argmin(distance))
        self._index = lo + k
        s = self.arc[lo + k] + f[k] * (self.arc[lo + k + 1] - self.arc[lo + k])
        return float(s), float(distance[k])

    def at(self, s: float) -> np.ndarray:
        """(3,) the path's point at arc length ``s`` (clipped to the path)."""
        return np.array([np.interp(s, self.arc, self.path[:, k]) for k in range(3)])

    def slope(self, s: float, ds: float) -> float:
        """The path's flight-path angle (dz over horizontal distance) around ``s``."""
        a, b = self.at(s), self.at(s + ds)
        return math.atan2(b[2] - a[2], max(float(np.hypot(*(b[:2] - a[:2]))), 1e-9))


class FixedWing:
    """The kinematic fixed-wing with its L1 / flight-path-angle autopilot."""

    def __init__(self, airframe: Airframe, wind: Wind = Wind()) -> None:
        wind.check_against(airframe.airspeed_mps)
        self.airframe = airframe
        self.turbulence = Turbulence(wind)

    def step(self, state: AircraftState, tracker: PathTracker, dt: float) -> tuple[float, bool]:
        """Advance ``state`` by ``dt`` along ``tracker``'s path; returns (cross-track error, path ended)."""
        af = self.airframe
        s, cross_track = tracker.locate(state.position, window_m=4.0 * af.l1_m + af.airspeed_mps * dt)
        wind = self.turbulence.sample(dt, af.airspeed_mps)
        air = af.airspeed_mps * np.array([math.cos(state.flight_path_rad) * math.cos(state.heading_rad),
                                          math.cos(state.flight_path_rad) * math.sin(state.heading_rad),
                                          math.sin(state.flight_path_rad)])
        ground = air + wind
        bank_cmd = self._bank_command(state.position, ground, tracker.at(s + af.l1_m))
        gamma_cmd = self._flight_path_command(state.position, tracker, s, float(np.hypot(*ground[:2])))
        state.bank_rad += (bank_cmd - state.bank_rad) * min(dt / af.roll_time_constant_s, 1.0)
        state.flight_path_rad += (gamma_cmd - state.flight_path_rad) * min(dt / af.pitch_time_constant_s, 1.0)
        state.heading_rad += GRAVITY_MPS2 * math.tan(state.bank_rad) / af.airspeed_mps * dt
        state.position = state.position + ground * dt
        state.course_rad = math.atan2(ground[1], ground[0])
        return cross_track, s >= tracker.length_m - 1e-6

    def _bank_command(self, position: np.ndarray, ground: np.ndarray, aim: np.ndarray) -> float:
        af = self.airframe
        to_aim = aim[:2] - position[:2]
        speed = float(np.hypot(*ground[:2]))
        if speed < 1e-6 or not np.any(to_aim):
            return 0.0
        eta = math.atan2(ground[0] * to_aim[1] - ground[1] * to_aim[0], float(ground[:2] @ to_aim))
        lateral = 2.0 * speed**2 / max(float(np.hypot(*to_aim)), af.l1_m) * math.sin(eta)
        return float(np.clip(math.atan2(lateral, GRAVITY_MPS2), -af.max_bank_rad, af.max_bank_rad))

    def _flight_path_command(self, position: np.ndarray, tracker: PathTracker, s: float, ground_speed: float) -> float:
        af = self.airframe
        ahead = max(ground_speed, 1e-3) * af.pitch_time_constant_s
        target = tracker.at(s + ahead)[2]
        path_slope = tracker.slope(s, max(ahead, 0.5))
        climb_rate = ground_speed * math.tan(path_slope) + af.altitude_gain_per_s * (target - position[2])
        gamma = math.asin(float(np.clip(climb_rate / af.airspeed_mps, -1.0, 1.0)))
        return float(np.clip(gamma, -af.max_descent_rad, af.max_climb_rad))


@dataclass(frozen=True)
class Track:
    """What the model flew along one path."""

    positions: np.ndarray
    """(K, 3) the vehicle's true positions, one per time step, the start first."""
    headings_rad: np.ndarray
    """(K,) air-relative headings."""
    cross_track_m: np.ndarray
    """(K,) horizontal distance to the path at each step."""
    times_s: np.ndarray
    """(K,) simulated time of each step."""
    reached_end: bool
    """Whether the vehicle got to the path's end before the time limit."""


def fly_path(model: FixedWing, path: np.ndarray, state: AircraftState, dt: float = 0.05,
             max_time_s: float | None = None) -> Track:
    """Fly ``model`` along ``path`` from ``state`` (mutated) until the path's end or ``max_time_s``."""
    tracker = PathTracker(path)
    limit = max_time_s if max_time_s is not None else 3.0 * tracker.length_m / model.airframe.airspeed_mps + 30.0
    steps = int(math.ceil(limit / dt))
    positions, headings, errors = [state.position.copy()], [state.heading_rad], [0.0]
    reached = False
    for _ in range(steps):
        error, reached = model.step(state, tracker, dt)
        positions.append(state.position.copy())
        headings.append(state.heading_rad)
        errors.append(error)
        if reached:
            break
    return Track(np.array(positions), np.array(headings), np.array(errors),
                 dt * np.arange(len(positions)), reached)


def noisy_pose(position: np.ndarray, noise_m: float, rng: np.random.Generator) -> np.ndarray:
    """The position the policy and the guard see: the true one plus Gaussian noise of ``noise_m`` per axis."""
    if not (math.isfinite(noise_m) and noise_m >= 0):
        raise WindError(f"pose_noise_m must be a non-negative finite number, got {noise_m!r}")
    return position + noise_m * rng.standard_normal(3) if noise_m > 0 else position.copy()
